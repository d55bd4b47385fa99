"""`source: av2` — the Argoverse 2 sensor dataset (two merged LiDARs, ring cameras, cuboids).

Layout (`--source-dir` is the folder holding the split folders, e.g. `.../av2/sensor`):

    <split>/<log_id>/{annotations.feather (labelled splits), city_SE3_egovehicle.feather,
                      calibration/{egovehicle_SE3_sensor,intrinsics}.feather,
                      sensors/lidar/<ts_ns>.feather, sensors/cameras/<camera>/<ts_ns>.jpg}

Splits are the sub-folders of `--source-dir` that hold logs (train, val, test); a split in
`unlabelled_splits` (default test) has no boxes, every other split needs annotations.feather
in each log. Work unit = one log (`--segments <log_id>`); its frames are its sweeps in time
order; segment = log id, timestamp_us = sweep ns // 1000, pose = city_SE3_egovehicle at the
sweep time (exact match required).

Points: float16 x, y, z cast to float32 (no precision is invented: float16 resolves 0.125 m
beyond 128 m), intensity uint8 / 255, plus `extra_features` (default laser_number, offset_ns)
as float32. Cameras (default the 7 ring cameras; add stereo_front_left / _right to keep the
stereo pair): per sweep the nearest image within `camera_tolerance_ms` (a camera without an
image that close is absent from that frame, as is a camera with no images in the log); JPEG
bytes as they are, the size checked against intrinsics.feather; K only and dist = 0 (images
are undistorted); with `motion_compensate_cameras` the extrinsic also carries the ego motion
between sweep and image, `T_cam_from_ego = inv(T_ego_from_cam) inv(T_city_from_ego(t_cam))
T_city_from_ego(t_lidar)`, when the pose at the image time is in the log (it is in AV2).
Boxes: the annotations at the sweep timestamp, all 30 categories kept as `category`, mapped
to preset classes by `labels`; num_points = the dataset's num_interior_pts; difficulty 0
(AV2 has none); track_id = track_uuid. See `aydiv_cli.sources.av2_format` for conventions.

Bad input: a missing or corrupt calibration, pose or annotation file skips the log under
`--on-error skip`; a corrupt sweep or image skips that frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import pyarrow as pa
from pydantic import Field, field_validator

from aydiv_cli.contracts.source import SourceStage, WorkUnit
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import Boxes, CameraImage, Frame
from aydiv_cli.registry import StageConfig
from aydiv_cli.sources.av2_format import (
    ANNOTATION_COLUMNS,
    CATEGORIES,
    INTRINSICS_COLUMNS,
    LIDAR_COLUMNS,
    NOT_EVALUATED,
    RING_CAMERAS,
    SE3_COLUMNS,
    STEREO_CAMERAS,
    column,
    nearest,
    read_feather,
    se3_from_table,
    timestamps_in,
    yaw_from_quat,
)
from aydiv_cli.sources.common import BadFile, FolderSplits, image_size, map_labels, read_bytes

ExtraFeature = Literal["laser_number", "offset_ns"]


class Av2Config(StageConfig):
    labels: dict[str, str | None] = Field(
        default_factory=lambda: {c: (None if c in NOT_EVALUATED else c) for c in CATEGORIES},
        description="AV2 category -> preset class (the whole table); unlisted or null = "
        "unlabelled. Default: the 26 evaluation categories map to themselves",
    )
    cameras: list[str] = Field(
        default_factory=lambda: list(RING_CAMERAS),
        description="cameras to store (the 7 ring cameras; stereo_front_left/right optional)",
    )
    camera_tolerance_ms: float = Field(
        25.0, gt=0, description="largest |image time - sweep time| for a match (av2: 25 ms)"
    )
    motion_compensate_cameras: bool = Field(
        True, description="fold the ego motion between sweep and image into T_cam_from_ego"
    )
    extra_features: list[ExtraFeature] = Field(
        default_factory=lambda: ["laser_number", "offset_ns"],
        description="per-point features kept after x, y, z, intensity (as float32)",
    )
    unlabelled_splits: list[str] = Field(
        default_factory=lambda: ["test"], description="splits without annotations.feather"
    )

    @field_validator("labels")
    @classmethod
    def _categories(cls, v: dict[str, str | None]) -> dict[str, str | None]:
        for name in v:
            if name not in CATEGORIES:
                raise ValueError(f"unknown AV2 category {name!r}")
        return v

    @field_validator("cameras")
    @classmethod
    def _cameras(cls, v: list[str]) -> list[str]:
        for name in v:
            if name not in RING_CAMERAS + STEREO_CAMERAS:
                known = ", ".join(RING_CAMERAS + STEREO_CAMERAS)
                raise ValueError(f"unknown AV2 camera {name!r} (known: {known})")
        if len(set(v)) != len(v):
            raise ValueError("camera names must be unique")
        return v


@dataclass
class _Camera:
    name: str
    timestamps: np.ndarray  # sorted image timestamps (ns)
    K: np.ndarray
    width: int
    height: int
    T_cam_from_ego: np.ndarray  # static extrinsic


@dataclass
class _Log:
    """What a log's frames share, loaded once per work unit."""

    path: Path
    sweeps: np.ndarray  # sorted sweep timestamps (ns)
    pose_ts: np.ndarray  # sorted
    poses: np.ndarray  # (P, 4, 4) T_city_from_ego
    cameras: list[_Camera]
    boxes: Boxes | None  # all annotations of the log, sorted by timestamp
    box_ts: np.ndarray

    def pose(self, ts: int) -> np.ndarray | None:
        i = np.searchsorted(self.pose_ts, ts)
        return self.poses[i] if i < len(self.pose_ts) and self.pose_ts[i] == ts else None


