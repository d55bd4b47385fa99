"""From frames to network batches: samples (numpy, one per frame) and their collation.

    builder = SampleBuilder.for_preset(preset)         # or .for_split(loaded, cache_dir, split)
    sample = builder(frame)                             # decode, resize, select classes
    sample = sample.augmented(global_transform(rotation=0.3, flip_y=True, scale=1.05))
    batch = collate([sample, ...]).to(device)

A `Sample` holds the frame's points (the model's point features), its GT boxes as class
indices, its cameras already resized to the network input, and `T_aug_from_ego`, the 4x4
of the augmentation applied to its points and boxes (identity until augmented).
`Sample.augmented(T)` applies a further z-axis similarity transform (rotation about z,
mirror, uniform scale, translation) to points and boxes and composes it into
`T_aug_from_ego`; every projection into a camera maps back with its inverse, so cameras keep
their original geometry.

Readings chosen:
- GT boxes whose label is None (categories the preset does not train on, e.g. synth's
  look-alike distractors) are *dropped*: they are plain background. The distractors are
  LiDAR-identical to real objects; only the camera tells them apart, and a detector that must
  learn "this is not a car" needs those anchors and RoIs to be negatives, not ignored.
- Images are resized to fit `model.image.size` with their aspect ratio kept (area
  interpolation when shrinking, bilinear when enlarging) and padded bottom/right with zeros
  (after normalisation); K is scaled with the OpenCV pixel-centre convention
  (c' = (c + 0.5) s - 0.5); `image_size` is the real image's (width, height) in input pixels.
- Depth maps are resized without blurring: when shrinking, each input-resolution pixel takes
  the nearest depth of the source pixels that fall in it (a min-pool of valid depths, so
  sparse LiDAR depth keeps every point's pixel); when enlarging, nearest neighbour.
- Depth comes from `depth.maps.depth_for_frame`: the builder's
  `depth_cache` / `depth_stage` when given (e.g. `DepthCache.find(...)` and
  `depth.maps.make_stage(loaded)`: completed depth, what GCFAT is meant to see), else the
  sparse LiDAR depth; or the caller passes the per-camera maps to `builder(frame, maps)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.depth.maps import depth_for_frame, depth_inputs
from aydiv_cli.frames import Frame
from aydiv_cli.preset.loader import LoadedPreset

__all__ = [
    "Batch",
    "Sample",
    "SampleBuilder",
    "collate",
    "fit_size",
    "global_transform",
    "image_needs",
    "resize_depth",
    "scale_intrinsics",
]


# -- geometry of the network input ------------------------------------------------------------


def fit_size(width: int, height: int, in_w: int, in_h: int) -> tuple[int, int]:
    """Size (w, h) of an image fitted into (in_w, in_h) with its aspect ratio kept."""
    s = min(in_w / width, in_h / height)
    return min(in_w, max(1, round(width * s))), min(in_h, max(1, round(height * s)))


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of an image resized by (sx, sy), pixel centres at integers (OpenCV)."""
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, 0] *= sx
    K2[0, 1] *= sx
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 1] *= sy
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def resize_depth(depth: np.ndarray, width: int, height: int) -> np.ndarray:
    """Depth (h, w) (0 = none) to (height, width): min-pool of valid depths when shrinking,
    nearest neighbour when enlarging; never interpolates between depths."""
    h, w = depth.shape
    if (w, h) == (width, height):
        return depth.astype(np.float32, copy=True)
    if width <= w and height <= h and w % width == 0 and h % height == 0:
        # whole-number factors: the same min-pool as below, as a minimum over the fy * fx
        # strided views of the map (a loop over block offsets): 1 ms instead of the scatter's
        # 11 ms for a 1024x512 map to 512x256 (one thread, side by side)
        fy, fx = h // height, w // width
        valid = np.where(depth > 0, depth, np.inf).astype(np.float32, copy=False)
        pooled = np.minimum.reduce([valid[i::fy, j::fx] for i in range(fy) for j in range(fx)])
        pooled[np.isinf(pooled)] = 0
        return pooled
    if width <= w and height <= h:
        v, u = np.nonzero(depth > 0)
        tu = np.minimum(((u + 0.5) * (width / w)).astype(np.int64), width - 1)
        tv = np.minimum(((v + 0.5) * (height / h)).astype(np.int64), height - 1)
        flat = torch.full((height * width,), float("inf"), dtype=torch.float32)
        vals = torch.from_numpy(depth[v, u].astype(np.float32))
        flat.scatter_reduce_(0, torch.from_numpy(tv * width + tu), vals, reduce="amin")
        flat[torch.isinf(flat)] = 0
        return flat.view(height, width).numpy()
    import cv2

    return cv2.resize(depth.astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)


