"""KITTI 3D object files (calib/*.txt, label_2/*.txt) and their conversion to aydiv conventions.

Conventions (shared/notes/DATA_FORMATS.md §3):
- calib lines are `KEY: v v ...`; blank lines are skipped; `R_rect` / `Tr_velo_cam` (the
  tracking benchmark's spellings) are accepted for `R0_rect` / `Tr_velo_to_cam`.
- The rectified reference frame is already OpenCV. Camera i (P_i, image_i):
  `K = P_i[:, :3]`, `t = K^-1 P_i[:, 3]`, `T_cam_from_ego = [I | t] R0 Tr` (velodyne = ego),
  `dist = 0` (images are rectified).
- A label's location is the bottom centre in the reference frame (not camera 2):
  `centre_velo = inv(R0 Tr) (x, y - h/2, z)`, size `(l, w, h)` from the `h w l` fields,
  `yaw = wrap(-rotation_y - pi/2)` (OpenPCDet's formula; exact when R0 Tr is the nominal
  axis permutation, which real calibrations are to within ~0.01 rad).
- Difficulty (METRICS.md §3, cumulative): the easiest level a box passes, 0 easy (bbox
  height > 40 px, occlusion <= 0, truncation <= 0.15), 1 moderate (> 25 px, <= 1, <= 0.30),
  2 hard (> 25 px, <= 2, <= 0.50), else 3.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aydiv_cli.frames import wrap_angle
from aydiv_cli.sources.common import BadFile
from aydiv_cli.validate import ValueProblem, finite, invertible

CALIB_KEYS = {"R0_rect": ("R0_rect", "R_rect"), "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam")}
DONT_CARE = "DontCare"
# (min bbox height px, max occlusion, max truncation) of easy, moderate, hard.
DIFFICULTY_LEVELS = ((40.0, 0, 0.15), (25.0, 1, 0.30), (25.0, 2, 0.50))
NO_DIFFICULTY = 3
#: the numeric fields of a label_2 line, after the type
LABEL_FIELDS = (
    "truncated", "occluded", "alpha", "bbox_left", "bbox_top", "bbox_right", "bbox_bottom",
    "height", "width", "length", "x", "y", "z", "rotation_y",
)  # fmt: skip


def pad4(m: np.ndarray) -> np.ndarray:
    """A 3x3 or 3x4 matrix as a 4x4 homogeneous transform."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


@dataclass
class KittiCalib:
    """One calib file: rectified projections P_i (3x4), R0_rect (3x3), Tr_velo_to_cam (3x4)."""

    P: dict[int, np.ndarray]
    R0: np.ndarray
    Tr_velo_to_cam: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. Tr_imu_to_velo

    @property
    def T_ref_from_velo(self) -> np.ndarray:
        return pad4(self.R0) @ pad4(self.Tr_velo_to_cam)

    def camera(self, index: int, path: str | Path = "calib") -> tuple[np.ndarray, np.ndarray]:
        """(K 3x3, T_cam_from_ego 4x4) of camera `index` (2 = image_2)."""
        if index not in self.P:
            raise BadFile(path, f"missing key 'P{index}'")
        P = self.P[index]
        K = P[:, :3].copy()
        T = np.eye(4)
        T[:3, 3] = np.linalg.solve(K, P[:, 3])
        return K, T @ self.T_ref_from_velo


def parse_calib(text: str, path: str | Path) -> KittiCalib:
    values: dict[str, np.ndarray] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise BadFile(path, f"line {n}: expected 'KEY: numbers'")
        try:
            values[key.strip()] = np.array(rest.split(), dtype=np.float64)
        except ValueError:
            raise BadFile(path, f"{key.strip()}: not a list of numbers") from None

    def get(name: str, size: int) -> np.ndarray:
        for alias in CALIB_KEYS.get(name, (name,)):
            if alias in values:
                v = values[alias]
                if v.size != size:
                    raise BadFile(path, f"{alias}: expected {size} numbers, got {v.size}")
                return v
        raise BadFile(path, f"missing key {name!r}")

    P = {i: get(f"P{i}", 12).reshape(3, 4) for i in range(4) if f"P{i}" in values}
    known = {f"P{i}" for i in range(4)} | {a for v in CALIB_KEYS.values() for a in v}
    calib = KittiCalib(
        P=P,
        R0=get("R0_rect", 9).reshape(3, 3),
        Tr_velo_to_cam=get("Tr_velo_to_cam", 12).reshape(3, 4),
        extra={k: v for k, v in values.items() if k not in known},
    )
    try:  # the values every box and projection goes through
        for i, m in P.items():
            finite(m, f"P{i}")
            invertible(m[:, :3], f"P{i} (its 3x3 intrinsic part)")
        invertible(calib.R0, "R0_rect")
        invertible(calib.Tr_velo_to_cam[:, :3], "Tr_velo_to_cam")
        finite(calib.Tr_velo_to_cam, "Tr_velo_to_cam")
    except ValueProblem as e:
        raise BadFile(path, str(e)) from None
    return calib


def format_calib(calib: KittiCalib) -> str:
    """The calib file text, KITTI style (12-digit exponents, a blank line at the end)."""

    def row(key: str, m: np.ndarray) -> str:
        return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).reshape(-1))

    lines = [row(f"P{i}", calib.P[i]) for i in sorted(calib.P)]
    lines += [row("R0_rect", calib.R0), row("Tr_velo_to_cam", calib.Tr_velo_to_cam)]
    lines += [row(k, v) for k, v in calib.extra.items()]
    return "\n".join(lines) + "\n\n"


