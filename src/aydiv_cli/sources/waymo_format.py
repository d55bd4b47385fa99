"""Waymo Open Dataset v2 parquet components: layout, column names, enums, transforms, cameras.

Conventions (shared/notes/DATA_FORMATS.md §1):
- Files are `<root>/<split>/<component>/<segment_context_name>.parquet`; keys are
  `key.<field>`, payload columns `[<Component>].<dotted.path>`; transforms are 16 numbers,
  row-major, `T_vehicle_from_<sensor>` for extrinsics and `T_world_from_vehicle` for poses.
- Enums arrive as integers (the v2 code: int8) or as names (the public files: 'FRONT');
  both decode to the integer codes below, names case-insensitively and with or without the
  `TYPE_` prefix of box types. Transforms arrive as float64 or float32 and become float64.
- Waymo's camera frame is x forward (optical axis), y left, z up; OpenCV's is z forward,
  x right, y down: `T_cam_from_ego = [R_cv_from_wod | 0] inv(extrinsic)`, K from f_u, f_v,
  c_u, c_v, and dist = (k1, k2, p1, p2, k3) kept (Waymo images are raw, i.e. distorted).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from aydiv_cli.sources.common import BadFile

COMPONENTS = (
    "lidar",
    "lidar_calibration",
    "lidar_pose",
    "vehicle_pose",
    "lidar_box",
    "camera_image",
    "camera_calibration",
)
KEY_SEGMENT = "key.segment_context_name"
KEY_TS = "key.frame_timestamp_micros"
KEY_LASER = "key.laser_name"
KEY_CAMERA = "key.camera_name"
KEY_OBJECT = "key.laser_object_id"

LASER_NAMES = {"UNKNOWN": 0, "TOP": 1, "FRONT": 2, "SIDE_LEFT": 3, "SIDE_RIGHT": 4, "REAR": 5}
CAMERA_NAMES = {
    "UNKNOWN": 0,
    "FRONT": 1,
    "FRONT_LEFT": 2,
    "FRONT_RIGHT": 3,
    "SIDE_LEFT": 4,
    "SIDE_RIGHT": 5,
}
BOX_TYPES = {
    "TYPE_UNKNOWN": 0,
    "TYPE_VEHICLE": 1,
    "TYPE_PEDESTRIAN": 2,
    "TYPE_SIGN": 3,
    "TYPE_CYCLIST": 4,
}
TOP = LASER_NAMES["TOP"]


def ri_values(component: str, ret: int) -> str:
    """Column of a range image's flat values, e.g. ('lidar', 1)."""
    cls = {"lidar": "LiDARComponent", "lidar_pose": "LiDARPoseComponent"}[component]
    return f"[{cls}].range_image_return{ret}.values"


def ri_shape(component: str, ret: int) -> str:
    return ri_values(component, ret)[: -len("values")] + "shape"


CALIB_EXTRINSIC = "[LiDARCalibrationComponent].extrinsic.transform"
BEAM_MIN = "[LiDARCalibrationComponent].beam_inclination.min"
BEAM_MAX = "[LiDARCalibrationComponent].beam_inclination.max"
BEAM_VALUES = "[LiDARCalibrationComponent].beam_inclination.values"
VEHICLE_POSE = "[VehiclePoseComponent].world_from_vehicle.transform"

_BOX = "[LiDARBoxComponent]"
BOX_CENTER = tuple(f"{_BOX}.box.center.{a}" for a in "xyz")
BOX_SIZE = tuple(f"{_BOX}.box.size.{a}" for a in "xyz")
BOX_HEADING = f"{_BOX}.box.heading"
BOX_TYPE = f"{_BOX}.type"
BOX_NUM_POINTS = f"{_BOX}.num_lidar_points_in_box"
BOX_NUM_TOP_POINTS = f"{_BOX}.num_top_lidar_points_in_box"
BOX_DIFFICULTY = f"{_BOX}.difficulty_level.detection"
BOX_TRACKING_DIFFICULTY = f"{_BOX}.difficulty_level.tracking"
BOX_SPEED = tuple(f"{_BOX}.speed.{a}" for a in "xyz")
BOX_ACCELERATION = tuple(f"{_BOX}.acceleration.{a}" for a in "xyz")

