"""Write a frame as one KITTI 3D object frame: velodyne .bin, image_2 .png, calib, label_2.

Choices (the inverse of `aydiv_cli.sources.kitti_format`):
- The frame's first camera becomes image_2. Its (K, T_cam_from_ego) is split the KITTI way:
  `P2 = K [I | t]` with a stereo-rig offset `t` (default (0.06, 0, 0.005) m, as real P2),
  a small R0_rect rotation, and `Tr_velo_to_cam = inv(R0) [I | -t] T_cam_from_ego`, so the
  reader's `[I | t] R0 Tr` gives T_cam_from_ego back. P0, P1, P3 are plausible rig siblings.
- The camera image is re-encoded as PNG (KITTI's format); the reader stores those bytes.
- A box is labelled when all its corners are in front of the camera and its projection
  overlaps the image (KITTI annotates what image_2 sees): bbox = the projected corners'
  bounding rectangle clipped to the image, truncation = the share of that rectangle outside
  the image, occlusion 0, alpha = rotation_y - atan2(x, z). Categories go through `categories`
  (unmapped ones are not written). `dont_care` DontCare rows are appended.
- Numbers are written with `decimals` digits (KITTI ships 2; the round-trip tests use 8).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from aydiv_cli.frames import Frame, wrap_angle
from aydiv_cli.geometry.boxes import box_corners
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.sources.common import map_labels
from aydiv_cli.sources.kitti_format import (
    DONT_CARE,
    KittiCalib,
    KittiLabels,
    boxes_to_label_geometry,
    format_calib,
    format_labels,
    pad4,
)

SYNTH_TO_KITTI = {
    "car": "Car",
    "van": "Van",
    "truck": "Truck",
    "pedestrian": "Pedestrian",
    "cyclist": "Cyclist",
    "container": "Misc",
    "post": "Misc",
    "mailbox": "Misc",
    "barrier": "Misc",
}


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def kitti_calib_for(K, T_cam_from_ego, t=(0.06, 0.0, 0.005), r0_angle=0.004) -> KittiCalib:
    """A KITTI calib whose camera 2 reproduces (K, T_cam_from_ego)."""
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    R0 = _rot_x(r0_angle)
    shift = np.eye(4)
    shift[:3, 3] = -t
    Tr = np.linalg.inv(pad4(R0)) @ shift @ np.asarray(T_cam_from_ego, dtype=np.float64)

    def P(offset) -> np.ndarray:
        return K @ np.c_[np.eye(3), np.asarray(offset, dtype=np.float64)]

    return KittiCalib(
        P={0: P([0, 0, 0]), 1: P([-0.537, 0, 0]), 2: P(t), 3: P([-0.473, 0, 0.005])},
        R0=R0,
        Tr_velo_to_cam=Tr[:3],
        extra={"Tr_imu_to_velo": np.c_[np.eye(3), [-0.81, 0.32, -0.8]]},
    )


def write_kitti_frame(
    root: str | Path,
    folder: str,
    index: str,
    frame: Frame,
    categories: dict[str, str] = SYNTH_TO_KITTI,
    decimals: int = 8,
    dont_care: int = 1,
    with_labels: bool = True,
) -> np.ndarray:
    """Write `frame` as `<root>/<folder>/*/<index>.*`; return the mask of boxes labelled."""
    base = Path(root) / folder
    for sub in ("velodyne", "image_2", "calib") + (("label_2",) if with_labels else ()):
        (base / sub).mkdir(parents=True, exist_ok=True)
    np.ascontiguousarray(frame.points[:, :4], dtype="<f4").tofile(
        base / "velodyne" / f"{index}.bin"
    )
    cam = frame.cameras[0]
    ok, png = cv2.imencode(
        ".png", cv2.imdecode(np.frombuffer(cam.image, np.uint8), cv2.IMREAD_COLOR)
    )
    if not ok:
        raise RuntimeError("PNG encoding failed")
    (base / "image_2" / f"{index}.png").write_bytes(png.tobytes())
    calib = kitti_calib_for(cam.K, cam.T_cam_from_ego)
    (base / "calib" / f"{index}.txt").write_text(format_calib(calib))
    b = frame.boxes
    mask = np.isin(b.category.astype(str), list(categories))
    bbox, trunc, visible = _image_boxes(b.params, cam)
    mask &= visible
    if with_labels:
        params = b.params[mask]
        location, hwl, ry = boxes_to_label_geometry(params, calib)
        labels = KittiLabels(
            type=map_labels(b.category[mask], categories),
            truncated=trunc[mask],
            occluded=np.zeros(mask.sum(), np.int64),
            alpha=wrap_angle(ry - np.arctan2(location[:, 0], location[:, 2])),
            bbox=bbox[mask],
            hwl=hwl,
            location=location,
            rotation_y=ry,
        )
        text = format_labels(labels, decimals)
        text += (
            f"{DONT_CARE} -1 -1 -10 10.0 150.0 40.0 190.0 -1 -1 -1 -1000 -1000 -1000 -10\n"
            * dont_care
        )
        (base / "label_2" / f"{index}.txt").write_text(text)
    return mask


def _image_boxes(params: np.ndarray, cam):
    """(bbox (N, 4) clipped, truncation (N,), visible (N,)) of boxes in a camera."""
    n = len(params)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, bool)
    corners = box_corners(torch.from_numpy(params)).reshape(-1, 3)
    uv, depth, _ = project_points(
        corners, cam.K, cam.dist, cam.T_cam_from_ego, cam.width, cam.height
    )
    uv, depth = uv.numpy().reshape(n, 8, 2), depth.numpy().reshape(n, 8)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    full = np.c_[lo, hi]
    size = np.array([cam.width - 1.0, cam.height - 1.0])
    clipped = np.c_[np.clip(lo, 0, size), np.clip(hi, 0, size)]
    area = lambda b: np.maximum(b[:, 2] - b[:, 0], 0) * np.maximum(b[:, 3] - b[:, 1], 0)  # noqa: E731
    visible = (depth > 0.1).all(axis=1) & (area(clipped) > 0)
    trunc = np.where(visible, 1 - area(clipped) / np.maximum(area(full), 1e-9), 1.0)
    return clipped, np.round(trunc, 2), visible
