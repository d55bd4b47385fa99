"""Per-class rotated BEV anchors and their assignment to ground truth (vectorised).

Anchors sit at the centres of the BEV feature map's cells (cell = voxel size x BEV stride,
starting at the point range's minimum corner), one per class and rotation; the per-cell order
is [class][rotation], matching the RPN's conv output channels.

Assignment follows OpenPCDet's `AxisAlignedTargetAssigner` (per class, nearest-BEV IoU:
yaw snapped to multiples of pi/2): an anchor is positive when its IoU with a GT box of its
own class is >= that class's `matched` threshold, negative when below `unmatched`, ignored
in between; each GT box's best anchor(s) (if IoU > 0) are positive regardless. All classes
are assigned in one IoU matrix, with other-class pairs set to 0, which equals the per-class
loop. Label 0 is background, c + 1 is class c, -1 is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from aydiv_cli.geometry import nearest_bev_iou
from aydiv_cli.model.config import AnchorClassConfig


class AnchorGenerator:
    def __init__(self, class_cfgs: list[AnchorClassConfig], point_range, cell_xy):
        self.cfgs = class_cfgs
        self.point_range = tuple(point_range)
        self.cell = tuple(cell_xy)
        rows, cls, matched, unmatched = [], [], [], []
        for c, cfg in enumerate(class_cfgs):
            for rot in cfg.rotations:
                rows.append([*cfg.size, cfg.z, rot])
                cls.append(c)
                matched.append(cfg.matched)
                unmatched.append(cfg.unmatched)
        self._per_cell = torch.tensor(rows, dtype=torch.float32)  # (A, 5) l, w, h, z, yaw
        self._cls = torch.tensor(cls, dtype=torch.long)
        self._matched = torch.tensor(matched, dtype=torch.float32)
        self._unmatched = torch.tensor(unmatched, dtype=torch.float32)
        self.num_per_cell = len(rows)
        self._cache: dict = {}

    def __call__(self, h: int, w: int, device) -> dict[str, torch.Tensor]:
        """anchors (H*W*A, 7), cls / matched / unmatched (H*W*A,), for an (H, W) map."""
        key = (h, w, str(device))
        if key not in self._cache:
            x0, y0 = self.point_range[0], self.point_range[1]
            xs = x0 + (torch.arange(w, dtype=torch.float32) + 0.5) * self.cell[0]
            ys = y0 + (torch.arange(h, dtype=torch.float32) + 0.5) * self.cell[1]
            yy, xx = torch.meshgrid(ys, xs, indexing="ij")
            a = self.num_per_cell
            pc = self._per_cell
            anchors = torch.empty(h, w, a, 7)
            anchors[..., 0] = xx[..., None]
            anchors[..., 1] = yy[..., None]
            anchors[..., 2] = pc[:, 3]
            anchors[..., 3:6] = pc[:, :3]
            anchors[..., 6] = pc[:, 4]
            n = h * w
            self._cache[key] = {
                "anchors": anchors.reshape(-1, 7).to(device),
                "cls": self._cls.repeat(n).to(device),
                "matched": self._matched.repeat(n).to(device),
                "unmatched": self._unmatched.repeat(n).to(device),
            }
        return self._cache[key]


@dataclass
class AnchorTargets:
    labels: torch.Tensor  # (N,) long: 0 background, c + 1 class c, -1 ignored
    gt_index: torch.Tensor  # (N,) long: assigned GT box (valid where labels > 0)


def assign_anchors(anchor_set: dict[str, torch.Tensor], gt: torch.Tensor, gt_cls: torch.Tensor):
    """Assign anchors to GT boxes (M, 7) with class indices (M,) of one sample."""
    anchors, acls = anchor_set["anchors"], anchor_set["cls"]
    n, m = anchors.shape[0], gt.shape[0]
    dev = anchors.device
    labels = torch.zeros(n, dtype=torch.long, device=dev)
    gt_index = torch.zeros(n, dtype=torch.long, device=dev)
    if m == 0:
        return AnchorTargets(labels, gt_index)
    # IoU only between an anchor and the GT of its class (other pairs count as 0), one class
    # at a time, so memory is sum_c N_c M_c rather than N M (20 classes at 200 m: 10 M anchors)
    a_max = torch.zeros(n, dtype=anchors.dtype, device=dev)
    a_arg = torch.zeros(n, dtype=torch.long, device=dev)
    force = torch.zeros(n, dtype=torch.bool, device=dev)
    for c in torch.unique(gt_cls).tolist():  # a loop over the classes present
        ai = torch.nonzero(acls == c).squeeze(1)
        gi = torch.nonzero(gt_cls == c).squeeze(1)
        if len(ai) == 0:
            continue
        iou = nearest_bev_iou(anchors[ai], gt[gi].to(anchors.dtype))
        c_max, c_arg = iou.max(1)
        a_max[ai], a_arg[ai] = c_max, gi[c_arg]
        g_max = iou.max(0).values
        g_max = torch.where(g_max > 0, g_max, torch.full_like(g_max, -1.0))
        force[ai] = (iou == g_max[None, :]).any(1)
    pos = a_max >= anchor_set["matched"]
    neg = a_max < anchor_set["unmatched"]
    labels = torch.full((n,), -1, dtype=torch.long, device=dev)
    labels[neg] = 0
    positive = pos | force
    labels[positive] = gt_cls[a_arg[positive]] + 1
    gt_index = torch.where(positive, a_arg, torch.zeros_like(a_arg))
    return AnchorTargets(labels, gt_index)