CAMERA_IMAGE = "[CameraImageComponent].image"
CAMERA_POSE = "[CameraImageComponent].pose.transform"
CAMERA_POSE_TIME = "[CameraImageComponent].pose_timestamp"
_CAL = "[CameraCalibrationComponent]"
CAMERA_INTRINSIC = tuple(
    f"{_CAL}.intrinsic.{k}" for k in ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")
)
CAMERA_EXTRINSIC = f"{_CAL}.extrinsic.transform"
CAMERA_WIDTH = f"{_CAL}.width"
CAMERA_HEIGHT = f"{_CAL}.height"
CAMERA_SHUTTER = f"{_CAL}.rolling_shutter_direction"
#: the columns that hold text, bytes or an enum (string or int8); every other holds numbers
TEXT_COLUMNS = (KEY_SEGMENT, KEY_LASER, KEY_CAMERA, KEY_OBJECT, BOX_TYPE, CAMERA_IMAGE)

#: OpenCV camera axes from Waymo camera axes: x_cv = -y_wod, y_cv = -z_wod, z_cv = x_wod.
R_CV_FROM_WOD = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def decode_enum(arr: pa.Array | pa.ChunkedArray, names: dict[str, int], path, field) -> np.ndarray:
    """Integer codes of an enum column stored as integers or as names."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    if pa.types.is_dictionary(arr.type):
        arr = arr.dictionary_decode()
    if arr.null_count:
        raise BadFile(path, f"{field}: null enum value")
    if pa.types.is_integer(arr.type):
        return arr.to_numpy().astype(np.int64)
    if not (pa.types.is_string(arr.type) or pa.types.is_large_string(arr.type)):
        raise BadFile(path, f"{field}: expected an integer or string enum, got {arr.type}")
    values = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=str)
    uniq, inverse = np.unique(values, return_inverse=True)
    codes = []
    for name in uniq:
        key = name.rsplit(".", 1)[-1].upper()
        code = names.get(key, names.get(f"TYPE_{key}"))
        if code is None:
            raise BadFile(path, f"{field}: unknown value {str(name)!r} (known: {', '.join(names)})")
        codes.append(code)
    return np.array(codes, dtype=np.int64)[inverse.reshape(-1)]


def enum_name(code: int, names: dict[str, int]) -> str:
    for name, c in names.items():
        if c == code:
            return name
    return f"UNKNOWN_{code}"


def transforms(arr: pa.Array | pa.ChunkedArray, path, field) -> np.ndarray:
    """(N, 4, 4) float64 from a column of 16 numbers per row (float32 or float64)."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    if arr.null_count:
        raise BadFile(path, f"{field}: null transform")
    flat = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
    if flat.size != 16 * len(arr):
        raise BadFile(path, f"{field}: expected 16 numbers per row")
    return flat.reshape(-1, 4, 4)


def camera_to_opencv(intrinsic: np.ndarray, extrinsic: np.ndarray):
    """(K, dist, T_cam_from_vehicle) from (f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3) and
    T_vehicle_from_camera (Waymo camera frame)."""
    f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3 = np.asarray(intrinsic, dtype=np.float64)
    K = np.array([[f_u, 0.0, c_u], [0.0, f_v, c_v], [0.0, 0.0, 1.0]])
    M = np.eye(4)
    M[:3, :3] = R_CV_FROM_WOD
    return K, np.array([k1, k2, p1, p2, k3]), M @ np.linalg.inv(extrinsic)


def opencv_to_camera(K: np.ndarray, dist: np.ndarray, T_cam_from_vehicle: np.ndarray):
    """The inverse of `camera_to_opencv`: (intrinsic (9,), T_vehicle_from_camera (4, 4))."""
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=np.float64)
    intrinsic = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], k1, k2, p1, p2, k3])
    M = np.eye(4)
    M[:3, :3] = R_CV_FROM_WOD
    return intrinsic, np.linalg.inv(T_cam_from_vehicle) @ M