def global_transform(
    rotation: float = 0.0, flip_y: bool = False, scale: float = 1.0, translation=(0.0, 0.0, 0.0)
) -> np.ndarray:
    """4x4 augmentation: mirror y (if flip_y), then rotate about z, scale, translate."""
    F = np.diag([1.0, -1.0 if flip_y else 1.0, 1.0, 1.0])
    c, s = math.cos(rotation), math.sin(rotation)
    R = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=np.float64)
    S = np.diag([scale, scale, scale, 1.0])
    T = np.eye(4)
    T[:3, 3] = translation
    return T @ S @ R @ F


def transform_boxes(boxes: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Boxes (M, 7) under a z-axis similarity T (rotation about z, mirror, uniform scale)."""
    A = T[:3, :3]
    det = np.linalg.det(A)
    scale = abs(det) ** (1.0 / 3.0)
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[:, :3] = boxes[:, :3] @ A.T + T[:3, 3]
    out[:, 3:6] = boxes[:, 3:6] * scale
    heading = np.stack([np.cos(boxes[:, 6]), np.sin(boxes[:, 6]), np.zeros(len(boxes))], 1) @ A.T
    yaw = np.arctan2(heading[:, 1], heading[:, 0])
    out[:, 6] = (yaw + np.pi) % (2 * np.pi) - np.pi
    return out


def image_needs(model_cfg) -> tuple[bool, bool]:
    """(images, depth): whether a model config's image backbone needs images and depth maps,
    from the stage class's declared capabilities (nothing is built)."""
    cls = model_cfg.image_backbone.stage_class("image_backbone")
    return cls.provides_features, cls.provides_features and cls.uses_depth


# -- samples -----------------------------------------------------------------------------------


@dataclass
class Sample:
    frame_id: str
    points: np.ndarray  # (N, F) float32, the model's point features (x, y, z first)
    boxes: np.ndarray  # (M, 7) float64, augmented ego frame
    labels: np.ndarray  # (M,) int64 class index into the preset's classes
    T_aug_from_ego: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4) float64
    images: np.ndarray | None = None  # (C, 3, H, W) float32 normalised, padded
    depth: np.ndarray | None = None  # (C, 1, H, W) float32 metres, 0 = none
    K: np.ndarray | None = None  # (C, 3, 3) of the input image
    dist: np.ndarray | None = None  # (C, 5)
    T_cam_from_ego: np.ndarray | None = None  # (C, 4, 4)
    image_size: np.ndarray | None = None  # (C, 2) (width, height) of the real image
    camera_names: tuple[str, ...] = ()

    def augmented(self, T: np.ndarray) -> Sample:
        """This sample with the z-axis similarity T applied to points and boxes and recorded."""
        T = np.asarray(T, dtype=np.float64)
        A = T[:3, :3]
        if not (
            np.allclose(A[2], [0, 0, A[2, 2]], atol=1e-9) and np.allclose(A[:2, 2], 0, atol=1e-9)
        ):
            raise ValueError("augmentation must be a rotation about z, mirror, scale, translation")
        pts = self.points.copy()
        pts[:, :3] = (self.points[:, :3].astype(np.float64) @ A.T + T[:3, 3]).astype(np.float32)
        return replace(
            self,
            points=pts,
            boxes=transform_boxes(self.boxes, T),
            T_aug_from_ego=T @ self.T_aug_from_ego,
        )


