"""The AYDIV detector assembled from its parts and stages (DESIGN §8).

    det = build_detector(preset)                  # a Preset or LoadedPreset with `model:`
    builder = det.sample_builder()                # frames -> samples (see model.batch)
    det.train(); out = det(batch)                 # {"rpn_cls", ..., "total", "stats"}
    det.eval(); frames = det.predict(batch)       # [{"boxes", "labels", "scores"}, ...]

Parts and what each reports to the next (OpenPCDet's module topology):

    voxelize + mean VFE           point features F              -> SparseBackbone3D(F)
    SparseBackbone3D              level channels / strides 1..4, bev_depth, out_channels
    image_backbone (stage)        out_channels, stride, uses_depth  -> fusion, RoI head
    fusion (stage, SFFA)          at its `voxel_level`: out_channels -> 3D CNN (if fusion_to_bev)
    BEVBackbone                   out_channels, stride               -> RPN
    RPNHead                       proposals (B, K, 7) + class labels -> RoI head
    RoIHead (+ roi_fusion stage)  lidar / image grid channels        -> roi_fusion(out_channels)

Reading chosen for `fusion_to_bev` (default on): AYDIV's SFFA output is described as the
fused voxel representation that the rest of the detector consumes, and the VGA then uses
F^SFFA again as the image grid source. We therefore concatenate F^SFFA to the fusion level's
LiDAR voxel features on their way to the BEV (the following sparse convs and the RPN see
image evidence, e.g. what tells the LiDAR-identical distractors apart from objects), and pool
the RoI grid's LiDAR features from the LiDAR-only voxel features, so F_L and F_S stay the two
separate inputs the VGA weighs. Off: F^SFFA only reaches the RoI head.

Combinations: `roi_fusion` vga/concat need an image backbone; with `fusion: sffa` their image
grid features are pooled from F^SFFA, with `fusion: none` sampled from the image maps; an
image backbone or an SFFA whose output nothing consumes is a usage error.
"""

from __future__ import annotations

import torch
from torch import nn

from aydiv_cli.errors import UsageError
from aydiv_cli.model.anchors import AnchorGenerator
from aydiv_cli.model.backbone3d import SparseBackbone3D
from aydiv_cli.model.batch import Batch, SampleBuilder
from aydiv_cli.model.bev import BEVBackbone
from aydiv_cli.model.config import ModelConfig
from aydiv_cli.model.image.common import encode_cameras
from aydiv_cli.model.roi_head import RoIHead
from aydiv_cli.model.rpn import RPNHead
from aydiv_cli.model.voxel_query import LevelFeatures
from aydiv_cli.model.voxelize import voxelize

LOSS_NAMES = ("rpn_cls", "rpn_box", "rpn_dir", "rcnn_cls", "rcnn_reg", "rcnn_corner", "rcnn_dir")


