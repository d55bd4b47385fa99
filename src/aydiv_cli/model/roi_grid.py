"""RoI grid points and the RoI canonical frame (Voxel R-CNN / PV-RCNN).

An RoI's g x g x g grid points sit at the centres of its g^3 equal cells, in the RoI's own
frame (x along its heading), then rotated by its yaw and moved to its centre.
"""

from __future__ import annotations

import math

import torch


def grid_points(rois: torch.Tensor, g: int) -> torch.Tensor:
    """(R, g^3, 3) grid points of rois (R, 7) in the rois' (ego) frame."""
    dev, dt = rois.device, rois.dtype
    t = (torch.arange(g, device=dev, dtype=dt) + 0.5) / g - 0.5
    gx, gy, gz = torch.meshgrid(t, t, t, indexing="ij")
    unit = torch.stack([gx, gy, gz], -1).reshape(-1, 3)  # (G, 3) in [-0.5, 0.5]
    local = unit[None] * rois[:, None, 3:6]
    c, s = torch.cos(rois[:, 6])[:, None], torch.sin(rois[:, 6])[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return torch.stack([x, y, local[..., 2]], -1) + rois[:, None, :3]


def points_to_canonical(xyz: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """Points (..., 3) in their RoI's frame (centre at 0, RoI heading along +x)."""
    d = xyz - rois[..., :3]
    c, s = torch.cos(rois[..., 6]), torch.sin(rois[..., 6])
    x = d[..., 0] * c + d[..., 1] * s
    y = -d[..., 0] * s + d[..., 1] * c
    return torch.stack([x, y, d[..., 2]], -1)


def to_canonical(boxes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """Boxes (..., 7) in their RoI's frame (centre at 0, RoI heading along +x); the heading is
    flipped by pi when more than pi/2 off, then clamped to [-pi/2, pi/2] (OpenPCDet)."""
    centre = points_to_canonical(boxes[..., :3], rois)
    ry = rois[..., 6]
    h = torch.remainder(boxes[..., 6] - ry, 2 * math.pi)
    opposite = (h > math.pi / 2) & (h < 1.5 * math.pi)
    h = torch.where(opposite, torch.remainder(h + math.pi, 2 * math.pi), h)
    h = torch.where(h > math.pi, h - 2 * math.pi, h).clamp(-math.pi / 2, math.pi / 2)
    return torch.cat([centre, boxes[..., 3:6], h[..., None]], -1)


def from_canonical(local: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
    """Inverse placement: boxes (..., 7) in their RoI's frame back to the ego frame."""
    ry = rois[..., 6]
    c, s = torch.cos(ry), torch.sin(ry)
    x = local[..., 0] * c - local[..., 1] * s + rois[..., 0]
    y = local[..., 0] * s + local[..., 1] * c + rois[..., 1]
    z = local[..., 2] + rois[..., 2]
    return torch.cat(
        [torch.stack([x, y, z], -1), local[..., 3:6], (local[..., 6] + ry)[..., None]], -1
    )
