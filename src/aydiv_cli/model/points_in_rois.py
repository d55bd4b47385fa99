"""Up to S raw LiDAR points inside each RoI, in the RoI's canonical frame.

    pairs = points_in_rois(rois, roi_sample, points, samples=64, scale=1.2, margin=(.3, .3, .2))
    pairs.roi, pairs.point          # (Q,) RoI and point index of each kept pair
    pairs.local                     # (Q, 3) x, y, z in the RoI frame / its enlarged half-extent

A point is inside when |local| < half-extent * scale + margin per axis (scale on length and
width only). Each RoI keeps a uniform random sample of at most `samples` of its points: each
point of a sample draws one random key (`generator`), and a RoI keeps its `samples` points of
smallest key.

Candidates without a (RoI x point) product: the points of a sample are sorted by column of
width c (c = the largest RoI's circumscribed diameter) and by y within a column, so every RoI
reads two runs of the sorted points (the columns its circle touches, within +-radius in y),
found by binary search; the candidates are padded to the longest run and tested exactly. The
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


def _candidates(xy: torch.Tensor, centres: torch.Tensor, radius: torch.Tensor):
    """Indices (R, 2L) into xy (n, 2) (-1 = padding) of the points in the two column runs of
    each circle (centres (R, 2), radius (R,)); a superset of the points in each circle."""
    width = float(2 * radius.max().clamp(min=1e-3))
    xy = xy.double()
    col = torch.floor(xy[:, 0] / width)
    key = col * _COLUMN + xy[:, 1]
    key, order = torch.sort(key)
    c = centres.double()
    first = torch.floor((c[:, 0] - radius) / width)
    lo, hi = [], []
    for k in (first, first + 1):  # a circle of diameter <= width touches at most two columns
        lo.append(torch.searchsorted(key, k * _COLUMN + c[:, 1] - radius))
        hi.append(torch.searchsorted(key, k * _COLUMN + c[:, 1] + radius, right=True))
    lo, hi = torch.stack(lo, 1), torch.stack(hi, 1)  # (R, 2)
    length = int((hi - lo).max()) if lo.numel() else 0
    idx = lo[..., None] + torch.arange(length, device=xy.device)  # (R, 2, L)
    ok = idx < hi[..., None]
    picked = order[idx.clamp(max=max(len(order) - 1, 0))]
    return torch.where(ok, picked, torch.full_like(picked, -1)).flatten(1)


def points_in_rois(
    rois: torch.Tensor,
    roi_sample: torch.Tensor,
    points: torch.Tensor,
    samples: int,
    scale: float,
    margin,
    generator: torch.Generator | None = None,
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
        cand = _candidates(xyz[:, :2], rois[ridx, :2], radius[ridx])  # (r, m) local indices
        local = points_to_canonical(xyz[cand.clamp(min=0)], rois[ridx, None])
        inside = (local.abs() < half[ridx, None]).all(-1) & (cand >= 0)
        draw = torch.rand(pidx.numel(), generator=generator, device="cpu").to(dev)
        rank = torch.where(inside, draw[cand.clamp(min=0)], torch.full_like(local[..., 0], 2.0))
        k = min(samples, rank.shape[1])
        best, pos = torch.topk(rank, k, dim=1, largest=False)
        rr, jj = (best < 2).nonzero(as_tuple=True)
        out_roi.append(ridx[rr])
        out_point.append(pidx[cand[rr, pos[rr, jj]]])
    if not out_roi:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return RoIPoints(empty, empty, rois.new_zeros(0, 3))
    roi, point = torch.cat(out_roi), torch.cat(out_point)
    local = points_to_canonical(points[point, 1:4].to(rois.dtype), rois[roi])
    return RoIPoints(roi, point, local / half[roi])
