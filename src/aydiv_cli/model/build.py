"""Preset -> the detector's parts -> the detector (the parts are built here and passed in).

    det = build_detector(preset)                  # a Preset or LoadedPreset with `model:`
    det = build_model(model_cfg, classes)         # a validated model section
    check_composition(preset.model, classes)      # the same usage errors, nothing built

Which parts exist is read from the stage classes' declared capabilities (`provides_features`,
`adds_features`, `uses_image`), never from stage names; each part reports its channels and
stride to the next when built. Parts are built in a fixed order (image backbone, fusion,
sparse 3D CNN, BEV, RPN, RoI head), so a seed gives the same initial weights.

Combinations: `roi_fusion` vga/concat need an image backbone; with `fusion: sffa` their image
grid features are pooled from F^SFFA, with `fusion: none` sampled from the image maps; an
image backbone or an SFFA whose output nothing consumes is a usage error.
"""

from __future__ import annotations

from aydiv_cli.errors import UsageError
from aydiv_cli.model.anchors import AnchorGenerator
from aydiv_cli.model.backbone3d import SparseBackbone3D
from aydiv_cli.model.bev import BEVBackbone
from aydiv_cli.model.config import ModelConfig
from aydiv_cli.model.detector import Detector
from aydiv_cli.model.roi_direction import PointDirection
from aydiv_cli.model.roi_head import RoIHead
from aydiv_cli.model.rpn import RPNHead


def fusion_level(cfg: ModelConfig) -> int:
    """The sparse-CNN level (1..4) the fusion stage fuses: its config's `voxel_level`, else 4."""
    fl = getattr(cfg.fusion.config, "voxel_level", None)
    fl = 4 if fl is None else int(fl)
    if not 1 <= fl <= 4:
        raise UsageError(f"model.fusion.config.voxel_level must be 1..4, got {fl}")
    return fl


def check_composition(cfg: ModelConfig, classes: list[str]) -> None:
    """UsageError when the model's stages do not compose (from their declared capabilities)."""
    fusion_level(cfg)
    has_image = cfg.image_backbone.stage_class("image_backbone").provides_features
    fusion_cls = cfg.fusion.stage_class("fusion")
    has_fusion = has_image and fusion_cls.adds_features
    if not has_image and fusion_cls.adds_features:
        raise UsageError(f"model.fusion {cfg.fusion.name} needs an image_backbone")
    missing = [c for c in classes if c not in cfg.rpn.anchors]
    if missing:
        raise UsageError(
            f"model.rpn.anchors has no anchor for class(es) {', '.join(missing)} "
            f"(has: {', '.join(cfg.rpn.anchors)})"
        )
    uses_image = cfg.roi_fusion.stage_class("roi_fusion").uses_image
    if uses_image and not has_image:
        raise UsageError(f"model.roi_fusion {cfg.roi_fusion.name} needs an image_backbone")
    if has_image and not has_fusion and not uses_image:
        raise UsageError(
            f"model.image_backbone {cfg.image_backbone.name} is unused: with fusion none, "
            "roi_fusion must use the image (vga or concat)"
        )
    if has_fusion and not cfg.fusion_to_bev and not uses_image:
        raise UsageError("F^SFFA is unused: set fusion_to_bev or an image roi_fusion")
    detached = has_fusion and getattr(cfg.fusion.config, "detach_image", False)
    if detached and not (uses_image and cfg.roi_head.camera_grid):
        raise UsageError(
            "model.fusion.config.detach_image leaves the image backbone without a gradient: "
            "set model.roi_head.camera_grid=true with an image roi_fusion (vga or concat)"
        )


def build_detector(preset) -> Detector:
    """The detector of a preset (`Preset` or `LoadedPreset`), each stage from the registry."""
    preset = getattr(preset, "preset", preset)
    if getattr(preset, "model", None) is None:
        raise UsageError(f"preset {preset.name} has no model section")
    return build_model(preset.model, preset.dataset.classes)


def build_model(cfg: ModelConfig, classes: list[str]) -> Detector:
    """The detector of a validated model section for `classes`: parts built, then composed."""
    classes = list(classes)
    check_composition(cfg, classes)
    vx = cfg.voxel
    gx, gy, gz = vx.grid_size()
    # OpenPCDet's sparse shape: one extra (empty) cell on top in z
    grid_zyx = (gz + 1, gy, gx)
    ch = cfg.backbone3d.channels

    ib = cfg.image_backbone.create("image_backbone").build()
    fl = fusion_level(cfg)
    fusion = None
    if ib is not None:
        fusion = cfg.fusion.create("fusion").build(ch[fl - 1], ib.out_channels, ib.stride)
    extra = {fl: fusion.out_channels} if fusion is not None and cfg.fusion_to_bev else {}
    backbone3d = SparseBackbone3D(
        len(vx.point_features), grid_zyx, cfg.backbone3d, extra, cfg.bn_momentum
    )
    if "intensity_max" in cfg.bev.raster and "intensity" not in vx.point_features:
        raise UsageError(
            "model.bev.raster: intensity_max needs intensity in model.voxel.point_features"
        )
    bev_in = backbone3d.out_channels + len(cfg.bev.raster)
    bev = BEVBackbone(bev_in, backbone3d.bev_stride, cfg.bev, cfg.bn_momentum)
    cell = (vx.voxel_size[0] * bev.stride, vx.voxel_size[1] * bev.stride)
    anchors = AnchorGenerator([cfg.rpn.anchors[c] for c in classes], vx.point_range, cell)
    rpn = RPNHead(bev.out_channels, len(classes), anchors, cfg.rpn)

    rf_stage = cfg.roi_fusion.create("roi_fusion")
    sffa_channels = camera_channels = 0
    if type(rf_stage).uses_image:
        if fusion is not None:
            sffa_channels = fusion.out_channels
        if fusion is None or cfg.roi_head.camera_grid:
            camera_channels = ib.out_channels
    levels = {p.level: ch[p.level - 1] for p in cfg.roi_head.pool_levels}
    roi_head = RoIHead(
        levels,
        len(classes),
        rf_stage,
        cfg.roi_head,
        sffa_channels,
        camera_channels,
        image_stride=ib.stride if ib is not None else 1,
        bn_momentum=cfg.bn_momentum,
    )
    direction = None
    if cfg.roi_head.direction.enabled:
        r = vx.point_range
        reach = max(abs(v) for v in (r[0], r[1], r[3], r[4]))
        dc = cfg.roi_head.direction
        colour = dc.colour and ib is not None
        direction = PointDirection(len(vx.point_features) - 3, dc, reach, colour)
    return Detector(
        cfg,
        classes,
        image_backbone=ib,
        fusion=fusion,
        fusion_level=fl,
        backbone3d=backbone3d,
        bev=bev,
        rpn=rpn,
        roi_head=roi_head,
        direction=direction,
    )
