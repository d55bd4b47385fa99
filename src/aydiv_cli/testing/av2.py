"""Write frames as one Argoverse 2 sensor log (feather tables, sweeps, camera JPEGs).

Choices (the inverse of `aydiv_cli.sources.av2_format`):
- Sweep k is at `start_ns + k * 100 ms`; its points are stored as the dataset does: x, y, z
  float16, intensity round(255 i) uint8, laser_number the elevation bin (64 bins over the
  points' elevation range seen from `lidar_origin`), offset_ns from the azimuth over a
  100 ms spin.
- Cameras run at 20 Hz: each sweep gets its image at `+camera_offset_ns` (within the reader's
  25 ms tolerance) and, with `previous_images`, the one before it at `-50 ms +
  camera_offset_ns` (outside it); both hold the frame's JPEG bytes, and city_SE3_egovehicle
  has the sweep's pose at both image times (a static world), so motion compensation is the
  identity for these logs.
- Calibration comes from the first frame's cameras (names must be AV2 camera names);
  intrinsics.feather carries `distortion` k1, k2, k3 although the images are undistorted, as
  real logs do; up_lidar / down_lidar rows sit at `lidar_origin`.
- Annotations: every box whose category is in `categories`, at the sweep time, quaternion
  from yaw (qx = qy = 0), num_interior_pts counted on the stored (float16) points.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from aydiv_cli.frames import Frame
from aydiv_cli.sources.av2_format import matrix_to_quat
from aydiv_cli.sources.common import count_points, map_labels

SYNTH_TO_AV2 = {
    "car": "REGULAR_VEHICLE",
    "van": "LARGE_VEHICLE",
    "truck": "BOX_TRUCK",
    "pedestrian": "PEDESTRIAN",
    "cyclist": "BICYCLIST",
    "container": "MESSAGE_BOARD_TRAILER",
    "post": "BOLLARD",
    "mailbox": "SIGN",
    "barrier": "CONSTRUCTION_BARREL",
}
SWEEP_PERIOD_NS = 100_000_000
CAMERA_PERIOD_NS = 50_000_000


def _se3_columns(T: np.ndarray) -> dict[str, np.ndarray]:
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    q = matrix_to_quat(T[:, :3, :3])
    cols = dict(zip(("qw", "qx", "qy", "qz"), q.T, strict=True))
    cols.update(zip(("tx_m", "ty_m", "tz_m"), T[:, :3, 3].T, strict=True))
    return cols


def _write(path: Path, columns: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    feather.write_feather(pa.table(columns), path, compression="lz4")


def sweep_columns(points: np.ndarray, lidar_origin=(0.0, 0.0, 1.8)) -> dict[str, np.ndarray]:
    """The six sweep columns of AV2 from (N, >= 4) x, y, z, intensity points."""
    d = points[:, :3].astype(np.float64) - np.asarray(lidar_origin)
    elev = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
    lo, hi = (elev.min(), elev.max()) if len(elev) else (0.0, 1.0)
    beam = np.floor((elev - lo) / max(hi - lo, 1e-9) * 63.999).astype(np.uint8)
    az = np.arctan2(d[:, 1], d[:, 0])
    return {
        "x": points[:, 0].astype(np.float16),
        "y": points[:, 1].astype(np.float16),
        "z": points[:, 2].astype(np.float16),
        "intensity": np.round(np.clip(points[:, 3], 0, 1) * 255).astype(np.uint8),
        "laser_number": beam,
        "offset_ns": (2_600_000 + (az + np.pi) / (2 * np.pi) * 99_000_000).astype(np.int32),
    }


def write_av2_log(
    split_dir: str | Path,
    log_id: str,
    frames: list[Frame],
    start_ns: int = 315_966_265_259_836_000,
    camera_offset_ns: int = 8_000_000,
    categories: dict[str, str] = SYNTH_TO_AV2,
    lidar_origin=(0.0, 0.0, 1.8),
    distortion=(-0.25, -0.1, 0.08),
    annotations: bool = True,
    previous_images: bool = True,
) -> Path:
    """Write `frames` as log `<split_dir>/<log_id>`; return the log folder."""
    log = Path(split_dir) / log_id
    pose_ts, poses = [], []
    ann: dict[str, list] = {
        k: [] for k in ("timestamp_ns", "track_uuid", "category", "params", "num")
    }
    for k, frame in enumerate(frames):  # a loop over frames
        ts = start_ns + k * SWEEP_PERIOD_NS
        cols = sweep_columns(frame.points, lidar_origin)
        _write(log / "sensors" / "lidar" / f"{ts}.feather", cols)
        image_times = (ts + camera_offset_ns, ts + camera_offset_ns - CAMERA_PERIOD_NS)
        for t in (ts, *image_times):
            pose_ts.append(t)
            poses.append(frame.T_world_from_ego)
        for cam in frame.cameras:
            folder = log / "sensors" / "cameras" / cam.name
            folder.mkdir(parents=True, exist_ok=True)
            for t in image_times[: 2 if previous_images else 1]:
                (folder / f"{t}.jpg").write_bytes(cam.image)
        b = frame.boxes
        keep = np.isin(b.category.astype(str), list(categories))
        stored = np.stack([cols[c].astype(np.float32) for c in "xyz"], axis=1)
        ann["timestamp_ns"].append(np.full(keep.sum(), ts, np.int64))
        ann["track_uuid"].append(b.track_id[keep])
        ann["category"].append(map_labels(b.category[keep], categories))
        ann["params"].append(b.params[keep])
        ann["num"].append(count_points(stored, b.params[keep]).astype(np.int64))

    order = np.argsort(pose_ts, kind="stable")
    _write(
        log / "city_SE3_egovehicle.feather",
        {
            "timestamp_ns": np.asarray(pose_ts, np.int64)[order],
            **_se3_columns(np.stack(poses)[order]),
        },
    )
    cams = frames[0].cameras
    names = [c.name for c in cams] + ["up_lidar", "down_lidar"]
    lidar_T = np.eye(4)
    lidar_T[:3, 3] = lidar_origin
    T_ego_from_sensor = [np.linalg.inv(c.T_cam_from_ego) for c in cams] + [lidar_T, lidar_T]
    _write(
        log / "calibration" / "egovehicle_SE3_sensor.feather",
        {"sensor_name": names, **_se3_columns(np.stack(T_ego_from_sensor))},
    )
    k1, k2, k3 = distortion
    n = len(cams)
    _write(
        log / "calibration" / "intrinsics.feather",
        {
            "sensor_name": [c.name for c in cams],
            "fx_px": [c.K[0, 0] for c in cams],
            "fy_px": [c.K[1, 1] for c in cams],
            "cx_px": [c.K[0, 2] for c in cams],
            "cy_px": [c.K[1, 2] for c in cams],
            "k1": np.full(n, k1),
            "k2": np.full(n, k2),
            "k3": np.full(n, k3),
            "height_px": np.array([c.height for c in cams], np.uint16),
            "width_px": np.array([c.width for c in cams], np.uint16),
        },
    )
    if annotations:
        params = np.concatenate(ann["params"]) if ann["params"] else np.zeros((0, 7))
        yaw = params[:, 6]
        _write(
            log / "annotations.feather",
            {
                "timestamp_ns": np.concatenate(ann["timestamp_ns"]),
                "track_uuid": pa.array(np.concatenate(ann["track_uuid"]).tolist(), pa.string()),
                "category": pa.array(np.concatenate(ann["category"]).tolist(), pa.string()),
                "length_m": params[:, 3],
                "width_m": params[:, 4],
                "height_m": params[:, 5],
                "qw": np.cos(yaw / 2),
                "qx": np.zeros(len(yaw)),
                "qy": np.zeros(len(yaw)),
                "qz": np.sin(yaw / 2),
                "tx_m": params[:, 0],
                "ty_m": params[:, 1],
                "tz_m": params[:, 2],
                "num_interior_pts": np.concatenate(ann["num"]),
            },
        )
    return log