@dataclass
class KittiLabels:
    """label_2 rows as arrays (DontCare rows included until `without_dont_care`)."""

    type: np.ndarray  # (N,) object
    truncated: np.ndarray  # (N,) float
    occluded: np.ndarray  # (N,) int
    alpha: np.ndarray  # (N,) float
    bbox: np.ndarray  # (N, 4) left, top, right, bottom
    hwl: np.ndarray  # (N, 3) height, width, length (m)
    location: np.ndarray  # (N, 3) bottom centre, rectified reference camera frame
    rotation_y: np.ndarray  # (N,)

    def __len__(self) -> int:
        return len(self.type)

    def select(self, mask) -> KittiLabels:
        return KittiLabels(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))

    def without_dont_care(self) -> KittiLabels:
        return self.select(self.type != DONT_CARE)


def parse_labels(text: str, path: str | Path) -> KittiLabels:
    """15 fields per object (a 16th, score, as in result files, is ignored)."""
    tokens = text.split()
    lines = sum(1 for line in text.splitlines() if line.strip())
    fields = len(tokens) // lines if lines else 15
    if fields not in (15, 16) or fields * lines != len(tokens):
        counts = [len(line.split()) for line in text.splitlines()]  # find the culprit
        first = next(k for k in counts if k)
        for n, k in enumerate(counts, 1):
            if k not in (0, 15, 16) or (k and k != first):
                raise BadFile(path, f"line {n}: expected 15 fields, got {k}")
    rows = np.array(tokens, dtype=object).reshape(lines, fields)
    try:
        nums = rows[:, 1:15].astype(np.float64)
    except ValueError:
        raise BadFile(path, "a numeric field is not a number") from None
    objects = rows[:, 0] != DONT_CARE  # DontCare rows carry -1 / -1000 placeholders
    bad = ~np.isfinite(nums) & objects[:, None]
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise BadFile(path, f"line {row + 1}: field {LABEL_FIELDS[col]!r} is {nums[row, col]}")
    small = (nums[:, 7:10] <= 0) & objects[:, None]
    if small.any():
        row, col = np.argwhere(small)[0]
        value = nums[row, 7 + col]
        raise BadFile(path, f"line {row + 1}: field {LABEL_FIELDS[7 + col]!r} is {value}, not > 0")
    return KittiLabels(
        type=rows[:, 0].astype(str).astype(object),
        truncated=nums[:, 0],
        occluded=nums[:, 1].astype(np.int64),
        alpha=nums[:, 2],
        bbox=nums[:, 3:7],
        hwl=nums[:, 7:10],
        location=nums[:, 10:13],
        rotation_y=nums[:, 13],
    )


def format_labels(labels: KittiLabels, decimals: int = 2) -> str:
    """label_2 text; KITTI ships 2 decimals, round trips at the box tolerance need ~8."""
    d = decimals
    lines = [
        f"{t} {tr:.2f} {int(oc)} {al:.{d}f} {b[0]:.{d}f} {b[1]:.{d}f} {b[2]:.{d}f} {b[3]:.{d}f} "
        f"{s[0]:.{d}f} {s[1]:.{d}f} {s[2]:.{d}f} {p[0]:.{d}f} {p[1]:.{d}f} {p[2]:.{d}f} {ry:.{d}f}"
        for t, tr, oc, al, b, s, p, ry in zip(
            labels.type,
            labels.truncated,
            labels.occluded,
            labels.alpha,
            labels.bbox,
            labels.hwl,
            labels.location,
            labels.rotation_y,
            strict=True,
        )
    ]
    return "".join(line + "\n" for line in lines)


def labels_to_boxes(labels: KittiLabels, calib: KittiCalib) -> np.ndarray:
    """Ego (velodyne) boxes (N, 7) from label rows (see the module docstring)."""
    h, w, length = labels.hwl[:, 0], labels.hwl[:, 1], labels.hwl[:, 2]
    centre_ref = labels.location - np.c_[np.zeros_like(h), h / 2, np.zeros_like(h)]
    T = np.linalg.inv(calib.T_ref_from_velo)
    centre = centre_ref @ T[:3, :3].T + T[:3, 3]
    yaw = wrap_angle(-labels.rotation_y - np.pi / 2)
    return np.c_[centre, length, w, h, yaw]


def boxes_to_label_geometry(params: np.ndarray, calib: KittiCalib):
    """The inverse of `labels_to_boxes`: (location (N, 3), hwl (N, 3), rotation_y (N,))."""
    T = calib.T_ref_from_velo
    h = params[:, 5]
    location = params[:, :3] @ T[:3, :3].T + T[:3, 3] + np.c_[np.zeros_like(h), h / 2, 0 * h]
    hwl = np.c_[h, params[:, 4], params[:, 3]]
    return location, hwl, wrap_angle(-params[:, 6] - np.pi / 2)


def difficulty(bbox: np.ndarray, occluded: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    """KITTI difficulty per box (int8): 0 easy, 1 moderate, 2 hard, 3 none."""
    height = bbox[:, 3] - bbox[:, 1]
    out = np.full(len(bbox), NO_DIFFICULTY, dtype=np.int8)
    for level in range(len(DIFFICULTY_LEVELS) - 1, -1, -1):
        min_h, max_occ, max_trunc = DIFFICULTY_LEVELS[level]
        ok = (height > min_h) & (occluded <= max_occ) & (truncated <= max_trunc)
        out[ok] = level
    return out
