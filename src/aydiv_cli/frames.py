"""In-memory frames: what source stages yield and what the frame cache stores.

Conventions: ego frame x forward / y left / z up (metres); boxes `(x, y, z, length, width,
height, yaw)` with the geometric centre and yaw CCW from +x wrapped to [-pi, pi); cameras in
the OpenCV frame with `K` 3x3, distortion `(k1, k2, p1, p2, k3)` and `T_cam_from_ego` 4x4;
transforms float64; timestamps integer microseconds; points float32 with named features,
the first four always `x, y, z, intensity` (intensity in [0, 1]).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX_PARAMS = ("x", "y", "z", "length", "width", "height", "yaw")
BASE_POINT_FEATURES = ("x", "y", "z", "intensity")


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Boxes:
    """Labelled 3D boxes of one frame as parallel arrays (struct of arrays).

    `label` is the preset class name, or None for a category the preset does not train on
    (e.g. KITTI's Van, kept because KITTI evaluation ignores it rather than counting it).
    `difficulty` is the dataset's own notion (Waymo 0 unset / 1 LEVEL_1 / 2 LEVEL_2; KITTI
    the easiest level the box belongs to, 0 easy / 1 moderate / 2 hard / 3 none).
    `truncation`, `occlusion`, `alpha` and `bbox2d` (left, top, right, bottom in the first
    camera's pixels) are KITTI label fields, NaN / -1 where a dataset has none.
    """

    params: np.ndarray  # (N, 7) float64
    label: np.ndarray  # (N,) object: str | None
    category: np.ndarray  # (N,) object: str
    num_points: np.ndarray  # (N,) int32
    difficulty: np.ndarray  # (N,) int8
    track_id: np.ndarray  # (N,) object: str
    truncation: np.ndarray = None  # (N,) float32, NaN = unknown
    occlusion: np.ndarray = None  # (N,) int8, -1 = unknown
    alpha: np.ndarray = None  # (N,) float32, NaN = unknown
    bbox2d: np.ndarray = None  # (N, 4) float32, NaN = unknown

    def __post_init__(self):
        n = len(self.params)
        self.params = np.asarray(self.params, dtype=np.float64).reshape(n, 7)
        self.label = np.asarray(self.label, dtype=object).reshape(n)
        self.category = np.asarray(self.category, dtype=object).reshape(n)
        self.num_points = np.asarray(self.num_points, dtype=np.int32).reshape(n)
        self.difficulty = np.asarray(self.difficulty, dtype=np.int8).reshape(n)
        self.track_id = np.asarray(self.track_id, dtype=object).reshape(n)
        self.truncation = _fill(self.truncation, n, np.float32, np.nan)
        self.occlusion = _fill(self.occlusion, n, np.int8, -1)
        self.alpha = _fill(self.alpha, n, np.float32, np.nan)
        self.bbox2d = _fill(self.bbox2d, (n, 4), np.float32, np.nan)

    def __len__(self) -> int:
        return len(self.params)

    @classmethod
    def empty(cls) -> Boxes:
        return cls(np.zeros((0, 7)), [], [], [], [], [])

    def select(self, index) -> Boxes:
        """A subset by boolean mask or integer index."""
        return Boxes(
            self.params[index],
            self.label[index],
            self.category[index],
            self.num_points[index],
            self.difficulty[index],
            self.track_id[index],
            self.truncation[index],
            self.occlusion[index],
            self.alpha[index],
            self.bbox2d[index],
        )


def _fill(value, shape, dtype, default) -> np.ndarray:
    if value is None:
        return np.full(shape, default, dtype=dtype)
    return np.asarray(value, dtype=dtype).reshape(shape)


@dataclass
class CameraImage:
    """One camera of a frame: encoded image bytes as the dataset shipped them + calibration.

    `depth_gt` is an optional dense ground-truth depth map (16-bit PNG, metres x 256,
    0 = none), which only the synthetic world can provide.
    """

    name: str
    image: bytes
    format: str  # "jpeg" | "png"
    width: int
    height: int
    K: np.ndarray  # (3, 3) float64
    dist: np.ndarray  # (5,) float64 OpenCV (k1, k2, p1, p2, k3)
    T_cam_from_ego: np.ndarray  # (4, 4) float64
    depth_gt: bytes | None = None

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.dist = np.asarray(self.dist, dtype=np.float64).reshape(5)
        self.T_cam_from_ego = np.asarray(self.T_cam_from_ego, dtype=np.float64).reshape(4, 4)
        self.width, self.height = int(self.width), int(self.height)

    def decode(self) -> np.ndarray:
        """The image as an RGB uint8 array (H, W, 3)."""
        import cv2

        bgr = cv2.imdecode(np.frombuffer(self.image, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"camera {self.name}: image bytes do not decode as {self.format}")
        return bgr[:, :, ::-1].copy()


@dataclass
class Frame:
    """One LiDAR sweep with its synchronised camera images and labels, in the ego frame."""

    frame_id: str  # "<segment>/<timestamp_us>", unique in its split
    segment: str
    timestamp_us: int
    T_world_from_ego: np.ndarray  # (4, 4) float64
    points: np.ndarray  # (N, F) float32
    point_features: tuple[str, ...] = BASE_POINT_FEATURES
    cameras: list[CameraImage] = field(default_factory=list)
    boxes: Boxes = field(default_factory=Boxes.empty)

    def __post_init__(self):
        self.T_world_from_ego = np.asarray(self.T_world_from_ego, dtype=np.float64).reshape(4, 4)
        self.point_features = tuple(self.point_features)
        self.points = np.asarray(self.points, dtype=np.float32).reshape(
            -1, len(self.point_features)
        )
        self.timestamp_us = int(self.timestamp_us)

    def camera(self, name: str) -> CameraImage:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"frame {self.frame_id} has no camera {name!r}")
