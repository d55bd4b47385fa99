"""The AYDIV detector, composed from its built parts (the stages' modules among them).

    det = build_detector(preset)                  # model.build: a Preset or LoadedPreset
    builder = SampleBuilder.for_preset(preset)    # frames -> samples (see model.batch)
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
    PointDirection (optional)     front from back of each RoI from its raw points (roi_direction)

Reading chosen for `fusion_to_bev` (default on): AYDIV's SFFA output is described as the
fused voxel representation that the rest of the detector consumes, and the VGA then uses
F^SFFA again as the image grid source. We therefore concatenate F^SFFA to the fusion level's
LiDAR voxel features on their way to the BEV (the following sparse convs and the RPN see
image evidence, e.g. what tells the LiDAR-identical distractors apart from objects), and pool
the RoI grid's LiDAR features from the LiDAR-only voxel features, so F_L and F_S stay the two
separate inputs the VGA weighs. Off: F^SFFA only reaches the RoI head.
"""

from __future__ import annotations

import torch
from torch import nn

from aydiv_cli.contracts.fusion import Fusion
from aydiv_cli.contracts.image_backbone import ImageBackbone
from aydiv_cli.model import roi_direction
from aydiv_cli.model.backbone3d import SparseBackbone3D
from aydiv_cli.model.batch import Batch
from aydiv_cli.model.bev import BEVBackbone
from aydiv_cli.model.bev_raster import bev_raster
from aydiv_cli.model.config import ModelConfig
from aydiv_cli.model.image.common import encode_cameras
from aydiv_cli.model.roi_head import RoIHead
from aydiv_cli.model.rpn import RPNHead
from aydiv_cli.model.voxel_query import LevelFeatures
from aydiv_cli.model.voxelize import voxelize

LOSS_NAMES = ("rpn_cls", "rpn_box", "rpn_dir", "rcnn_cls", "rcnn_reg", "rcnn_corner", "rcnn_dir")


class Detector(nn.Module):
    """The detector composed from built parts (see `model.build` for preset -> parts)."""

    def __init__(
        self,
        cfg: ModelConfig,
        classes: list[str],
        *,
        image_backbone: ImageBackbone | None,
        fusion: Fusion | None,
        fusion_level: int,
        backbone3d: SparseBackbone3D,
        bev: BEVBackbone,
        rpn: RPNHead,
        roi_head: RoIHead,
        direction: roi_direction.PointDirection | None = None,
    ):
        super().__init__()
        self.cfg = cfg
        self.classes = list(classes)
        self.image_backbone = image_backbone
        self.fusion_level = fusion_level
        self.fusion = fusion
        self.backbone3d = backbone3d
        self.bev = bev
        self.rpn = rpn
        self.roi_head = roi_head
        self.direction = direction

        # one BatchNorm momentum for every part, the stages' modules included
        for mod in self.modules():
            if isinstance(mod, (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.SyncBatchNorm)):
                mod.momentum = cfg.bn_momentum

    # -- what the parts report -------------------------------------------------------------------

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
            "roi_direction": self.direction,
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
        bev_in = bb.to_bev(x)
        raster = self.cfg.bev.raster
        if raster:
            cell = (vx.voxel_size[0] * bb.bev_stride, vx.voxel_size[1] * bb.bev_stride)
            maps = bev_raster(
                pts, list(raster), list(vx.point_features), vx.point_range, cell,
                (b, bev_in.shape[2], bev_in.shape[3]),
            )  # fmt: skip
            bev_in = torch.cat([bev_in, maps.to(bev_in.dtype)], 1)
        bev = self.bev(bev_in)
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
        losses = {**rpn_losses, **rcnn_losses, "rcnn_dir": cls.sum() * 0}
        stats = {**rpn_stats, **rcnn_stats}
        if self.direction is not None:
            fg = targets["reg_valid"]
            sample = fg.nonzero(as_tuple=True)[0]
            if sample.numel() >= 2:  # the branch's batch norm needs two RoIs
                cfg = self.cfg.roi_head
                rois = roi_direction.turn_some(targets["rois"][fg], cfg.direction.flip)
                logit = self.direction(rois, sample, batch.points, _sensor(batch), batch.cameras)
                args = (logit, targets["gt"][fg][:, 6], rois[:, 6])
                losses["rcnn_dir"] = roi_direction.loss(*args) * cfg.loss_weights.dir
                stats["rcnn_dir_acc"] = roi_direction.accuracy(*args)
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
        direction = None
        if self.direction is not None:
            valid = proposals["valid"]
            sample = valid.nonzero(as_tuple=True)[0]
            direction = cls.new_zeros(valid.shape)
            rois = proposals["rois"][valid]
            logit = self.direction(rois, sample, batch.points, _sensor(batch), batch.cameras)
            direction[valid] = logit.to(direction.dtype)
        return self.roi_head.postprocess(cls, reg, proposals, direction)


def _sensor(batch: Batch) -> torch.Tensor:
    """(B, 3) the ego origin in each sample's augmented frame, taken as where the LiDAR looks
    from (the synthetic world's sensor sits there; a real rig's LiDAR is a metre or two from
    it, so there the direction branch's bearing to the sensor is approximate)."""
    return batch.T_aug_from_ego[:, :3, 3].to(batch.points.dtype)
