"""Upright 3D boxes `(x, y, z, length, width, height, yaw)` (geometric centre, yaw CCW from +x).

All functions are batched and vectorised in torch and work on CPU and CUDA alike.
"""

from __future__ import annotations

import torch

from aydiv_cli.geometry.transforms import rotation_z

# Unit corners in box coordinates, scaled by (l, w, h)/2. Order: bottom face CCW seen from
# above starting at front-left (+x, +y), then the top face in the same order.
_UNIT_CORNERS = torch.tensor(
    [
        [1, 1, -1], [-1, 1, -1], [-1, -1, -1], [1, -1, -1],
        [1, 1, 1], [-1, 1, 1], [-1, -1, 1], [1, -1, 1],
    ],
    dtype=torch.float64,
) / 2  # fmt: skip


def box_corners(boxes: torch.Tensor) -> torch.Tensor:
    """Corners (..., 8, 3) of boxes (..., 7); bottom face first, each face CCW from above."""
    unit = _UNIT_CORNERS.to(boxes.device, boxes.dtype)
    local = unit * boxes[..., None, 3:6]
    R = rotation_z(boxes[..., 6])
    return local @ R.transpose(-1, -2) + boxes[..., None, :3]


def bev_corners(boxes: torch.Tensor) -> torch.Tensor:
    """BEV corners (..., 4, 2) of boxes (..., 7 or 5: x, y, l, w, yaw), CCW from front-left."""
    if boxes.shape[-1] == 7:
        boxes = boxes[..., [0, 1, 3, 4, 6]]
    unit = _UNIT_CORNERS[:4, :2].to(boxes.device, boxes.dtype)
    local = unit * boxes[..., None, 2:4]
    c, s = torch.cos(boxes[..., 4]), torch.sin(boxes[..., 4])
    R = torch.stack([c, -s, s, c], dim=-1).reshape(*boxes.shape[:-1], 2, 2)
    return local @ R.transpose(-1, -2) + boxes[..., None, :2]


