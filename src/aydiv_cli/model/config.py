"""The preset's `model:` section: every size, threshold and stage choice of the detector.

Defaults are Voxel R-CNN's (OpenPCDet `voxel_rcnn_car.yaml` / PV-RCNN Waymo) where the
AYDIV paper gives no number; `presets/waymo.yaml` carries the paper's own numbers. Stage
choices (`image_backbone`, `fusion`, `roi_fusion`) are stage specs validated by each stage's
own `Config`. Levels of the sparse 3D CNN are numbered 1..4 (strides 1, 2, 4, 8).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from aydiv_cli.config.stage_spec import StageKind, StageSpec


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class MaxVoxels(_Section):
    train: int = Field(16000, gt=0, description="most voxels per sample when training")
    test: int = Field(40000, gt=0, description="most voxels per sample at inference")


class VoxelConfig(_Section):
    point_range: tuple[float, float, float, float, float, float] = Field(
        (0.0, -40.0, -3.0, 70.4, 40.0, 1.0),
        description="x_min, y_min, z_min, x_max, y_max, z_max (m, augmented ego frame)",
    )
    voxel_size: tuple[float, float, float] = Field((0.05, 0.05, 0.1), description="metres")
    max_points_per_voxel: int = Field(5, gt=0)
    max_voxels: MaxVoxels = Field(default_factory=MaxVoxels)
    point_features: list[str] = Field(
        default_factory=lambda: ["x", "y", "z", "intensity"],
        min_length=3,
        description="point features fed to the VFE, by name; the first three must be x, y, z",
    )

    @field_validator("point_features")
    @classmethod
    def _xyz_first(cls, v: list[str]) -> list[str]:
        if v[:3] != ["x", "y", "z"]:
            raise ValueError("the first three point features must be x, y, z")
        return v

    @model_validator(mode="after")
    def _range(self):
        r, s = self.point_range, self.voxel_size
        for a in range(3):
            if r[a + 3] <= r[a]:
                raise ValueError(f"point_range axis {a}: max must exceed min")
            if s[a] <= 0:
                raise ValueError("voxel_size must be positive")
        return self

    def grid_size(self) -> tuple[int, int, int]:
        """Voxels along (x, y, z)."""
        r, s = self.point_range, self.voxel_size
        return tuple(int(round((r[a + 3] - r[a]) / s[a])) for a in range(3))


class Backbone3DConfig(_Section):
    """Voxel R-CNN's VoxelBackBone8x: level 1 SubM blocks, levels 2-4 a strided sparse conv
    then SubM blocks, then `conv_out` (kernel (3,1,1), stride (2,1,1) in z) before the BEV."""

    channels: list[int] = Field(
        default_factory=lambda: [16, 32, 64, 64], min_length=4, max_length=4
    )
    blocks: list[int] = Field(
        default_factory=lambda: [1, 2, 2, 2],
        min_length=4,
        max_length=4,
        description="SubM conv blocks per level (after the strided conv on levels 2-4)",
    )
    out_channels: int = Field(
        128, gt=0, description="channels of conv_out (before height compression)"
    )


class BEVConfig(_Section):
    """OpenPCDet's BaseBEVBackbone: per level a strided conv + `layer_nums` convs, each level
    upsampled (transposed conv) to a common stride and concatenated."""

    layer_nums: list[int] = Field(default_factory=lambda: [5, 5])
    layer_strides: list[int] = Field(default_factory=lambda: [1, 2])
    num_filters: list[int] = Field(default_factory=lambda: [64, 128])
    upsample_strides: list[float] = Field(default_factory=lambda: [1, 2])
    num_upsample_filters: list[int] = Field(default_factory=lambda: [128, 128])
    raster: list[Literal["intensity_max", "density", "height_max"]] = Field(
        default_factory=list,
        description="hand-made BEV maps of the raw points concatenated to the 2D backbone's "
        "input (model.bev_raster; MV3D): intensity_max, density, height_max",
    )

    @model_validator(mode="after")
    def _lengths(self):
        n = len(self.layer_nums)
        lists = (self.layer_strides, self.num_filters, self.upsample_strides)
        if n == 0 or any(len(x) != n for x in lists) or len(self.num_upsample_filters) != n:
            raise ValueError(
                "layer_nums, layer_strides, num_filters, upsample_strides and "
                "num_upsample_filters must have the same non-zero length"
            )
        return self


class AnchorClassConfig(_Section):
    size: tuple[float, float, float] = Field(description="anchor length, width, height (m)")
    z: float = Field(description="anchor centre height (m, ego frame)")
    rotations: list[float] = Field(default_factory=lambda: [0.0, math.pi / 2], min_length=1)
    matched: float = Field(0.6, gt=0, le=1, description="nearest-BEV IoU >= this: positive")
    unmatched: float = Field(0.45, ge=0, le=1, description="nearest-BEV IoU < this: negative")

    @model_validator(mode="after")
    def _order(self):
        if self.unmatched > self.matched:
            raise ValueError("unmatched must not exceed matched")
        return self


def _default_anchors() -> dict[str, AnchorClassConfig]:
    """Waymo (OpenPCDet PV-RCNN) and KITTI (Voxel R-CNN) class names and anchor sizes."""
    veh = dict(size=(4.7, 2.1, 1.7), z=0.85, matched=0.55, unmatched=0.4)
    ped = dict(size=(0.91, 0.86, 1.73), z=0.865, matched=0.5, unmatched=0.35)
    cyc = dict(size=(1.78, 0.84, 1.78), z=0.89, matched=0.5, unmatched=0.35)
    sign = dict(size=(0.5, 0.5, 1.0), z=2.0, matched=0.5, unmatched=0.35)
    car_k = dict(size=(3.9, 1.6, 1.56), z=-1.0, matched=0.6, unmatched=0.45)
    ped_k = dict(size=(0.8, 0.6, 1.73), z=-0.6, matched=0.5, unmatched=0.35)
    cyc_k = dict(size=(1.76, 0.6, 1.73), z=-0.6, matched=0.5, unmatched=0.35)
    table = {"VEHICLE": veh, "PEDESTRIAN": ped, "CYCLIST": cyc, "SIGN": sign,
             "Car": car_k, "Pedestrian": ped_k, "Cyclist": cyc_k}  # fmt: skip
    return {k: AnchorClassConfig(**v) for k, v in table.items()}


class ProposalConfig(_Section):
    pre_max: int = Field(gt=0, description="best-scored boxes entering NMS")
    post_max: int = Field(gt=0, description="proposals kept after NMS")
    iou: float = Field(gt=0, le=1, description="rotated BEV IoU threshold of NMS")


class RPNLossWeights(_Section):
    cls: float = 1.0
    box: float = 2.0
    dir: float = 0.2


class RPNConfig(_Section):
    anchors: dict[str, AnchorClassConfig] = Field(
        default_factory=_default_anchors,
        description="per class name (the dataset's classes must all be present)",
    )
    num_dir_bins: int = Field(2, ge=1)
    dir_offset: float = Field(
        math.pi / 4, description="OpenPCDet DIR_OFFSET: where the bins start, in direction_frame"
    )
    direction_frame: Literal["ego", "view"] = Field(
        "ego",
        description="direction bins of the yaw itself (ego, OpenPCDet) or of the yaw relative "
        "to the anchor's bearing from the sensor (view: facing towards / away from it)",
    )
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    smooth_l1_beta: float = Field(1.0 / 9.0, gt=0)
    train: ProposalConfig = Field(
        default_factory=lambda: ProposalConfig(pre_max=9000, post_max=512, iou=0.8)
    )
    test: ProposalConfig = Field(
        default_factory=lambda: ProposalConfig(pre_max=1024, post_max=100, iou=0.7)
    )
    loss_weights: RPNLossWeights = Field(default_factory=RPNLossWeights)


class PoolLevelConfig(_Section):
    """Voxel query at one level: neighbours within +-query_range voxels (per axis x, y, z) of
    the grid point's voxel and within `radius` metres; the nearest `nsample` are pooled."""

    level: int = Field(ge=1, le=4)
    query_range: tuple[int, int, int] = (4, 4, 4)
    radius: float = Field(gt=0)
    nsample: int = Field(16, gt=0)
    mlp: list[int] = Field(default_factory=lambda: [32, 32], min_length=1)


