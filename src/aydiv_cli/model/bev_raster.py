"""Hand-made BEV rasters of the raw points (MV3D's bird's-eye-view maps), beside the learned
BEV features.

Per BEV cell of the 2D backbone's input (voxel size x the 3D backbone's BEV stride):

- `intensity_max`: the largest intensity of the cell's points (0 when empty);
- `density`: min(1, log(1 + n) / log(64)) of its n points (MV3D's normalisation);
- `height_max`: the highest point above the point range's floor, over the range's height.

Reading chosen (not in AYDIV or Voxel R-CNN, whose BEV is the height-compressed sparse CNN
alone): the maps are concatenated to the compressed features before the 2D backbone, so the
RPN's 3x3 convolutions see *where* in an object's footprint the strong returns sit — the
retro-reflective front faces and plates that tell a vehicle's front from its back — one
layer from the input, instead of through the whole sparse CNN (where this cue is not
learned in a few thousand steps on synth-tiny; benchmarks/results/heading-*.jsonl). Off by
default (`model.bev.raster: []`).
"""

from __future__ import annotations

import math

import torch

KINDS = ("intensity_max", "density", "height_max")
_DENSITY_NORM = math.log(64.0)


def bev_raster(
    points: torch.Tensor,
    kinds: list[str],
    point_features: list[str],
    point_range,
    cell_xy: tuple[float, float],
    shape: tuple[int, int, int],
) -> torch.Tensor:
    """points (N, 1 + F): batch index then `point_features`; -> (B, len(kinds), H, W)."""
    b, h, w = shape
    x0, y0, z0, _, _, z1 = (float(v) for v in point_range)
    ix = torch.floor((points[:, 1] - x0) / cell_xy[0]).long()
    iy = torch.floor((points[:, 2] - y0) / cell_xy[1]).long()
    z = points[:, 3]
    keep = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h) & (z >= z0) & (z < z1)
    cell = (points[keep, 0].long() * h + iy[keep]) * w + ix[keep]
    n = b * h * w
    zeros = points.new_zeros(n)
    maps = []
    for kind in kinds:  # a loop over (at most three) map kinds
        if kind == "intensity_max":
            col = 1 + point_features.index("intensity")
            m = zeros.scatter_reduce(0, cell, points[keep, col].clamp(min=0), "amax")
        elif kind == "density":
            count = zeros.index_add(0, cell, torch.ones_like(cell, dtype=points.dtype))
            m = (torch.log1p(count) / _DENSITY_NORM).clamp(max=1.0)
        else:  # height_max
            m = zeros.scatter_reduce(0, cell, (z[keep] - z0) / (z1 - z0), "amax")
        maps.append(m.view(b, h, w))
    return torch.stack(maps, 1) if maps else points.new_zeros(b, 0, h, w)
