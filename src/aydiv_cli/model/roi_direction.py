"""The RoI head's direction logit: does the object point opposite to its RoI?

Voxel R-CNN folds the GT heading into [-pi/2, pi/2] of its RoI (`roi_grid.to_canonical`), so
the refined box keeps the proposal's direction and only the RPN's direction bin (a 1x1 conv
on the BEV map at the anchor) decides front from back. Measured on synth-tiny, that bin stays
near a coin flip (benchmarks/results/heading-*.jsonl), although the LiDAR cue is there (the
retro-reflective front face of vehicles and cyclists, `tests/test_heading_augment.py`).

The RoI head sees the cue where it is: its grid points are laid out along the RoI's heading,
so "which end of the box is bright" is a comparison of grid features at +x and -x. Reading
chosen (not in the paper): the box branch gives one more output, a logit that the GT points
opposite to the RoI (heading difference > pi/2), trained by BCE over the foreground RoIs. To
give it both answers to learn from, a share `direction_flip` of the sampled training RoIs is
turned by pi (same box, same IoU, the grid traversed backwards); at inference a box whose
logit is > 0 is turned by pi after refinement.

Measured (benchmarks/results/heading-synth-tiny.jsonl): trained alone on 4 frames under world
augmentation it learns the direction in 40 steps (tests/test_heading_learning.py), but in the
complete synth-tiny training (full model, 64 frames, default augmentation, 512 steps) its
loss stayed at ln 2 and held-out APH / AP at 0.53: off by default (`roi_head.direction`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from aydiv_cli.model.box_coder import wrap_angle


def turn_some(rois: torch.Tensor, share: float) -> torch.Tensor:
    """rois (..., 7) with the yaw of a random `share` of them turned by pi."""
    if share <= 0:
        return rois
    turn = torch.rand(rois.shape[:-1], device=rois.device) < share
    yaw = torch.where(turn, wrap_angle(rois[..., 6] + math.pi), rois[..., 6])
    return torch.cat([rois[..., :6], yaw[..., None]], -1)


def opposite(gt_yaw: torch.Tensor, roi_yaw: torch.Tensor) -> torch.Tensor:
    """1.0 where the GT heading is more than pi/2 from the RoI's, else 0.0."""
    return (wrap_angle(gt_yaw - roi_yaw).abs() > math.pi / 2).to(roi_yaw.dtype)


def apply(boxes: torch.Tensor, logit: torch.Tensor) -> torch.Tensor:
    """boxes (..., 7) turned by pi where the direction logit (...) is > 0."""
    yaw = torch.where(logit > 0, wrap_angle(boxes[..., 6] + math.pi), boxes[..., 6])
    return torch.cat([boxes[..., :6], yaw[..., None]], -1)


def loss(logit: torch.Tensor, gt_yaw, roi_yaw, fg: torch.Tensor) -> torch.Tensor:
    """Mean BCE of the direction logits of the foreground RoIs (0 when there is none)."""
    target = opposite(gt_yaw, roi_yaw).to(logit.dtype)
    bce = F.binary_cross_entropy_with_logits(logit, target, reduction="none")
    return (bce * fg).sum() / fg.sum().clamp(min=1).to(logit.dtype)


def accuracy(logit: torch.Tensor, gt_yaw, roi_yaw, fg: torch.Tensor) -> torch.Tensor:
    """Share of foreground RoIs whose direction logit is right (a training statistic)."""
    right = ((logit > 0).to(roi_yaw.dtype) == opposite(gt_yaw, roi_yaw)) & fg
    return right.sum().float() / fg.sum().clamp(min=1).float()