class ImagePoolConfig(_Section):
    """Voxel query over F^SFFA (at the fusion level) for the image grid features."""

    query_range: tuple[int, int, int] = (4, 4, 4)
    radius: float = Field(1.6, gt=0)
    nsample: int = Field(16, gt=0)
    mlp: list[int] = Field(default_factory=lambda: [32, 32], min_length=1)


class RoISamplerConfig(_Section):
    """Voxel R-CNN's proposal target layer (OpenPCDet ProposalTargetLayer)."""

    rois_per_image: int = Field(128, gt=0)
    fg_fraction: float = Field(0.5, gt=0, le=1)
    fg_thresh: float = Field(0.55, description="3D IoU >= this: foreground (regressed)")
    bg_thresh: float = Field(0.55, description="3D IoU < this: background")
    hard_bg_lo: float = Field(0.1, description="background split: hard in [lo, bg_thresh)")
    hard_bg_ratio: float = Field(0.8, ge=0, le=1)
    easy_bg: Literal["uniform", "score"] = Field(
        "uniform",
        description="how the easy background (IoU < hard_bg_lo) is drawn: uniform (OpenPCDet), "
        "or score: the RPN's most confident ones first (mines confident false positives, "
        "e.g. look-alikes, which have no overlap with any box)",
    )
    cls_fg_thresh: float = Field(0.75, description="IoU target 1 from here")
    cls_bg_thresh: float = Field(0.25, description="IoU target 0 up to here")