def points_to_box_frame(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Points (N, 3) in each box's local frame: (M, N, 3)."""
    d = points[None, :, :3] - boxes[:, None, :3]
    c = torch.cos(boxes[:, 6])[:, None]
    s = torch.sin(boxes[:, 6])[:, None]
    x = d[..., 0] * c + d[..., 1] * s
    y = -d[..., 0] * s + d[..., 1] * c
    return torch.stack([x, y, d[..., 2]], dim=-1)


def _inside(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Paired test: point i inside box i (N,) (|local| <= size/2)."""
    d = points[:, :3] - boxes[:, :3]
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    x = d[:, 0] * c + d[:, 1] * s
    y = -d[:, 0] * s + d[:, 1] * c
    local = torch.stack([x, y, d[:, 2]], dim=-1)
    return (local.abs() <= boxes[:, 3:6] / 2).all(dim=-1)


def points_in_boxes_index(
    points: torch.Tensor, boxes: torch.Tensor, cell: float | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """All (box index, point index) pairs with the point inside the box, as two (P,) tensors.

    Sparse and fast for real scenes (most of a sweep is nowhere near a box): a BEV grid of
    `cell` metres (default: about the typical box extent) spans the boxes' bounding
    rectangles; a point is a candidate only when its z is within some box's height range and
    its cell is covered by some box's rectangle (a 2D difference array, O(points + cells)).
    Candidates are bucketed by cell, each box visits only the cells its rectangle covers, and
    only those pairs get the exact test. Pairs are ordered by box, then by point index.
    """
    dev = points.device
    empty = torch.zeros(0, dtype=torch.long, device=dev)
    if len(points) == 0 or len(boxes) == 0:
        return empty, empty
    pts = points[:, :3].to(boxes.dtype)
    c, s = torch.cos(boxes[:, 6]).abs(), torch.sin(boxes[:, 6]).abs()
    ex = (boxes[:, 3] * c + boxes[:, 4] * s) / 2  # BEV bounding half extents
    ey = (boxes[:, 3] * s + boxes[:, 4] * c) / 2
    if cell is None:
        cell = float(torch.clamp(2 * torch.maximum(ex, ey).median(), 0.25, 16.0))
    half = torch.stack([ex, ey], dim=1)
    lo = (boxes[:, :2] - half).min(dim=0).values
    b0 = torch.floor((boxes[:, :2] - half - lo) / cell).long()  # (M, 2) first cell
    b1 = torch.floor((boxes[:, :2] + half - lo) / cell).long()  # (M, 2) last cell
    nx, ny = (int(v) + 1 for v in b1.max(dim=0).values)
    # cells covered by some box: 2D difference array of the rectangles, then prefix sums
    cover = torch.zeros(nx + 1, ny + 1, dtype=torch.int32, device=dev)
    one = torch.ones(len(boxes), dtype=torch.int32, device=dev)
    x0, y0, x1, y1 = b0[:, 0], b0[:, 1], b1[:, 0] + 1, b1[:, 1] + 1
    for ix, iy, sign in ((x0, y0, 1), (x0, y1, -1), (x1, y0, -1), (x1, y1, 1)):
        cover.index_put_((ix, iy), sign * one, accumulate=True)
    covered = cover.cumsum(0).cumsum(1)[:nx, :ny] > 0
    zlo = (boxes[:, 2] - boxes[:, 5] / 2).min()
    zhi = (boxes[:, 2] + boxes[:, 5] / 2).max()
    ij = torch.floor((pts[:, :2] - lo) / cell).long()
    ok = (pts[:, 2] >= zlo) & (pts[:, 2] <= zhi) & (ij >= 0).all(1)
    ok &= (ij[:, 0] < nx) & (ij[:, 1] < ny)
    cand = torch.nonzero(ok).squeeze(1)
    cand = cand[covered[ij[cand, 0], ij[cand, 1]]]
    cell_id = ij[cand, 0] * ny + ij[cand, 1]
    order = torch.argsort(cell_id, stable=True)
    sorted_id = cell_id[order]
    nxs, nys = b1[:, 0] - b0[:, 0] + 1, b1[:, 1] - b0[:, 1] + 1
    ncell = nxs * nys
    box_of_cell = torch.repeat_interleave(torch.arange(len(boxes), device=dev), ncell)
    k = torch.arange(int(ncell.sum()), device=dev) - torch.repeat_interleave(
        torch.cumsum(ncell, 0) - ncell, ncell
    )
    nyb = nys[box_of_cell]
    cid = (b0[box_of_cell, 0] + k // nyb) * ny + b0[box_of_cell, 1] + k % nyb
    start = torch.searchsorted(sorted_id, cid, side="left")
    count = torch.searchsorted(sorted_id, cid, side="right") - start
    box_idx = torch.repeat_interleave(box_of_cell, count)
    j = torch.arange(int(count.sum()), device=dev) - torch.repeat_interleave(
        torch.cumsum(count, 0) - count, count
    )
    point_idx = cand[order[torch.repeat_interleave(start, count) + j]]
    keep = _inside(pts[point_idx], boxes[box_idx])
    box_idx, point_idx = box_idx[keep], point_idx[keep]
    sort = torch.argsort(box_idx * len(points) + point_idx)
    return box_idx[sort], point_idx[sort]


def points_in_boxes(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Membership mask (M, N): point n lies in box m (|local| <= size/2 per axis)."""
    mask = torch.zeros(len(boxes), len(points), dtype=torch.bool, device=points.device)
    b, p = points_in_boxes_index(points, boxes)
    mask[b, p] = True
    return mask


def count_points_in_boxes(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Number of points inside each box (M,) int64."""
    b, _ = points_in_boxes_index(points, boxes)
    return torch.bincount(b, minlength=len(boxes))
