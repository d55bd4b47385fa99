"""Anchor RPN head (OpenPCDet's AnchorHeadSingle) and its proposal layer.

Three 1x1 convs on the BEV map give per anchor: class logits (one per class, sigmoid), the
7 box residuals (`box_coder`) and direction-bin logits. Losses (AnchorHeadTemplate):

- rpn_cls: focal loss over anchors that are positive or negative (ignored anchors excluded),
  normalised per sample by its number of positives;
- rpn_box: smooth-L1 (beta 1/9) of the residuals of positive anchors, the yaw channel through
  the sin-difference, normalised the same way;
- rpn_dir: cross-entropy of the direction bin of positive anchors; the bins are of the yaw
  (`direction_frame: ego`, OpenPCDet) or of the yaw minus the anchor's bearing from the
  sensor (`view`: the observation angle, what the points' appearance depends on).

Each is summed over the batch and divided by the batch size, then weighted. Proposals: the
decoded boxes of a sample, scored by their best class probability, are reduced by
class-agnostic rotated NMS (`pre_max` best boxes in, at most `post_max` out; Voxel R-CNN).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from aydiv_cli.geometry import rotated_nms
from aydiv_cli.model import box_coder
from aydiv_cli.model.anchors import AnchorGenerator, assign_anchors
from aydiv_cli.model.config import ProposalConfig, RPNConfig
from aydiv_cli.model.losses import sigmoid_focal_loss, smooth_l1
from aydiv_cli.model.precision import float32_region


class RPNHead(nn.Module):
    def __init__(
        self, in_channels: int, num_classes: int, anchors: AnchorGenerator, cfg: RPNConfig
    ):
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        self.anchor_gen = anchors
        a = anchors.num_per_cell
        self.num_anchors_per_cell = a
        self.conv_cls = nn.Conv2d(in_channels, a * num_classes, 1)
        self.conv_box = nn.Conv2d(in_channels, a * 7, 1)
        self.conv_dir = nn.Conv2d(in_channels, a * cfg.num_dir_bins, 1)
        nn.init.constant_(self.conv_cls.bias, -math.log((1 - 0.01) / 0.01))
        nn.init.normal_(self.conv_box.weight, mean=0.0, std=0.001)
        nn.init.zeros_(self.conv_box.bias)

    def forward(self, bev: torch.Tensor) -> dict[str, torch.Tensor]:
        b, _, h, w = bev.shape

        def flat(x, k):
            return x.permute(0, 2, 3, 1).reshape(b, h * w * self.num_anchors_per_cell, k)

        anchor_set = self.anchor_gen(h, w, bev.device)
        return {
            "cls": flat(self.conv_cls(bev), self.num_classes),
            "box": flat(self.conv_box(bev), 7),
            "dir": flat(self.conv_dir(bev), self.cfg.num_dir_bins),
            "anchor_set": anchor_set,
        }

    @float32_region
    def loss(self, out, gt_boxes: torch.Tensor, gt_labels: torch.Tensor):
        """Named losses and stats; gt_boxes (B, M, 7), gt_labels (B, M) (-1 = padding)."""
        cfg = self.cfg
        anchor_set = out["anchor_set"]
        anchors = anchor_set["anchors"]
        b = gt_boxes.shape[0]
        labels, targets = [], []
        for i in range(b):  # a loop over samples: each has its own GT count
            keep = gt_labels[i] >= 0
            gt, gc = gt_boxes[i][keep], gt_labels[i][keep]
            t = assign_anchors(anchor_set, gt, gc)
            labels.append(t.labels)
            tgt = torch.zeros_like(anchors)
            if gt.shape[0]:
                tgt = box_coder.encode(gt[t.gt_index].to(anchors.dtype), anchors)
            targets.append(tgt)
        labels = torch.stack(labels)  # (B, N)
        targets = torch.stack(targets)  # (B, N, 7)
        pos = labels > 0
        cared = labels >= 0
        norm = pos.sum(1, keepdim=True).clamp(min=1).to(out["cls"].dtype)
        cls_w = cared.to(norm.dtype) / norm
        reg_w = pos.to(norm.dtype) / norm

        one_hot = F.one_hot(labels.clamp(min=0), self.num_classes + 1)[..., 1:].to(out["cls"].dtype)
        cls_loss = sigmoid_focal_loss(out["cls"], one_hot, cfg.focal_alpha, cfg.focal_gamma)
        cls_loss = (cls_loss.sum(-1) * cls_w).sum() / b

        pred, tgt = box_coder.sin_difference(out["box"], targets)
        box_loss = smooth_l1(pred, tgt, cfg.smooth_l1_beta).sum(-1)
        box_loss = (box_loss * reg_w).sum() / b

        dir_t = self.direction_bins(targets[..., 6] + anchors[None, :, 6], anchors[None])
        dir_loss = F.cross_entropy(out["dir"].flatten(0, 1), dir_t.flatten(), reduction="none")
        dir_loss = (dir_loss.view(b, -1) * reg_w).sum() / b

        w = cfg.loss_weights
        losses = {
            "rpn_cls": cls_loss * w.cls,
            "rpn_box": box_loss * w.box,
            "rpn_dir": dir_loss * w.dir,
        }
        stats = {"rpn_positives": pos.sum().float() / b}
        return losses, stats

    def decode(self, out) -> torch.Tensor:
        """Decoded boxes (B, N, 7), yaw in [-pi, pi) in the predicted direction bin."""
        anchors = out["anchor_set"]["anchors"]
        boxes = box_coder.decode(out["box"], anchors[None])
        bins = out["dir"].argmax(-1)
        bearing = self._bearing(anchors)[None]
        yaw = box_coder.apply_direction(
            boxes[..., 6] - bearing, bins, self.cfg.dir_offset, self.cfg.num_dir_bins
        )
        if self.cfg.direction_frame == "view":
            yaw = box_coder.wrap_angle(yaw + bearing)
        return torch.cat([boxes[..., :6], yaw[..., None]], -1)

    def direction_bins(self, yaw: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        """The direction bin (long) of each yaw (...) at its anchor (..., 7)."""
        cfg = self.cfg
        return box_coder.direction_target(
            yaw - self._bearing(anchors), cfg.dir_offset, cfg.num_dir_bins
        )

    def _bearing(self, anchors: torch.Tensor) -> torch.Tensor:
        """Per anchor the angle its direction bins are measured from: 0 in the ego frame; in
        the view frame its bearing from the sensor (the ego origin), so that a bin says
        "faces towards / away from the sensor", what the points show (the front face that
        returns strongly is the one seen), wherever the object stands."""
        if self.cfg.direction_frame == "ego":
            return anchors.new_zeros(anchors.shape[:-1])
        return torch.atan2(anchors[..., 1], anchors[..., 0])

    @torch.no_grad()
    @float32_region
    def proposals(self, out, pcfg: ProposalConfig) -> dict[str, torch.Tensor]:
        """Per sample the NMS survivors: rois (B, K, 7), scores, labels (class index), valid."""
        boxes = self.decode(out)
        probs = torch.sigmoid(out["cls"])
        scores, labels = probs.max(-1)
        b = boxes.shape[0]
        k = pcfg.post_max
        rois = boxes.new_zeros(b, k, 7)
        roi_scores = boxes.new_zeros(b, k)
        roi_labels = torch.zeros(b, k, dtype=torch.long, device=boxes.device)
        valid = torch.zeros(b, k, dtype=torch.bool, device=boxes.device)
        for i in range(b):
            keep = rotated_nms(boxes[i], scores[i], pcfg.iou, pcfg.pre_max, pcfg.post_max)
            n = keep.numel()
            rois[i, :n] = boxes[i, keep]
            roi_scores[i, :n] = scores[i, keep]
            roi_labels[i, :n] = labels[i, keep]
            valid[i, :n] = True
        return {"rois": rois, "scores": roi_scores, "labels": roi_labels, "valid": valid}
