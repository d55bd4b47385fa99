"""Voxel R-CNN RoI head with AYDIV's grid fusion (VGA) between RoI pooling and the FC layers.

Per RoI, g^3 grid points (`roi_grid`) are pooled:
- LiDAR grid features F_L: a `VoxelQueryPool` per configured 3D-CNN level over its sparse
  voxel features, concatenated;
- image grid features F_S, when `roi_fusion` uses the image: pooled with the same voxel query
  from F^SFFA (the fusion stage's image features at the fusion level's voxels), and/or
  (with no fusion stage, or `camera_grid`) sampled bilinearly from the image backbone's
  maps at the grid points' projections (undoing the augmentation recorded in
  `T_aug_from_ego`), averaged over the cameras that see the point (0 where none does);
  with both, the two are concatenated per grid point (pooled F^SFFA first);
- `roi_fusion` (vga / concat / none) fuses them per grid point.

Then shared FC layers (Linear-BN-ReLU, dropout), a confidence branch and a box branch.
Training targets (OpenPCDet ProposalTargetLayer, Voxel R-CNN settings): the GT boxes are
appended to the proposals; the 3D IoU of each RoI with the GT boxes of its class picks its GT;
`rois_per_image` RoIs are sampled, up to `fg_fraction` foreground (IoU >= fg_thresh), the
rest background (IoU < bg_thresh), `hard_bg_ratio` of it from [hard_bg_lo, bg_thresh) (at
most as many draws as there are hard RoIs, a reading: OpenPCDet repeats a few hard RoIs to
fill the ratio), background drawn with replacement when short. The easy background is drawn
uniformly (OpenPCDet), or with `easy_bg: score` the RPN's highest-scored easy RoIs first: an
object that only looks like a class (a look-alike the LiDAR cannot tell apart) overlaps no
box, so uniform draws among the many empty-space RoIs rarely show it to the head.
Confidence: BCE to clamp((IoU - 0.25) / 0.5, 0, 1) of the RoI with its GT (Voxel R-CNN's
`roi_iou` target; the paper's "IoU-guided" score). Box: residuals of the GT in the RoI's
canonical frame (heading flipped into [-pi/2, pi/2]), smooth-L1, plus the corner loss of the
decoded box, both over foreground RoIs with IoU >= fg_thresh. Front from back: the RoI's
direction (the RPN's bin), or the direction branch of `model.roi_direction` where it runs.
Final score: the confidence, or with `rpn_score_weight` w > 0 confidence^(1-w) * RPN
score^w (two-stage CenterPoint and PV-RCNN++ use the geometric mean; Voxel R-CNN w = 0);
then the final NMS, class-agnostic as in Voxel R-CNN or per class (`nms_per_class`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from aydiv_cli.contracts.roi_fusion import RoIFusion, RoIFusionStage
from aydiv_cli.geometry import batched_rotated_nms, iou3d, rotated_nms
from aydiv_cli.model import box_coder, roi_direction
from aydiv_cli.model.config import RoIHeadConfig
from aydiv_cli.model.losses import corner_loss, smooth_l1
from aydiv_cli.model.precision import float32_region
from aydiv_cli.model.projection import sample_image_at_points
from aydiv_cli.model.roi_grid import from_canonical, grid_points, to_canonical
from aydiv_cli.model.voxel_query import VoxelQueryPool


class RoIHead(nn.Module):
    def __init__(
        self,
        levels: dict[int, int],
        num_classes: int,
        roi_fusion: RoIFusionStage,
        cfg: RoIHeadConfig,
        sffa_channels: int = 0,
        camera_channels: int = 0,
        image_stride: int = 1,
        bn_momentum: float = 0.01,
    ):
        """levels: pool level -> its voxel channels; sffa_channels > 0: pool F^SFFA (that
        many channels) at the grid points; camera_channels > 0: sample the image maps (that
        many channels) there; both 0: no image grid features."""
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        sources = [n for n, c in (("sffa", sffa_channels), ("camera", camera_channels)) if c]
        self.image_mode = "+".join(sources) or None
        self.image_stride = image_stride
        m = bn_momentum
        self.pools = nn.ModuleList()
        self.pool_levels = []
        lidar_c = 0
        for p in cfg.pool_levels:
            pool = VoxelQueryPool(levels[p.level], p.mlp, p.query_range, p.radius, p.nsample, m)
            self.pools.append(pool)
            self.pool_levels.append(p.level)
            lidar_c += pool.out_channels
        self.lidar_channels = lidar_c
        self.image_pool = None
        self.image_grid_channels = camera_channels
        if sffa_channels:
            ip = cfg.image_pool
            self.image_pool = VoxelQueryPool(
                sffa_channels, ip.mlp, ip.query_range, ip.radius, ip.nsample, m
            )
            self.image_grid_channels += self.image_pool.out_channels
        self.sample_camera = camera_channels > 0
        self.roi_fusion: RoIFusion = roi_fusion.build(lidar_c, self.image_grid_channels)
        g = cfg.grid_size
        self.num_grid = g**3
        cin = self.roi_fusion.out_channels * self.num_grid
        shared = []
        for i, c in enumerate(cfg.shared_fc):
            shared += [nn.Linear(cin, c, bias=False), nn.BatchNorm1d(c, momentum=m), nn.ReLU()]
            if i < len(cfg.shared_fc) - 1 and cfg.dropout > 0:
                shared.append(nn.Dropout(cfg.dropout))
            cin = c
        self.shared_fc = nn.Sequential(*shared)
        self.cls_layers = self._branch(cin, cfg.cls_fc, 1, m)
        self.reg_layers = self._branch(cin, cfg.reg_fc, 7, m)
        nn.init.normal_(self.reg_layers[-1].weight, mean=0.0, std=0.001)
        nn.init.zeros_(self.reg_layers[-1].bias)

    def _branch(self, cin, fcs, cout, m):
        layers = []
        for c in fcs:
            layers += [nn.Linear(cin, c, bias=False), nn.BatchNorm1d(c, momentum=m), nn.ReLU()]
            if self.cfg.dropout > 0:
                layers.append(nn.Dropout(self.cfg.dropout))
            cin = c
        layers.append(nn.Linear(cin, cout))
        return nn.Sequential(*layers)

    # -- training targets -----------------------------------------------------------------

    @torch.no_grad()
    @float32_region
    def sample_targets(self, proposals, gt_boxes, gt_labels) -> dict[str, torch.Tensor]:
        """Sample `rois_per_image` RoIs per sample with their GT, IoU and masks."""
        sc = self.cfg.sampler
        rois_all, labels_all = proposals["rois"], proposals["labels"]
        valid_all, scores_all = proposals["valid"], proposals["scores"]
        b = rois_all.shape[0]
        n = sc.rois_per_image
        n_fg_max = int(round(sc.fg_fraction * n))
        out = {k: [] for k in ("rois", "labels", "gt", "iou")}
        for i in range(b):  # per sample: its own proposal and GT counts
            keep = gt_labels[i] >= 0
            gt, gl = gt_boxes[i][keep], gt_labels[i][keep]
            v = valid_all[i]
            rois = torch.cat([rois_all[i][v], gt.to(rois_all.dtype)])
            labels = torch.cat([labels_all[i][v], gl])
            scores = torch.cat([scores_all[i][v].to(rois.dtype), rois.new_ones(gt.shape[0])])
            if gt.shape[0]:
                iou = iou3d(rois, gt.to(rois.dtype))
                iou = torch.where(labels[:, None] == gl[None, :], iou, torch.zeros_like(iou))
                max_iou, arg = iou.max(1)
                gt_of = gt[arg].to(rois.dtype)
            else:
                max_iou = rois.new_zeros(rois.shape[0])
                gt_of = torch.zeros_like(rois)
            fg = (max_iou >= sc.fg_thresh).nonzero(as_tuple=True)[0]
            hard = ((max_iou < sc.bg_thresh) & (max_iou >= sc.hard_bg_lo)).nonzero(as_tuple=True)[0]
            easy = (max_iou < sc.hard_bg_lo).nonzero(as_tuple=True)[0]
            n_bg_avail = hard.numel() + easy.numel()
            if fg.numel() > 0 and n_bg_avail > 0:
                n_fg = min(n_fg_max, fg.numel())
                fg_sel = fg[torch.randperm(fg.numel(), device=fg.device)[:n_fg]]
                bg_sel = self._sample_bg(hard, easy, n - n_fg, sc, scores)
            elif fg.numel() > 0:
                fg_sel = fg[torch.randint(fg.numel(), (n,), device=fg.device)]
                bg_sel = fg[:0]
            else:
                fg_sel = easy[:0]
                if n_bg_avail == 0:  # no RoI at all: zero boxes as easy background
                    rois = rois.new_zeros(1, 7)
                    labels = labels.new_zeros(1)
                    max_iou = rois.new_zeros(1)
                    gt_of = rois.new_zeros(1, 7)
                    scores = rois.new_zeros(1)
                    easy = torch.zeros(1, dtype=torch.long, device=rois.device)
                bg_sel = self._sample_bg(hard, easy, n, sc, scores)
            sel = torch.cat([fg_sel, bg_sel])
            out["rois"].append(rois[sel])
            out["labels"].append(labels[sel])
            out["gt"].append(gt_of[sel])
            out["iou"].append(max_iou[sel])
        res = {k: torch.stack(v) for k, v in out.items()}
        iou = res["iou"]
        res["reg_valid"] = iou >= sc.fg_thresh
        lo, hi = sc.cls_bg_thresh, sc.cls_fg_thresh
        res["cls_target"] = ((iou - lo) / (hi - lo)).clamp(0, 1)
        return res

    @staticmethod
    def _sample_bg(hard, easy, k, sc, scores):
        """k background indices: `hard_bg_ratio` of them hard (with replacement when short),
        the easy ones uniform or, with `easy_bg: score`, by descending RPN score."""
        dev = hard.device if hard.numel() else easy.device
        if hard.numel() and easy.numel():
            n_hard = min(int(k * sc.hard_bg_ratio), hard.numel())
            h = hard[torch.randint(hard.numel(), (n_hard,), device=dev)]
            return torch.cat([h, RoIHead._draw_easy(easy, k - n_hard, sc, scores)])
        if hard.numel():
            return hard[torch.randint(hard.numel(), (k,), device=dev)]
        return RoIHead._draw_easy(easy, k, sc, scores)

    @staticmethod
    def _draw_easy(easy, k, sc, scores):
        """k easy-background indices: uniform with replacement, or the k best-scored (each
        once, topped up uniformly when there are fewer than k)."""
        dev = easy.device
        if sc.easy_bg == "uniform":
            return easy[torch.randint(easy.numel(), (k,), device=dev)]
        top = easy[scores[easy].topk(min(k, easy.numel())).indices]
        rest = easy[torch.randint(easy.numel(), (k - top.numel(),), device=dev)]
        return torch.cat([top, rest])

    # -- forward ------------------------------------------------------------------------------

    def pooled_features(self, rois, levels, image_level, image_features, cameras):
        """Grid features of rois (B, K, 7): fused (B*K, G, C) and the roi_fusion extras."""
        b, k = rois.shape[:2]
        g = self.cfg.grid_size
        flat = rois.reshape(-1, 7)
        pts = grid_points(flat, g)  # (R, G, 3)
        r = pts.shape[0]
        xyz = pts.reshape(-1, 3)
        batch = torch.arange(b, device=rois.device).repeat_interleave(k * self.num_grid)
        lidar = [
            pool(levels[lvl], xyz, batch)
            for pool, lvl in zip(self.pools, self.pool_levels, strict=True)
        ]
        lidar = torch.cat(lidar, -1).view(r, self.num_grid, -1)
        image = []
        if self.image_pool is not None:
            image.append(self.image_pool(image_level, xyz, batch).view(r, self.num_grid, -1))
        if self.sample_camera:
            feats, _ = sample_image_at_points(
                xyz, batch, image_features, cameras, self.image_stride
            )
            image.append(feats.view(r, self.num_grid, -1))
        return self.roi_fusion(lidar, torch.cat(image, -1) if image else None)

    def forward(self, rois, levels, image_level=None, image_features=None, cameras=None):
        """rois (B, K, 7) -> cls logits (B, K), box residuals (B, K, 7), extras."""
        b, k = rois.shape[:2]
        fused, extras = self.pooled_features(rois, levels, image_level, image_features, cameras)
        x = self.shared_fc(fused.reshape(fused.shape[0], -1))
        cls = self.cls_layers(x).view(b, k)
        reg = self.reg_layers(x).view(b, k, -1)
        return cls, reg, extras

    def decode(self, reg: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
        """Refined boxes (..., 7) from residuals w.r.t. each RoI's canonical frame."""
        local_anchor = torch.cat([torch.zeros_like(rois[..., :3]), rois[..., 3:6],
                                  torch.zeros_like(rois[..., 6:])], -1)  # fmt: skip
        local = box_coder.decode(reg, local_anchor)
        boxes = from_canonical(local, rois)
        boxes = torch.cat([boxes[..., :6], box_coder.wrap_angle(boxes[..., 6:])], -1)
        return boxes

    @float32_region
    def loss(self, cls, reg, targets):
        cfg = self.cfg
        cls_loss = F.binary_cross_entropy_with_logits(cls, targets["cls_target"])
        fg = targets["reg_valid"]
        n_fg = fg.sum().clamp(min=1).to(reg.dtype)
        rois, gt = targets["rois"], targets["gt"]
        local_gt = to_canonical(gt, rois)
        local_anchor = torch.cat([torch.zeros_like(rois[..., :3]), rois[..., 3:6],
                                  torch.zeros_like(rois[..., 6:])], -1)  # fmt: skip
        reg_t = box_coder.encode(local_gt, local_anchor)
        reg_t = torch.where(fg[..., None], reg_t, torch.zeros_like(reg_t))
        reg_loss = smooth_l1(reg, reg_t, cfg.smooth_l1_beta).sum(-1)
        reg_loss = (reg_loss * fg).sum() / n_fg
        if fg.any():
            pred_boxes = self.decode(reg[fg], rois[fg])
            corner = corner_loss(pred_boxes, gt[fg]).mean()
        else:
            corner = reg.sum() * 0
        w = cfg.loss_weights
        losses = {
            "rcnn_cls": cls_loss * w.cls,
            "rcnn_reg": reg_loss * w.reg,
            "rcnn_corner": corner * w.corner,
        }
        stats = {"rcnn_fg": fg.sum().float() / fg.shape[0], "rcnn_iou": targets["iou"].mean()}
        return losses, stats

    @torch.no_grad()
    @float32_region
    def postprocess(self, cls, reg, proposals, direction=None) -> list[dict[str, torch.Tensor]]:
        """Per frame: refined boxes, labels, scores after the score threshold and final NMS;
        boxes turned by pi where the direction logits (B, K), when given, are > 0."""
        cfg = self.cfg
        boxes = self.decode(reg, proposals["rois"])
        if direction is not None:
            boxes = roi_direction.apply(boxes, direction)
        scores = torch.sigmoid(cls)
        w = cfg.rpn_score_weight
        if w > 0:
            scores = scores ** (1 - w) * proposals["scores"].to(scores.dtype) ** w
        out = []
        for i in range(boxes.shape[0]):
            keep = proposals["valid"][i] & (scores[i] >= cfg.score_thresh)
            bx, sc, lb = boxes[i][keep], scores[i][keep], proposals["labels"][i][keep]
            if cfg.nms_per_class:
                k = batched_rotated_nms(bx, sc, lb, cfg.nms_iou, post_max=cfg.max_detections)
            else:
                k = rotated_nms(bx, sc, cfg.nms_iou, post_max=cfg.max_detections)
            out.append({"boxes": bx[k], "labels": lb[k], "scores": sc[k]})
        return out
