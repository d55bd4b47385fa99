"""Up to S raw LiDAR points inside each RoI, in the RoI's canonical frame.

    pairs = points_in_rois(rois, roi_sample, points, samples=64, scale=1.2, margin=(.3, .3, .2))
    pairs.roi, pairs.point          # (Q,) RoI and point index of each kept pair
    pairs.local                     # (Q, 3) x, y, z in the RoI frame / its enlarged half-extent

A point is inside when |local| < half-extent * scale + margin per axis (scale on length and
width only). Each RoI keeps a uniform random sample of at most `samples` of its points: each
point of a sample draws one random key, and a RoI keeps its `samples` points of smallest key.
The keys come from torch's global generator (training), or with `seed` from a generator
seeded afresh for every sample, so that what a RoI reads depends on its own frame alone, not
on the batch it came in (inference: the same boxes at any batch size).

Candidates without a (RoI x point) product: the points of a sample are sorted by column of
width c (c = the largest RoI's circumscribed diameter) and by y within a column, so every RoI
reads two runs of the sorted points (the columns its circle touches, within +-radius in y),
found by binary search, and tests exactly only those, as one flat list (no padding). The
Python loop runs over samples only.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from aydiv_cli.model.roi_grid import points_to_canonical

_COLUMN = 1.0e4  # key = column * _COLUMN + y: columns apart by more than any |y|


@dataclass
class RoIPoints:
    roi: torch.Tensor  # (Q,) int64
    point: torch.Tensor  # (Q,) int64 into the points
    local: torch.Tensor  # (Q, 3) normalised canonical coordinates, each in (-1, 1)


def _half_extent(rois: torch.Tensor, scale: float, margin) -> torch.Tensor:
    m = torch.as_tensor(margin, dtype=rois.dtype, device=rois.device)
    s = torch.tensor([scale, scale, 1.0], dtype=rois.dtype, device=rois.device)
    return rois[:, 3:6] / 2 * s + m


def _runs(xy: torch.Tensor, centres: torch.Tensor, radius: torch.Tensor):
    """The candidates of circles (centres (R, 2), radius (R,)) among points xy (n, 2), flat:
    (owner (T,), index (T,) into xy), the points of the two column runs each circle touches
    (a superset of the points in it)."""
    width = float(2 * radius.max().clamp(min=1e-3))
    xy = xy.double()
    key = torch.floor(xy[:, 0] / width) * _COLUMN + xy[:, 1]
    key, order = torch.sort(key)
    c = centres.double()
    first = torch.floor((c[:, 0] - radius) / width)
    lo, hi = [], []
    for k in (first, first + 1):  # a circle of diameter <= width touches at most two columns
        lo.append(torch.searchsorted(key, k * _COLUMN + c[:, 1] - radius))
        hi.append(torch.searchsorted(key, k * _COLUMN + c[:, 1] + radius, right=True))
    lo, hi = torch.stack(lo, 1).flatten(), torch.stack(hi, 1).flatten()  # (2R,)
    length = hi - lo
    run = torch.repeat_interleave(torch.arange(len(lo), device=xy.device), length)
    start = torch.cumsum(length, 0) - length
    pos = lo[run] + torch.arange(len(run), device=xy.device) - start[run]
    return run // 2, order[pos]


def points_in_rois(
    rois: torch.Tensor,
    roi_sample: torch.Tensor,
    points: torch.Tensor,
    samples: int,
    scale: float,
    margin,
    seed: int | None = None,
) -> RoIPoints:
    """rois (R, 7) of samples roi_sample (R,); points (P, 1 + F), column 0 the sample index,
    then x, y, z. See the module docstring."""
    dev = rois.device
    half = _half_extent(rois, scale, margin)
    radius = half[:, :2].norm(dim=1)
    out_roi, out_point = [], []
    point_sample = points[:, 0].long()
    for b in torch.unique(roi_sample).tolist():
        ridx = (roi_sample == b).nonzero(as_tuple=True)[0]
        pidx = (point_sample == b).nonzero(as_tuple=True)[0]
        if pidx.numel() == 0:
            continue
        xyz = points[pidx, 1:4].to(rois.dtype)
        owner, cand = _runs(xyz[:, :2], rois[ridx, :2], radius[ridx])
        local = points_to_canonical(xyz[cand], rois[ridx[owner]])
        inside = (local.abs() < half[ridx[owner]]).all(-1)
        owner, cand = owner[inside], cand[inside]
        gen = None if seed is None else torch.Generator().manual_seed(seed)
        draw = torch.rand(pidx.numel(), generator=gen).to(dev)
        order = torch.argsort(owner.double() * 2 + draw[cand].double())  # by RoI, then key
        owner, cand = owner[order], cand[order]
        rank = torch.arange(len(owner), device=dev) - torch.searchsorted(owner, owner)
        keep = rank < samples
        out_roi.append(ridx[owner[keep]])
        out_point.append(pidx[cand[keep]])
    if not out_roi:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return RoIPoints(empty, empty, rois.new_zeros(0, 3))
    roi, point = torch.cat(out_roi), torch.cat(out_point)
    local = points_to_canonical(points[point, 1:4].to(rois.dtype), rois[roi])
    return RoIPoints(roi, point, local / half[roi])