class Av2Source(FolderSplits, SourceStage):
    """Argoverse 2 sensor logs: merged sweeps, ring cameras, 30-category cuboids."""

    name: ClassVar[str] = "av2"
    Config: ClassVar[type[Av2Config]] = Av2Config

    def is_split_dir(self, d: Path) -> bool:
        return any((log / "sensors" / "lidar").is_dir() for log in d.iterdir() if log.is_dir())

    def units(self, split: str) -> list[WorkUnit]:
        logs = sorted(p for p in self._split(split).iterdir() if p.is_dir())
        return [
            WorkUnit(p.name, len(timestamps_in(p / "sensors" / "lidar", ".feather"))) for p in logs
        ]

    def frames(self, split: str, unit: str, limit: int | None = None) -> Iterator[Frame]:
        log_dir = self._split(split) / unit
        if not log_dir.is_dir():
            raise UsageError(f"av2 split {split!r} has no log {unit!r}")
        try:
            log = self._load_log(split, log_dir)
        except BadFile as e:
            self.problem(e.path, e.message)
            return
        sweeps = log.sweeps if limit is None else log.sweeps[: max(limit, 0)]
        tol = int(round(self.config.camera_tolerance_ms * 1e6))
        matches = [nearest(cam.timestamps, sweeps, tol) for cam in log.cameras]
        for k, ts in enumerate(sweeps):
            try:
                frame = self._frame(log, int(ts), [m[k] for m in matches])
            except BadFile as e:
                self.problem(e.path, e.message)
                continue
            yield frame

    # -- per log ------------------------------------------------------------------------
    def _load_log(self, split: str, log_dir: Path) -> _Log:
        lidar_dir = log_dir / "sensors" / "lidar"
        if not lidar_dir.is_dir():
            raise BadFile(lidar_dir, "missing folder (a log needs its LiDAR sweeps)")
        sweeps = timestamps_in(lidar_dir, ".feather")
        pose_path = log_dir / "city_SE3_egovehicle.feather"
        poses = read_feather(pose_path, required=("timestamp_ns", *SE3_COLUMNS))
        pose_ts = column(poses, "timestamp_ns", np.int64)
        order = np.argsort(pose_ts, kind="stable")
        cameras = self._cameras(log_dir)
        boxes, box_ts = None, np.zeros(0, np.int64)
        if split not in self.config.unlabelled_splits:
            path = log_dir / "annotations.feather"
            if not path.exists():
                raise BadFile(path, f"missing file: every log of labelled split {split!r} needs it")
            boxes, box_ts = self._annotations(read_feather(path, required=ANNOTATION_COLUMNS))
        return _Log(
            log_dir, sweeps, pose_ts[order], se3_from_table(poses)[order], cameras, boxes, box_ts
        )

    def _cameras(self, log_dir: Path) -> list[_Camera]:
        calib = log_dir / "calibration"
        ext_path, int_path = calib / "egovehicle_SE3_sensor.feather", calib / "intrinsics.feather"
        extrinsics = read_feather(ext_path, required=("sensor_name", *SE3_COLUMNS))
        intrinsics = read_feather(int_path, required=INTRINSICS_COLUMNS)
        ext_names = extrinsics.column("sensor_name").to_pylist()
        int_names = intrinsics.column("sensor_name").to_pylist()
        T_ego_from_sensor = se3_from_table(extrinsics)
        cams = []
        for name in self.config.cameras:
            ts = timestamps_in(log_dir / "sensors" / "cameras" / name, ".jpg")
            if len(ts) == 0:
                continue
            if name not in ext_names:
                raise BadFile(ext_path, f"no extrinsic for camera {name!r}")
            if name not in int_names:
                raise BadFile(int_path, f"no intrinsics for camera {name!r}")
            row = intrinsics.slice(int_names.index(name), 1)
            fx, fy, cx, cy = (
                float(column(row, c)[0]) for c in ("fx_px", "fy_px", "cx_px", "cy_px")
            )
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
            w, h = (
                int(column(row, "width_px", np.int64)[0]),
                int(column(row, "height_px", np.int64)[0]),
            )
            T = np.linalg.inv(T_ego_from_sensor[ext_names.index(name)])
            cams.append(_Camera(name, ts, K, w, h, T))
        return cams

    def _annotations(self, table: pa.Table) -> tuple[Boxes, np.ndarray]:
        ts = column(table, "timestamp_ns", np.int64)
        order = np.argsort(ts, kind="stable")
        table = table.take(pa.array(order))
        q = np.stack([column(table, c) for c in ("qw", "qx", "qy", "qz")], axis=1)
        params = np.stack(
            [column(table, c) for c in ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m")]
            + [yaw_from_quat(q)],
            axis=1,
        )
        category = np.array(table.column("category").to_pylist(), dtype=object)
        boxes = Boxes(
            params,
            map_labels(category, self.config.labels),
            category,
            column(table, "num_interior_pts", np.int32),
            np.zeros(len(params), np.int8),
            np.array(table.column("track_uuid").to_pylist(), dtype=object),
        )
        return boxes, ts[order]

    # -- per sweep ----------------------------------------------------------------------
    def _frame(self, log: _Log, ts: int, matches: list[int]) -> Frame:
        path = log.path / "sensors" / "lidar" / f"{ts}.feather"
        sweep = read_feather(path, required=LIDAR_COLUMNS)
        names = ("x", "y", "z", "intensity", *self.config.extra_features)
        points = np.empty((sweep.num_rows, len(names)), np.float32)
        for k, name in enumerate(names):  # columns, then chunks: cast while copying, once
            start = 0
            for chunk in sweep.column(name).chunks:
                points[start : start + len(chunk), k] = chunk.to_numpy(zero_copy_only=False)
                start += len(chunk)
        if pa.types.is_integer(sweep.schema.field("intensity").type):
            points[:, 3] *= np.float32(1 / 255)

        T_city_from_ego = log.pose(ts)
        if T_city_from_ego is None:
            raise BadFile(log.path / "city_SE3_egovehicle.feather", f"no pose at sweep time {ts}")
        cameras = []
        for cam, k in zip(log.cameras, matches, strict=True):
            if k < 0:
                continue
            t_cam = int(cam.timestamps[k])
            jpg_path = log.path / "sensors" / "cameras" / cam.name / f"{t_cam}.jpg"
            jpg = read_bytes(jpg_path)
            size = image_size(jpg, "jpeg", jpg_path)
            if size != (cam.width, cam.height):
                want = f"{cam.width}x{cam.height}"
                raise BadFile(jpg_path, f"image is {size[0]}x{size[1]}, intrinsics say {want}")
            T = cam.T_cam_from_ego
            pose_cam = log.pose(t_cam) if self.config.motion_compensate_cameras else None
            if pose_cam is not None:
                T = T @ np.linalg.inv(pose_cam) @ T_city_from_ego
            cameras.append(
                CameraImage(cam.name, jpg, "jpeg", cam.width, cam.height, cam.K, np.zeros(5), T)
            )

        boxes = Boxes.empty()
        if log.boxes is not None:
            lo, hi = np.searchsorted(log.box_ts, [ts, ts + 1])
            boxes = log.boxes.select(slice(lo, hi))
        segment = log.path.name
        ts_us = ts // 1000
        return Frame(
            f"{segment}/{ts_us}",
            segment,
            ts_us,
            T_city_from_ego,
            points,
            self.point_features(),
            cameras,
            boxes,
        )
