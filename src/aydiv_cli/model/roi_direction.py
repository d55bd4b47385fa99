"""The RoI direction branch: does the object point opposite to its RoI?

Voxel R-CNN folds the GT heading into [-pi/2, pi/2] of its RoI (`roi_grid.to_canonical`), so
the refined box keeps the proposal's direction and only the RPN's direction bin (a 1x1 conv
on the BEV map at the anchor) decides front from back. Measured on synth-tiny, that bin stays
a coin flip, and so did a direction logit on the RoI head's pooled grid features (its BCE
stayed at ln 2 for 16 epochs; benchmarks/results/heading-*.jsonl), although the LiDAR cue is
there: the retro-reflective front face of vehicles and cyclists, or its absence when the
sensor sees the back.

Reading chosen (not in the paper; a PointNet second stage in the manner of LiDAR R-CNN and
PointRCNN's canonical refinement): `PointDirection` reads the raw points inside each RoI
(`points_in_rois`: up to `samples` of them, in the RoI's canonical frame, normalised by its
enlarged half-extent) with their point features (intensity, ...), and where the sensor is
seen from the RoI (unit vector and range in that frame: whether a face that shows no
retro-reflection faces the sensor). A shared per-point MLP, a max over the RoI's points and
FC layers give one logit: the GT points opposite to the RoI (heading difference > pi/2).
Its inputs do not pass through the detector's backbones, and it trains on its own copy of
the foreground RoIs, a share `flip` of them turned by pi, by BCE; at inference a refined box
whose RoI's logit is > 0 is turned by pi. On 200 held-out synth-tiny frames the branch alone
(trained on jittered GT boxes of 512 frames, 600 steps) told the direction of 91% of the
vehicles and 93% of the cyclists; pedestrians carry no LiDAR direction cue (47%); in the
quick start held-out vehicle APH / AP went from 0.50-0.61 to 0.93-0.94
(benchmarks/heading_probes/direction_branch.py, results/synth-tiny-preset.jsonl).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from aydiv_cli.model.box_coder import wrap_angle
from aydiv_cli.model.config import RoIDirectionConfig
from aydiv_cli.model.points_in_rois import points_in_rois
from aydiv_cli.model.projection import sample_image_at_points
from aydiv_cli.model.roi_grid import points_to_canonical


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


def loss(logit: torch.Tensor, gt_yaw, roi_yaw) -> torch.Tensor:
    """Mean BCE of the direction logits (R,) of foreground RoIs against their GT yaw."""
    target = opposite(gt_yaw, roi_yaw).to(logit.dtype)
    return F.binary_cross_entropy_with_logits(logit, target)


def accuracy(logit: torch.Tensor, gt_yaw, roi_yaw) -> torch.Tensor:
    """Share of the RoIs whose direction logit is right (a training statistic)."""
    return ((logit > 0).to(roi_yaw.dtype) == opposite(gt_yaw, roi_yaw)).float().mean()


def _mlp(cin: int, channels: list[int], momentum: float) -> tuple[nn.Sequential, int]:
    layers = []
    for c in channels:
        layers += [nn.Linear(cin, c, bias=False), nn.BatchNorm1d(c, momentum=momentum), nn.ReLU()]
        cin = c
    return nn.Sequential(*layers), cin


class PointDirection(nn.Module):
    """Direction logits (R,) of rois (R, 7) from their raw points (module docstring)."""

    def __init__(
        self, point_features: int, cfg: RoIDirectionConfig, range_m: float, colour: bool, bn=0.01
    ):
        """point_features: channels after x, y, z (intensity, ...); range_m scales the RoI's
        distance to the sensor; colour: points carry the cameras' RGB where they project (and
        whether any camera sees them)."""
        super().__init__()
        self.cfg = cfg
        self.range_m = range_m
        self.colour = colour
        cin = 3 + point_features + 3 + 4 * colour
        self.point_mlp, self.point_channels = _mlp(cin, cfg.point_mlp, bn)
        fc, c = _mlp(self.point_channels + 3, cfg.fc, bn)
        self.head = nn.Sequential(fc, nn.Linear(c, 1))

    def view(self, rois: torch.Tensor, sensor: torch.Tensor) -> torch.Tensor:
        """(R, 3): the unit vector to the sensor in each RoI's frame (x, y) and its range."""
        v = points_to_canonical(sensor, rois)[:, :2]
        r = v.norm(dim=-1, keepdim=True).clamp(min=1e-3)
        return torch.cat([v / r, r / self.range_m], -1)

    def forward(self, rois, roi_sample, points, sensor_of_sample, cameras=None) -> torch.Tensor:
        """rois (R, 7) of samples roi_sample (R,); points (P, 1 + 3 + F) with the sample index
        first; sensor_of_sample (B, 3), the sensor in each sample's (augmented) frame;
        cameras (a `CameraBatch`) when `colour`. In training R must be >= 2 (batch norm)."""
        cfg = self.cfg
        seed = None if self.training else 0  # inference: independent of the batch
        pairs = points_in_rois(rois, roi_sample, points, cfg.samples, cfg.scale, cfg.margin, seed)
        view = self.view(rois, sensor_of_sample[roi_sample].to(rois.dtype)).to(points.dtype)
        pooled = points.new_zeros(rois.shape[0], self.point_channels)
        if pairs.roi.numel() > int(self.training):  # batch norm needs 2 points in training
            parts = [pairs.local.to(points.dtype), points[pairs.point, 4:], view[pairs.roi]]
            if self.colour:
                parts += self._colour(points[pairs.point, 1:4], roi_sample[pairs.roi], cameras)
            feats = torch.cat(parts, -1)
            h = self.point_mlp(feats).to(pooled.dtype)  # autocast: reduced dtype
            index = pairs.roi[:, None].expand(-1, h.shape[1])
            pooled = pooled.scatter_reduce(0, index, h, "amax")  # ReLU features: 0 = no point
        return self.head(torch.cat([pooled, view], -1))[:, 0]

    @staticmethod
    def _colour(xyz, sample, cameras) -> list[torch.Tensor]:
        """[(Q, 3) the normalised input image's RGB at each point, (Q, 1) seen by a camera]."""
        if cameras is None:
            raise ValueError("the direction branch reads colour but the batch has no cameras")
        rgb, seen = sample_image_at_points(xyz, sample, cameras.images, cameras, 1)
        return [rgb.to(xyz.dtype), seen[:, None].to(xyz.dtype)]