class RCNNLossWeights(_Section):
    cls: float = 1.0
    reg: float = 1.0
    corner: float = 1.0
    dir: float = Field(1.0, description="the RoI direction branch's BCE (roi_head.direction)")


class RoIDirectionConfig(_Section):
    """The RoI direction branch (`model.roi_direction`): a PointNet over the raw points in each
    RoI says whether the object points opposite to it; off: the RPN's direction bin alone
    decides front from back (Voxel R-CNN, the paper)."""

    enabled: bool = True
    flip: float = Field(0.5, ge=0, le=1, description="share of its training RoIs turned by pi")
    samples: int = Field(64, gt=0, description="most points read per RoI")
    scale: float = Field(1.2, ge=1, description="RoI length and width enlarged by")
    margin: tuple[float, float, float] = Field(
        (0.3, 0.3, 0.2), description="metres added to each enlarged half-extent (x, y, z)"
    )
    colour: bool = Field(
        False,
        description="models with cameras: each point also carries the camera's colour where "
        "it projects (head and tail lamps, faces)",
    )
    point_mlp: list[int] = Field(default_factory=lambda: [32, 64], min_length=1)
    fc: list[int] = Field(default_factory=lambda: [64])


class RoIHeadConfig(_Section):
    grid_size: int = Field(6, ge=1, description="grid points per RoI axis")
    pool_levels: list[PoolLevelConfig] = Field(
        default_factory=lambda: [
            PoolLevelConfig(level=2, radius=0.4),
            PoolLevelConfig(level=3, radius=0.8),
            PoolLevelConfig(level=4, radius=1.6),
        ],
        min_length=1,
    )
    image_pool: ImagePoolConfig = Field(default_factory=ImagePoolConfig)
    camera_grid: bool = Field(
        False,
        description="with SFFA: the image grid features are pooled F^SFFA and also the image "
        "maps sampled at the grid points' projections, concatenated (without SFFA they are "
        "always the sampled maps; no effect where roi_fusion does not read the image)",
    )
    shared_fc: list[int] = Field(default_factory=lambda: [256, 256], min_length=1)
    cls_fc: list[int] = Field(default_factory=lambda: [256, 256])
    reg_fc: list[int] = Field(default_factory=lambda: [256, 256])
    dropout: float = Field(0.3, ge=0, lt=1)
    sampler: RoISamplerConfig = Field(default_factory=RoISamplerConfig)
    loss_weights: RCNNLossWeights = Field(default_factory=RCNNLossWeights)
    smooth_l1_beta: float = Field(1.0 / 9.0, gt=0)
    direction: RoIDirectionConfig = Field(default_factory=RoIDirectionConfig)

    @model_validator(mode="before")
    @classmethod
    def _direction_as_bool(cls, data):
        """`direction: true|false` (and `direction_flip`), as runs saved it before the branch."""
        if isinstance(data, dict) and isinstance(data.get("direction"), bool):
            data = dict(data)
            data["direction"] = {
                "enabled": data["direction"], "flip": data.pop("direction_flip", 0.5)
            }  # fmt: skip
        return data

    rpn_score_weight: float = Field(
        0.0,
        ge=0,
        le=1,
        description="final score = RoI confidence^(1-w) * RPN score^w (0: Voxel R-CNN's "
        "RoI confidence alone; 0.5: the geometric mean of two-stage CenterPoint / PV-RCNN++)",
    )
    score_thresh: float = Field(0.1, ge=0, le=1, description="drop detections below")
    nms_iou: float = Field(0.1, gt=0, le=1, description="final rotated NMS after refinement")
    nms_per_class: bool = Field(False, description="Voxel R-CNN: class-agnostic final NMS")
    max_detections: int = Field(100, gt=0, description="per frame")