class SampleBuilder:
    """Frame (+ optional per-camera depth maps) -> Sample, as the model's config asks."""

    def __init__(
        self, classes, model_cfg, images: bool, depth: bool, depth_cache=None, depth_stage=None
    ):
        self.classes = list(classes)
        self.class_index = {c: i for i, c in enumerate(self.classes)}
        self.point_features = list(model_cfg.voxel.point_features)
        self.input_size = tuple(model_cfg.image.size)
        self.mean = np.asarray(model_cfg.image.mean, dtype=np.float32)
        self.std = np.asarray(model_cfg.image.std, dtype=np.float32)
        self.images = images
        self.depth = depth and images
        self.depth_cache = depth_cache
        self.depth_stage = depth_stage

    @classmethod
    def for_preset(cls, preset, depth_cache=None, depth_stage=None) -> SampleBuilder:
        """The builder a preset's detector needs (images / depth only when it uses them)."""
        preset = getattr(preset, "preset", preset)
        images, depth = image_needs(preset.model)
        return cls(preset.dataset.classes, preset.model, images, depth, depth_cache, depth_stage)

    @classmethod
    def for_split(cls, loaded: LoadedPreset, cache_dir, split: str) -> SampleBuilder:
        """The builder for one cache split, with the preset's depth method (cached or live)."""
        _, depth = image_needs(loaded.preset.model)
        return cls.for_preset(loaded, *depth_inputs(loaded, cache_dir, split, depth))

    def _points(self, frame: Frame) -> np.ndarray:
        names = list(frame.point_features)
        missing = [f for f in self.point_features if f not in names]
        if missing:
            raise ValueError(
                f"frame {frame.frame_id}: points lack feature(s) {missing} (has {names})"
            )
        cols = [names.index(f) for f in self.point_features]
        return np.ascontiguousarray(frame.points[:, cols], dtype=np.float32)

    def __call__(self, frame: Frame, depth_maps: dict[str, np.ndarray] | None = None) -> Sample:
        lab = frame.boxes.label
        known = np.array([lb is not None and lb in self.class_index for lb in lab], dtype=bool)
        labels = np.array([self.class_index[lb] for lb in lab[known]], dtype=np.int64)
        sample = Sample(
            frame_id=frame.frame_id,
            points=self._points(frame),
            boxes=frame.boxes.params[known].astype(np.float64),
            labels=labels,
        )
        if not self.images:
            return sample
        if not frame.cameras:
            raise ValueError(f"frame {frame.frame_id}: the model needs images but it has none")
        in_w, in_h = self.input_size
        n = len(frame.cameras)
        images = np.zeros((n, 3, in_h, in_w), dtype=np.float32)
        depth = np.zeros((n, 1, in_h, in_w), dtype=np.float32) if self.depth else None
        Ks = np.zeros((n, 3, 3))
        sizes = np.zeros((n, 2))
        if depth is not None and depth_maps is None:
            depth_maps = depth_for_frame(frame, self.depth_cache, self.depth_stage)
        import cv2

        for c, cam in enumerate(frame.cameras):  # a loop over cameras
            rgb = cam.decode()
            h, w = rgb.shape[:2]
            nw, nh = fit_size(w, h, in_w, in_h)
            interp = cv2.INTER_AREA if nw < w else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (nw, nh), interpolation=interp) if (nw, nh) != (w, h) else rgb
            img = (rgb.astype(np.float32) / 255.0 - self.mean) / self.std
            images[c, :, :nh, :nw] = img.transpose(2, 0, 1)
            Ks[c] = scale_intrinsics(cam.K, nw / w, nh / h)
            sizes[c] = (nw, nh)
            if depth is not None:
                d = depth_maps.get(cam.name)
                if d is None:
                    raise ValueError(f"frame {frame.frame_id}: no depth map for camera {cam.name}")
                if d.shape != (h, w):
                    raise ValueError(
                        f"frame {frame.frame_id} camera {cam.name}: depth map {d.shape} does "
                        f"not match the image ({h}, {w})"
                    )
                depth[c, 0, :nh, :nw] = resize_depth(d, nw, nh)
        return replace(
            sample,
            images=images,
            depth=depth,
            K=Ks,
            dist=np.stack([cam.dist for cam in frame.cameras]),
            T_cam_from_ego=np.stack([cam.T_cam_from_ego for cam in frame.cameras]),
            image_size=sizes,
            camera_names=tuple(cam.name for cam in frame.cameras),
        )


