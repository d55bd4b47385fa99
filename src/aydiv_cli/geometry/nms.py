"""Greedy non-maximum suppression with rotated BEV IoU, without a Python loop over boxes.

Classic greedy NMS visits boxes by descending score (ties: lower index first) and keeps a box
unless a kept, higher-ranked box overlaps it with BEV IoU `> iou_threshold`. Written over the
ranked boxes, `keep[j] = not any(keep[i] and iou[i, j] > thr for i < j)`: a triangular system
with one solution. It is solved block by block (`block` ranked boxes at a time): a block's
boxes are first tested against all boxes kept so far (one IoU matrix), then the block's own
system is solved by whole-vector fixpoint iteration from `keep = not suppressed`: after k
iterations the first k entries are final, and the first iteration that changes nothing has
reached the unique solution, so the result equals the greedy one exactly (for the same IoU
values). Iterations are bounded by the longest suppression chain inside a block. The exact
rotated IoU is computed only for pairs whose cheap upper bound (axis-aligned rectangles
around the boxes) exceeds the threshold: the decisions are those of the full IoU matrix.
"""

from __future__ import annotations

import torch

from aydiv_cli.geometry.iou import _features, _pairwise_feats, _prepare

__all__ = ["batched_rotated_nms", "rotated_nms"]


def _solve_block(sup: torch.Tensor, keep0: torch.Tensor) -> torch.Tensor:
    """Solve keep_j = keep0_j and not any_i(keep_i and sup_ij) for strictly upper-triangular sup."""
    keep = keep0
    supf = sup.to(torch.float32)
    for _ in range(sup.shape[0] + 1):
        hit = (keep.to(torch.float32) @ supf) > 0
        new = keep0 & ~hit
        if torch.equal(new, keep):
            break
        keep = new
    return keep


def _nms(boxes, scores, labels, iou_threshold, pre_max, post_max, block) -> torch.Tensor:
    (boxes,) = _prepare(boxes)
    scores = torch.as_tensor(scores, device=boxes.device)
    if scores.shape != boxes.shape[:1]:
        raise ValueError(f"scores must have shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    order = torch.sort(scores.detach(), descending=True, stable=True).indices
    if pre_max is not None:
        order = order[: max(int(pre_max), 0)]
    n = order.numel()
    if n == 0 or (post_max is not None and post_max <= 0):
        return order.new_zeros(0)
    feats = _features(boxes.detach()[order])
    lab = None if labels is None else torch.as_tensor(labels, device=boxes.device)[order]
    thr = float(iou_threshold)
    kept: list[torch.Tensor] = []
    n_kept = 0
    for s in range(0, n, block):
        e = min(n, s + block)
        fb = feats[s:e]
        lb = None if lab is None else lab[s:e]
        keep0 = torch.ones(e - s, dtype=torch.bool, device=boxes.device)
        if n_kept:
            prev = torch.cat(kept)
            lp = None if lab is None else lab[prev]
            keep0 = ~(_pairwise_feats(feats[prev], fb, "bev", lp, lb, thr) > thr).any(0)
        sup = _pairwise_feats(fb, fb, "bev", lb, lb, thr) > thr
        sup = torch.triu(sup, diagonal=1)
        keep = _solve_block(sup, keep0)
        idx = keep.nonzero(as_tuple=True)[0] + s
        kept.append(idx)
        n_kept += idx.numel()
        if post_max is not None and n_kept >= post_max:
            break
    pos = torch.cat(kept)
    if post_max is not None:
        pos = pos[:post_max]
    return order[pos]


def rotated_nms(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    iou_threshold: float,
    pre_max: int | None = None,
    post_max: int | None = None,
    *,
    block: int = 256,
) -> torch.Tensor:
    """Greedy NMS of boxes (N, 7) by scores (N,) with rotated BEV IoU `> iou_threshold`.

    `pre_max` keeps only the best-scored candidates before NMS, `post_max` caps the output.
    Returns the kept indices into `boxes` (LongTensor), by descending score.
    """
    return _nms(boxes, scores, None, iou_threshold, pre_max, post_max, block)


def batched_rotated_nms(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor,
    iou_threshold: float,
    pre_max: int | None = None,
    post_max: int | None = None,
    *,
    block: int = 256,
) -> torch.Tensor:
    """Per-class greedy NMS in one call: only boxes with equal `labels` (N,) suppress each other.

    Equals running `rotated_nms` on each class and merging by descending score. `pre_max` and
    `post_max` apply to all classes together (not per class).
    """
    return _nms(boxes, scores, labels, iou_threshold, pre_max, post_max, block)