class ImageInputConfig(_Section):
    """Network input of every camera: resized to fit `size` (aspect kept), padded
    bottom/right, normalised by `mean`/`std` (RGB, on 0..1 values)."""

    size: tuple[int, int] = Field((1024, 512), description="input width, height (pixels)")
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)


class ModelConfig(_Section):
    bn_momentum: float = Field(
        0.01, gt=0, le=1, description="momentum of every BatchNorm in the detector (OpenPCDet)"
    )
    voxel: VoxelConfig = Field(default_factory=VoxelConfig)
    backbone3d: Backbone3DConfig = Field(default_factory=Backbone3DConfig)
    bev: BEVConfig = Field(default_factory=BEVConfig)
    rpn: RPNConfig = Field(default_factory=RPNConfig)
    roi_head: RoIHeadConfig = Field(default_factory=RoIHeadConfig)
    image: ImageInputConfig = Field(default_factory=ImageInputConfig)
    image_backbone: Annotated[StageSpec, StageKind("image_backbone")] = Field(
        default_factory=lambda: StageSpec(name="none"),
        description="image (+ depth) encoder: gcfat, gcvit, swinv2, conv, none",
    )
    fusion: Annotated[StageSpec, StageKind("fusion")] = Field(
        default_factory=lambda: StageSpec(name="none"),
        description="voxel-to-image fusion: sffa, none (its config's `voxel_level` picks the "
        "3D CNN level it runs on, default 4 = stride 8)",
    )
    fusion_to_bev: bool = Field(
        True,
        description="concatenate F^SFFA to the fusion level's voxel features on the way to "
        "the BEV, so the RPN sees image evidence",
    )
    roi_fusion: Annotated[StageSpec, StageKind("roi_fusion")] = Field(
        default_factory=lambda: StageSpec(name="none"),
        description="per-grid-point LiDAR/image fusion in the RoI head: vga, concat, none",
    )