class Detector(nn.Module):
    def __init__(self, cfg: ModelConfig, classes: list[str]):
        super().__init__()
        self.cfg = cfg
        self.classes = list(classes)
        vx = cfg.voxel
        gx, gy, gz = vx.grid_size()
        # OpenPCDet's sparse shape: one extra (empty) cell on top in z
        grid_zyx = (gz + 1, gy, gx)

        self.image_backbone = cfg.image_backbone.create("image_backbone").build()
        ib = self.image_backbone
        ch = cfg.backbone3d.channels
        fusion_stage = cfg.fusion.create("fusion")
        # the fusion stage names its level (`FusionStage.voxel_level`), None = the last (4)
        fl = fusion_stage.voxel_level
        fl = 4 if fl is None else int(fl)
        if not 1 <= fl <= 4:
            raise UsageError(f"model.fusion.config.voxel_level must be 1..4, got {fl}")
        self.fusion_level = fl
        self.fusion = None
        if ib is not None:
            self.fusion = fusion_stage.build(ch[fl - 1], ib.out_channels, ib.stride)
        elif cfg.fusion.name != "none":
            raise UsageError(f"model.fusion {cfg.fusion.name} needs an image_backbone")
        extra = (
            {fl: self.fusion.out_channels} if self.fusion is not None and cfg.fusion_to_bev else {}
        )
        self.backbone3d = SparseBackbone3D(
            len(vx.point_features), grid_zyx, cfg.backbone3d, extra, cfg.bn_momentum
        )
        bb = self.backbone3d
        self.bev = BEVBackbone(bb.out_channels, bb.bev_stride, cfg.bev, cfg.bn_momentum)

        missing = [c for c in self.classes if c not in cfg.rpn.anchors]
        if missing:
            raise UsageError(
                f"model.rpn.anchors has no anchor for class(es) {', '.join(missing)} "
                f"(has: {', '.join(cfg.rpn.anchors)})"
            )
        cell = (vx.voxel_size[0] * self.bev.stride, vx.voxel_size[1] * self.bev.stride)
        anchors = AnchorGenerator([cfg.rpn.anchors[c] for c in self.classes], vx.point_range, cell)
        self.rpn = RPNHead(self.bev.out_channels, len(self.classes), anchors, cfg.rpn)

        rf_stage = cfg.roi_fusion.create("roi_fusion")
        uses_image = bool(getattr(type(rf_stage), "uses_image", True))
        if uses_image and ib is None:
            raise UsageError(f"model.roi_fusion {cfg.roi_fusion.name} needs an image_backbone")
        if ib is not None and self.fusion is None and not uses_image:
            raise UsageError(
                f"model.image_backbone {cfg.image_backbone.name} is unused: with fusion none, "
                "roi_fusion must use the image (vga or concat)"
            )
        if self.fusion is not None and not cfg.fusion_to_bev and not uses_image:
            raise UsageError("F^SFFA is unused: set fusion_to_bev or an image roi_fusion")
        if not uses_image:
            image_mode, image_channels = None, 0
        elif self.fusion is not None:
            image_mode, image_channels = "sffa", self.fusion.out_channels
        else:
            image_mode, image_channels = "camera", ib.out_channels
        levels = {p.level: ch[p.level - 1] for p in cfg.roi_head.pool_levels}
        self.roi_head = RoIHead(
            levels,
            len(self.classes),
            rf_stage,
            cfg.roi_head,
            image_mode,
            image_channels,
            image_stride=ib.stride if ib is not None else 1,
            bn_momentum=cfg.bn_momentum,
        )

        # one BatchNorm momentum for every part, the stages' modules included
        for mod in self.modules():
            if isinstance(mod, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.SyncBatchNorm)):
                mod.momentum = cfg.bn_momentum

    # -- what the parts report -------------------------------------------------------------------

    @property
    def uses_depth(self) -> bool:
        return bool(self.image_backbone is not None and self.image_backbone.uses_depth)

    def sample_builder(self, depth_cache=None, depth_stage=None) -> SampleBuilder:
        """Frames -> samples as this detector needs them (see `model.batch.SampleBuilder`)."""
        ib = self.image_backbone
        return SampleBuilder(
            self.classes, self.cfg, ib is not None, self.uses_depth, depth_cache, depth_stage
        )

    def sample_builder_for(self, loaded, cache_dir, split: str) -> SampleBuilder:
        """The builder for one cache split, with the preset's depth method (cached or live)."""
        from aydiv_cli.depth.maps import depth_inputs

        return self.sample_builder(*depth_inputs(loaded, cache_dir, split, self.uses_depth))

    def parts(self) -> dict[str, nn.Module | None]:
        return {
            "backbone3d": self.backbone3d,
            "bev": self.bev,
            "rpn": self.rpn,
            "image_backbone": self.image_backbone,
            "fusion": self.fusion,
            "roi_pool": nn.ModuleList(
                [
                    *self.roi_head.pools,
                    *([self.roi_head.image_pool] if self.roi_head.image_pool else []),
                ]
            ),
            "roi_fusion": self.roi_head.roi_fusion,
            "roi_fc": nn.ModuleList(
                [self.roi_head.shared_fc, self.roi_head.cls_layers, self.roi_head.reg_layers]
            ),
        }

    def parameter_counts(self) -> dict[str, int]:
        out = {
            k: (sum(p.numel() for p in m.parameters()) if m is not None else 0)
            for k, m in self.parts().items()
        }
        out["total"] = sum(p.numel() for p in self.parameters())
        return out

    def topology(self) -> dict:
        bb = self.backbone3d
        ib = self.image_backbone
        return {
            "voxel_grid_zyx": list(bb.grid_zyx),
            "backbone3d": {
                "level_channels": bb.level_channels,
                "level_strides": bb.level_strides,
                "level_shapes": [list(s) for s in bb.level_shapes],
                "bev_depth": bb.bev_depth,
                "out_channels": bb.out_channels,
            },
            "bev": {"out_channels": self.bev.out_channels, "stride": self.bev.stride},
            "rpn": {"anchors_per_cell": self.rpn.num_anchors_per_cell},
            "image_backbone": None if ib is None else {
                "out_channels": ib.out_channels, "stride": ib.stride, "uses_depth": ib.uses_depth
            },
            "fusion": None if self.fusion is None else {
                "level": self.fusion_level, "out_channels": self.fusion.out_channels,
                "to_bev": self.cfg.fusion_to_bev,
            },
            "roi_head": {
                "lidar_channels": self.roi_head.lidar_channels,
                "image_mode": self.roi_head.image_mode,
                "image_channels": self.roi_head.image_grid_channels,
                "fused_channels": self.roi_head.roi_fusion.out_channels,
            },
        }  # fmt: skip

    # -- forward -----------------------------------------------------------------------------------

    def _features(self, batch: Batch) -> dict:
        vx = self.cfg.voxel
        b = batch.batch_size
        pts = batch.points
        max_v = vx.max_voxels.train if self.training else vx.max_voxels.test
        vox = voxelize(
            pts[:, 1:], pts[:, 0].long(), vx.point_range, vx.voxel_size,
            vx.max_points_per_voxel, max_v, b,
        )  # fmt: skip
        bb = self.backbone3d
        x = bb.input_tensor(vox.features, vox.coords, b)

        cams = batch.cameras
        image_features = None
        if self.image_backbone is not None:
            if cams is None:
                raise ValueError("the model has an image branch but the batch has no cameras")
            image_features = encode_cameras(self.image_backbone, cams)  # (B, C, Ci, h, w)

        needed = {p.level for p in self.cfg.roi_head.pool_levels}
        fl = self.fusion_level
        levels: dict[int, LevelFeatures] = {}
        sffa_level = None
        for lvl in range(1, 5):
            x = bb.level(x, lvl)
            fuse_here = self.fusion is not None and lvl == fl
            if lvl in needed or fuse_here:
                sc, off = bb.level_affine[lvl - 1]
                centers = bb.voxel_centers(x.indices, lvl, vx.point_range, vx.voxel_size)
                lf = LevelFeatures(
                    x.features, x.indices, centers, tuple(x.spatial_shape), sc, off,
                    tuple(vx.voxel_size), tuple(vx.point_range),
                )  # fmt: skip
                levels[lvl] = lf
                if fuse_here:
                    fs, _ = self.fusion(
                        x.features, centers, x.indices[:, 0].long(), image_features, cams
                    )
                    sffa_level = lf.with_features(fs)
                    if self.cfg.fusion_to_bev:
                        x = x.replace_feature(torch.cat([x.features, fs], 1))
        bev = self.bev(bb.to_bev(x))
        return {"levels": levels, "sffa": sffa_level, "image": image_features, "bev": bev}

    def forward(self, batch: Batch):
        """Training: named losses, "total" and "stats" (detached); eval: `predict(batch)`."""
        if not self.training:
            return self.predict(batch)
        feats = self._features(batch)
        rpn_out = self.rpn(feats["bev"])
        rpn_losses, rpn_stats = self.rpn.loss(rpn_out, batch.gt_boxes, batch.gt_labels)
        proposals = self.rpn.proposals(rpn_out, self.cfg.rpn.train)
        targets = self.roi_head.sample_targets(proposals, batch.gt_boxes, batch.gt_labels)
        cls, reg, extras = self.roi_head(
            targets["rois"], feats["levels"], feats["sffa"], feats["image"], batch.cameras
        )
        rcnn_losses, rcnn_stats = self.roi_head.loss(cls, reg, targets)
        losses = {**rpn_losses, **rcnn_losses}
        stats = {**rpn_stats, **rcnn_stats}
        if "gates" in extras:
            stats["vga_gate_lidar"] = extras["gates"][..., 0].mean()
            stats["vga_gate_image"] = extras["gates"][..., 1].mean()
        total = sum(losses[k] for k in LOSS_NAMES)
        return {**losses, "total": total, "stats": {k: v.detach() for k, v in stats.items()}}

    @torch.no_grad()
    def predict(self, batch: Batch) -> list[dict[str, torch.Tensor]]:
        """Per frame: boxes (N, 7) in the sample's (augmented) ego frame, labels (N,) class
        indices into the preset's classes, scores (N,) in (0, 1), by descending score."""
        feats = self._features(batch)
        rpn_out = self.rpn(feats["bev"])
        proposals = self.rpn.proposals(rpn_out, self.cfg.rpn.test)
        cls, reg, _ = self.roi_head(
            proposals["rois"], feats["levels"], feats["sffa"], feats["image"], batch.cameras
        )
        return self.roi_head.postprocess(cls, reg, proposals)


def build_detector(preset) -> Detector:
    """The detector of a preset (`Preset` or `LoadedPreset`), each stage from the registry."""
    preset = getattr(preset, "preset", preset)
    if getattr(preset, "model", None) is None:
        raise UsageError(f"preset {preset.name} has no model section")
    return Detector(preset.model, preset.dataset.classes)
