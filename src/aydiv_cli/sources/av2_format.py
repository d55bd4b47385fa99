"""Argoverse 2 sensor-dataset files: feather tables, SE(3) rows, poses and camera sync.

Conventions (shared/notes/DATA_FORMATS.md §2):
- SE(3) rows `qw, qx, qy, qz, tx_m, ty_m, tz_m` are scalar-first quaternions; the named
  transform maps the second frame to the first (`egovehicle_SE3_sensor` = T_ego_from_sensor,
  `city_SE3_egovehicle` = T_city_from_ego, an annotation = T_ego_from_object).
- Box yaw = atan2(2 (qw qz + qx qy), 1 - 2 (qy^2 + qz^2)) (the z angle of av2's x-y-z Euler
  decomposition); the centre is `t`; l, w, h run along the object's x, y, z.
- Cameras are OpenCV already: T_cam_from_ego = inv(T_ego_from_cam); images are distributed
  undistorted, so dist = 0 whatever intrinsics.feather's k1..k3 say.
- Sync: per sweep and camera the nearest image, rejected beyond the tolerance (av2's
  SynchronizationDB: half the 20 Hz camera period, 25 ms).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import torch

from aydiv_cli.geometry.transforms import quaternion_to_matrix
from aydiv_cli.sources.common import BadFile, require_columns, require_numeric

RING_CAMERAS = (
    "ring_front_center",
    "ring_front_left",
    "ring_front_right",
    "ring_rear_left",
    "ring_rear_right",
    "ring_side_left",
    "ring_side_right",
)
STEREO_CAMERAS = ("stereo_front_left", "stereo_front_right")
LIDAR_COLUMNS = ("x", "y", "z", "intensity", "laser_number", "offset_ns")
SE3_COLUMNS = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
INTRINSICS_COLUMNS = ("sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "height_px", "width_px")
ANNOTATION_COLUMNS = (
    "timestamp_ns",
    "track_uuid",
    "category",
    "length_m",
    "width_m",
    "height_m",
    *SE3_COLUMNS,
    "num_interior_pts",
)
CATEGORIES = (
    "ANIMAL", "ARTICULATED_BUS", "BICYCLE", "BICYCLIST", "BOLLARD", "BOX_TRUCK", "BUS",
    "CONSTRUCTION_BARREL", "CONSTRUCTION_CONE", "DOG", "LARGE_VEHICLE", "MESSAGE_BOARD_TRAILER",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN", "MOTORCYCLE", "MOTORCYCLIST", "OFFICIAL_SIGNALER",
    "PEDESTRIAN", "RAILED_VEHICLE", "REGULAR_VEHICLE", "SCHOOL_BUS", "SIGN", "STOP_SIGN",
    "STROLLER", "TRAFFIC_LIGHT_TRAILER", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER", "WHEELCHAIR",
    "WHEELED_DEVICE", "WHEELED_RIDER",
)  # fmt: skip
STRING_COLUMNS = ("sensor_name", "track_uuid", "category")  # every other column holds numbers
NOT_EVALUATED = ("ANIMAL", "OFFICIAL_SIGNALER", "RAILED_VEHICLE", "TRAFFIC_LIGHT_TRAILER")


def read_feather(path: Path, required=()) -> pa.Table:
    """A feather table; BadFile when it is missing, corrupt or lacks a `required` column."""
    if not path.exists():
        raise BadFile(path, "missing file")
    try:
        table = feather.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as e:
        raise BadFile(path, f"corrupt feather file ({type(e).__name__}: {e})") from None
    require_columns(table, required, path)
    require_numeric(table, [c for c in required if c not in STRING_COLUMNS], path)
    return table


def column(table: pa.Table, name: str, dtype=np.float64) -> np.ndarray:
    return table.column(name).to_numpy().astype(dtype, copy=False)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Scalar-first quaternions (N, 4) -> rotations (N, 3, 3) (normalised first)."""
    return quaternion_to_matrix(torch.from_numpy(np.array(q, dtype=np.float64))).numpy()


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) -> scalar-first unit quaternions (N, 4) with qw >= 0."""
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    m = R
    # The largest of 4 w^2, 4 x^2, 4 y^2, 4 z^2 gives a well-conditioned branch per rotation.
    d = np.stack(
        [
            1 + m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2],
            1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        axis=1,
    )
    k = d.argmax(axis=1)
    s = np.sqrt(np.maximum(d[np.arange(len(m)), k], 1e-300))  # = 2 |q_k|
    a = m[:, 2, 1] - m[:, 1, 2]
    b = m[:, 0, 2] - m[:, 2, 0]
    c = m[:, 1, 0] - m[:, 0, 1]
    p = m[:, 0, 1] + m[:, 1, 0]
    q_ = m[:, 0, 2] + m[:, 2, 0]
    r = m[:, 1, 2] + m[:, 2, 1]
    cand = np.stack(
        [
            np.stack([s * s, a, b, c], 1),
            np.stack([a, s * s, p, q_], 1),
            np.stack([b, p, s * s, r], 1),
            np.stack([c, q_, r, s * s], 1),
        ],
        axis=1,
    )[np.arange(len(m)), k] / (2 * s[:, None])
    cand *= np.where(cand[:, :1] < 0, -1.0, 1.0)
    return cand / np.linalg.norm(cand, axis=1, keepdims=True)


def se3_from_table(table: pa.Table) -> np.ndarray:
    """(N, 4, 4) transforms from the qw..tz_m columns."""
    q = np.stack([column(table, c) for c in SE3_COLUMNS[:4]], axis=1)
    t = np.stack([column(table, c) for c in SE3_COLUMNS[4:]], axis=1)
    T = np.tile(np.eye(4), (len(q), 1, 1))
    T[:, :3, :3] = quat_to_matrix(q)
    T[:, :3, 3] = t
    return T


def yaw_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def nearest(sorted_ts: np.ndarray, query: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """Index into `sorted_ts` of the nearest value to each query, -1 beyond the tolerance."""
    if len(sorted_ts) == 0:
        return np.full(len(query), -1, dtype=np.int64)
    hi = np.searchsorted(sorted_ts, query).clip(0, len(sorted_ts) - 1)
    lo = (hi - 1).clip(0)
    pick = np.where(np.abs(sorted_ts[lo] - query) <= np.abs(sorted_ts[hi] - query), lo, hi)
    return np.where(np.abs(sorted_ts[pick] - query) <= tolerance_ns, pick, -1)


def timestamps_in(folder: Path, suffix: str) -> np.ndarray:
    """Sorted int64 timestamps of the `<ts_ns><suffix>` files in a folder (others ignored)."""
    if not folder.is_dir():
        return np.zeros(0, dtype=np.int64)
    stems = [p.name[: -len(suffix)] for p in folder.iterdir() if p.name.endswith(suffix)]
    return np.array(sorted(int(s) for s in stems if s.isdigit()), dtype=np.int64)
