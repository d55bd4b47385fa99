"""Merging boxes of several sources (TTA views, ensemble members): 3D weighted box fusion, NMS.

    merged = fuse_tables([table_a, table_b], weights=[2, 1], cfg=MergeConfig(method="wbf"))

Weighted box fusion (Solovyev et al. 2021) lifted to 3D, per frame and per class (boxes of
different classes never fuse). Readings chosen:
- Ranking: each box's fusion weight is its score times its source's weight.
- Clusters: the leaders are the boxes greedy rotated-BEV NMS keeps at the class's merge IoU
  (`geometry.batched_rotated_nms`, frames as the NMS groups); every other box joins the
  highest-ranked leader of its frame it overlaps with BEV IoU > the threshold (its
  suppressor or a better one). This compares against the leader, not against the running
  fused box of the original sequential WBF: the same clusters in the common case, with no
  loop over boxes.
- Fused centre and size: fusion-weighted means. Heading: every member is first folded onto
  the leader's heading modulo pi (a box seen back to front is the same box), then the
  fusion-weighted circular mean is taken; it stays within pi/2 of the leader, i.e. the fused
  box keeps the leader's direction.
- Fused score (WBF's "avg" with model weights): the source-weighted mean of the members'
  scores times the share of the total source weight whose sources voted (each source
  counted once per cluster). A box only one of two equal sources found keeps its place at
  half its score; identical sources give back their boxes and scores. This equals
  `ensemble_boxes.weighted_boxes_fusion` when each source puts at most one box in a cluster.
- One source: returned unchanged (fusing a model's boxes with themselves is not TTA).
NMS (`method: nms`): per class and frame, greedy rotated-BEV NMS over all sources by fusion
weight; a kept box keeps its place and gets score x weight / max weight.
Frames are fused in groups of at most `MAX_PAIRS` box pairs, so memory stays bounded on a
whole Waymo split.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable

__all__ = ["MergeConfig", "fuse", "fuse_tables", "parse_merge_iou"]

MAX_PAIRS = 2_000_000  # box pairs (an upper bound: boxes per frame squared) fused at once


class MergeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    method: Literal["wbf", "nms"] = Field("wbf", description="weighted box fusion or NMS")
    iou: float = Field(0.55, gt=0, lt=1, description="BEV IoU that clusters two boxes")
    iou_per_class: dict[str, float] = Field(
        default_factory=dict, description="class -> BEV IoU (classes not named use iou)"
    )

    def threshold(self, label: str) -> float:
        return float(self.iou_per_class.get(label, self.iou))


def parse_merge_iou(text: str, cfg: MergeConfig) -> MergeConfig:
    """`--merge-iou`: `0.6` (every class) and/or `VEHICLE=0.7,PEDESTRIAN=0.5`."""
    iou, per = cfg.iou, dict(cfg.iou_per_class)
    for part in text.split(","):
        name, eq, value = part.strip().rpartition("=")
        try:
            t = float(value)
        except ValueError:
            t = -1.0
        if not 0 < t < 1 or (eq and not name):
            raise UsageError(f"--merge-iou {part!r}: expected T or CLASS=T with 0 < T < 1")
        if eq:
            per[name] = t
        else:
            iou = t
    return cfg.model_copy(update={"iou": iou, "iou_per_class": per})


def _leaders(params, rank_score, frame_code, thr):
    import torch

    from aydiv_cli.geometry import batched_rotated_nms

    keep = batched_rotated_nms(
        torch.from_numpy(params), torch.from_numpy(rank_score), torch.from_numpy(frame_code), thr
    )
    return keep.numpy()


def _assign(params, frame_code, leaders, thr) -> np.ndarray:
    """(N,) cluster leader of every box: the best-ranked same-frame leader with IoU > thr."""
    import torch

    from aydiv_cli.geometry import bev_iou_aligned

    n = len(params)
    lf = frame_code[leaders]
    order = np.lexsort((np.arange(len(leaders)), lf))  # by frame, then rank
    sorted_leaders = leaders[order]
    count = np.bincount(lf, minlength=int(frame_code.max()) + 1)
    start = np.cumsum(count) - count
    per_box = count[frame_code]
    box = np.repeat(np.arange(n), per_box)
    within = np.arange(len(box)) - np.repeat(np.cumsum(per_box) - per_box, per_box)
    leader = sorted_leaders[np.repeat(start[frame_code], per_box) + within]
    radius = np.hypot(params[:, 3], params[:, 4]) / 2  # boxes farther apart cannot overlap
    gap = np.hypot(*(params[box, :2] - params[leader, :2]).T)
    near = gap <= radius[box] + radius[leader]
    box, leader = box[near], leader[near]
    iou = bev_iou_aligned(torch.from_numpy(params[box]), torch.from_numpy(params[leader]))
    ok = (iou.numpy() > thr) | (box == leader)
    first_box, first = np.unique(box[ok], return_index=True)
    out = np.arange(n)  # a box no leader claims (rounding at the threshold) stands alone
    out[first_box] = leader[ok][first]
    return out


def _wbf(params, score, source, weights, frame_code, thr):
    w = weights[source]
    fw = score * w
    leader = _assign(params, frame_code, _leaders(params, fw, frame_code, thr), thr)
    heads, cid = np.unique(leader, return_inverse=True)
    k = len(heads)
    sw = np.bincount(cid, fw, k)
    out = np.empty((k, 7))
    for j in range(6):  # a loop over the box's six linear parameters
        out[:, j] = np.bincount(cid, fw * params[:, j], k) / sw
    lead_yaw = params[heads, 6]
    d = np.mod(params[:, 6] - lead_yaw[cid] + np.pi / 2, np.pi) - np.pi / 2
    mean_d = np.arctan2(np.bincount(cid, fw * np.sin(d), k), np.bincount(cid, fw * np.cos(d), k))
    out[:, 6] = np.mod(lead_yaw + mean_d + np.pi, 2 * np.pi) - np.pi
    mean_score = np.bincount(cid, fw, k) / np.bincount(cid, w, k)
    voter_cluster, voter = np.unique(np.stack([cid, source], 1), axis=0).T
    share = np.bincount(voter_cluster, weights[voter], k) / weights.sum()
    return out, mean_score * np.minimum(share, 1.0), frame_code[heads]


def _nms(params, score, source, weights, frame_code, thr):
    fw = score * weights[source]
    keep = _leaders(params, fw, frame_code, thr)
    return params[keep], (score * weights[source] / weights.max())[keep], frame_code[keep]


def fuse(table: BoxTable, source: np.ndarray, weights, cfg: MergeConfig) -> BoxTable:
    """Merge the boxes of `table` whose row i comes from source `source[i]` (of len(weights))."""
    weights = np.asarray(weights, dtype=np.float64)
    source = np.asarray(source, dtype=np.int64)
    if len(weights) == 1:
        return table
    frames = table.frame_set()
    fcode_of = {f: i for i, f in enumerate(frames)}
    frame_code = np.array([fcode_of[f] for f in table.frame_id], dtype=np.int64)
    merge = _wbf if cfg.method == "wbf" else _nms
    cost = np.bincount(frame_code, minlength=len(frames)).astype(np.float64) ** 2
    chunk = ((np.cumsum(cost) - cost) // MAX_PAIRS)[frame_code]  # frames in bounded groups
    parts = []
    for label in sorted(set(table.label.tolist()) - {None}):  # a loop over classes
        for k in np.unique(chunk):  # and over groups of frames (bounded memory)
            sel = (table.label == label) & (chunk == k)
            if not sel.any():
                continue
            p, s, fc = merge(
                table.params[sel], table.score[sel], source[sel], weights, frame_code[sel],
                cfg.threshold(label),
            )  # fmt: skip
            parts.append((p, s, fc, np.full(len(p), label, dtype=object)))
    if not parts:
        return BoxTable.empty().with_frames(frames)
    p, s, fc, lab = (np.concatenate(x) for x in zip(*parts, strict=True))
    order = np.lexsort((-s, fc))
    names = np.asarray(frames, dtype=object)
    return BoxTable(names[fc[order]], lab[order], p[order], score=s[order], frames=frames)


def fuse_tables(tables: list[BoxTable], weights, cfg: MergeConfig) -> BoxTable:
    """Merge whole tables (one per source); frames: every frame any table covers."""
    from aydiv_cli.predictions import merge_tables

    frames = list(dict.fromkeys(f for t in tables for f in t.frame_set()))
    joined = merge_tables(tables).with_frames(frames)
    source = np.concatenate([np.full(len(t), i) for i, t in enumerate(tables)])
    return fuse(joined, source, weights, cfg)