# -- batches -----------------------------------------------------------------------------------


@dataclass
class Batch:
    points: torch.Tensor  # (P, 1 + F) float32: sample index, then the point features
    gt_boxes: torch.Tensor  # (B, M, 7) float32, zero-padded
    gt_labels: torch.Tensor  # (B, M) int64 class index, -1 = padding
    T_aug_from_ego: torch.Tensor  # (B, 4, 4) float64
    cameras: CameraBatch | None
    frame_ids: list[str]

    @property
    def batch_size(self) -> int:
        return len(self.frame_ids)

    def to(self, device) -> Batch:
        cams = None
        if self.cameras is not None:
            c = self.cameras
            cams = CameraBatch(
                **{
                    k: (None if getattr(c, k) is None else getattr(c, k).to(device))
                    for k in c.__dataclass_fields__
                }
            )
        return Batch(
            self.points.to(device),
            self.gt_boxes.to(device),
            self.gt_labels.to(device),
            self.T_aug_from_ego.to(device),
            cams,
            list(self.frame_ids),
        )


def collate(samples: list[Sample]) -> Batch:
    """Concatenate points (with a sample-index column), pad boxes and cameras."""
    b = len(samples)
    pts = [
        np.concatenate([np.full((len(s.points), 1), i, np.float32), s.points], 1)
        for i, s in enumerate(samples)
    ]
    m = max([len(s.boxes) for s in samples] + [0])
    boxes = np.zeros((b, m, 7), np.float32)
    labels = np.full((b, m), -1, np.int64)
    for i, s in enumerate(samples):
        boxes[i, : len(s.boxes)] = s.boxes
        labels[i, : len(s.labels)] = s.labels
    T_aug = torch.from_numpy(np.stack([s.T_aug_from_ego for s in samples]).astype(np.float64))
    cameras = None
    if b and samples[0].images is not None:
        if any(s.images is None for s in samples):
            raise ValueError("collate: some samples have images and some do not")
        c = max(len(s.images) for s in samples)
        _, _, h, w = samples[0].images.shape
        images = np.zeros((b, c, 3, h, w), np.float32)
        with_depth = samples[0].depth is not None
        depth = np.zeros((b, c, 1, h, w), np.float32) if with_depth else None
        K = np.tile(np.eye(3), (b, c, 1, 1))
        dist = np.zeros((b, c, 5))
        T = np.tile(np.eye(4), (b, c, 1, 1))
        size = np.zeros((b, c, 2))
        valid = np.zeros((b, c), bool)
        for i, s in enumerate(samples):
            n = len(s.images)
            images[i, :n] = s.images
            if with_depth:
                depth[i, :n] = s.depth
            K[i, :n], dist[i, :n], T[i, :n], size[i, :n] = (
                s.K,
                s.dist,
                s.T_cam_from_ego,
                s.image_size,
            )
            valid[i, :n] = True
        cameras = CameraBatch(
            images=torch.from_numpy(images),
            depth=None if depth is None else torch.from_numpy(depth),
            K=torch.from_numpy(K),
            dist=torch.from_numpy(dist),
            T_cam_from_ego=torch.from_numpy(T),
            image_size=torch.from_numpy(size),
            valid=torch.from_numpy(valid),
            T_aug_from_ego=T_aug,
        )
    return Batch(
        points=torch.from_numpy(np.concatenate(pts) if pts else np.zeros((0, 5), np.float32)),
        gt_boxes=torch.from_numpy(boxes),
        gt_labels=torch.from_numpy(labels),
        T_aug_from_ego=T_aug,
        cameras=cameras,
        frame_ids=[s.frame_id for s in samples],
    )
