"""Waymo Open Dataset detection metric: AP and APH at LEVEL_1 / LEVEL_2 (METRICS.md §1).

Reproduces `compute_detection_metrics_main.cc` with its default config (= the Python
`WODDetectionEvaluator` default, the TF op fed with the tool's GT preprocessing):

- GT preprocessing of the C++ tool: GT with `num_points <= 0` are dropped (predictions on
  them become FPs); difficulty 0 (unset) becomes LEVEL_2 if `num_points <= 5`, else
  LEVEL_1; preset LEVEL_1 / LEVEL_2 are kept. Predictions are never filtered.
- Breakdowns OBJECT_TYPE (per type) and RANGE (per type x [0, 30), [30, 50), [50, +inf) by
  the 3D centre distance; exactly 30.0 / 50.0 fall in the upper band), each at LEVEL_1 and
  LEVEL_2: 32 in all, named as the evaluator names them. GT and predictions are sharded
  independently, each by its own centre, so a pair straddling a band boundary is an FN in
  one band and an FP in the other. Objects whose label maps to no Waymo type are in no shard.
- Per frame, shard and score cutoff (0.00, 0.01, ..., 1.00): Hungarian matching that
  maximises the sum of `round(IoU * 1e6)` over pairs with `IoU >= threshold` (VEHICLE 0.7,
  others 0.5); IoU is the exact 3D IoU, 0 if any of l, w, h <= 0.01 (or >= 1e6) or the
  closed z intervals do not overlap. As in the evaluator, scores, IoUs and thresholds are
  compared in float32 (the proto fields are `float`) while boxes stay float64.
- TP: a matched prediction, adding heading accuracy `1 - |wrap(h_pd) - wrap(h_gt)|/pi`
  (folded to [0, pi]) to `sum_ha`. FP: an unmatched prediction (no NLZ information here).
  FN at level L: an unmatched GT with difficulty <= L. Matching runs once over all GT, so a
  prediction matched to a LEVEL_2 GT is still a TP at LEVEL_1 (issue #446).
- AP / APH: `ComputeMeanAveragePrecision` (recall -> max precision seeded with (0, 1),
  running maximum from high recall down, points inserted every 0.05 recall across gaps,
  the r = 0 point takes the precision of its neighbour, trapezoid rule). APH uses the
  heading-weighted precision with the unweighted recall; where recall is 0, P = P_H = 1.

Speed: IoUs are computed once for all same-frame, same-type candidate pairs in one call.
Matching is decomposed into connected components of the above-threshold graph per
breakdown family. A component with one GT or one prediction is solved in closed form for
all cutoffs at once (the best-weight edge among the predictions present); only components
with several GT *and* several predictions go to `scipy.optimize.linear_sum_assignment`, once
per distinct set of predictions above a cutoff (the set changes only where a score crosses
one). Exact weight ties (identical or duplicated boxes) are broken towards the earlier
prediction, then the earlier GT, in file order: what the evaluator's Kuhn-Munkres does for
a GT with several identical predictions (it visits predictions in order) and a prediction
on identical GT; the reference cases, full of such duplicates, agree count for count.
Boxes and AP are float64 (the evaluator accumulates AP in float32): AP / APH agree with
the official op to about 2e-7.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from aydiv_cli.geometry import iou3d_aligned
from aydiv_cli.predictions import BoxTable

TYPES = ("VEHICLE", "PEDESTRIAN", "SIGN", "CYCLIST")  # Label.Type 1..4, the shard order
RANGE_BANDS = ("[0, 30)", "[30, 50)", "[50, +inf)")
RANGE_EDGES = (30.0, 50.0)
LEVELS = (1, 2)
DEFAULT_IOU = {"VEHICLE": 0.7, "PEDESTRIAN": 0.5, "SIGN": 0.5, "CYCLIST": 0.5}
MIN_BOX_DIM, MAX_BOX_DIM = 1e-2, 1e6
MAX_IOU = 1_000_000  # kMaxIoU: matching weights are round(IoU * 1e6)
PAIR_CHUNK = 1 << 21  # candidate pairs generated at a time


def default_score_cutoffs() -> np.ndarray:
    """0.00, 0.01, ..., 0.99, 1.00 as the evaluator stores them (float32 of i * 0.01)."""
    return np.array([i * 0.01 for i in range(100)] + [1.0], dtype=np.float32)


def breakdown_name(family: str, type_index: int, band: int | None, level: int) -> str:
    t = TYPES[type_index]
    if family == "OBJECT_TYPE":
        return f"OBJECT_TYPE_TYPE_{t}_LEVEL_{level}"
    return f"RANGE_TYPE_{t}_{RANGE_BANDS[band]}_LEVEL_{level}"


def breakdown_names() -> list[str]:
    """The 32 breakdowns in the evaluator's order (generator, shard, level)."""
    names = [breakdown_name("OBJECT_TYPE", t, None, lv) for t in range(4) for lv in LEVELS]
    names += [
        breakdown_name("RANGE", t, b, lv) for t in range(4) for b in range(3) for lv in LEVELS
    ]
    return names


@dataclass
class WaymoSettings:
    """Evaluator settings; the defaults are the official ones."""

    type_of_label: dict[str, str] = field(default_factory=lambda: {t: t for t in TYPES})
    iou_thresholds: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_IOU))
    score_cutoffs: np.ndarray = field(default_factory=default_score_cutoffs)
    recall_delta: float = 0.05
    drop_gt_without_points: bool = True
    level_2_max_points: int = 5


@dataclass
class Counts:
    """Per breakdown and cutoff: TP, FP, FN and sum of heading accuracies, (B, K) arrays."""

    names: list[str]
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    sum_ha: np.ndarray


@dataclass
class WaymoOutput:
    metrics: dict[str, dict[str, float]]  # breakdown -> {AP, APH}
    per_cutoff: dict[str, dict[str, list]]  # breakdown -> tp, fp, fn, precision, recall, ...
    score_cutoffs: np.ndarray
    num_gt: int
    num_gt_after_preprocessing: int
    num_gt_level_2: int
    num_pred: int
    num_frames: int


# -- AP ----------------------------------------------------------------------------------


def mean_average_precision(precisions, recalls, delta: float = 0.05) -> float:
    """Waymo's `ComputeMeanAveragePrecision` (metrics_utils.cc), in float64.

    >>> mean_average_precision([0.1], [0.2])
    0.02
    """
    p = np.asarray(precisions, np.float64)
    r = np.asarray(recalls, np.float64)
    if len(p) == 0:
        return 0.0
    # recall -> max precision, seeded with (0, 1); std::map iterates keys in order.
    keys, inv = np.unique(np.concatenate([[0.0], r]), return_inverse=True)
    best = np.full(len(keys), -np.inf)
    np.maximum.at(best, inv, np.concatenate([[1.0], p]))
    pr: list[tuple[float, float]] = []  # (precision, recall), recall descending
    last_recall = keys[0]  # the map's first key, as the C++ code initialises it
    max_p = 0.0
    for key, prec in zip(keys[::-1], best[::-1], strict=True):
        while last_recall - key > delta + 1e-6:
            last_recall -= delta
            pr.append((max_p, last_recall))
        max_p = max(prec, max_p)
        pr.append((max_p, key))
        last_recall = key
    if len(pr) >= 2:  # the fake (r = 0, p = 1) point takes its neighbour's precision
        pr[-1] = (pr[-2][0], pr[-1][1])
    return float(
        sum(0.5 * (pr[i - 1][1] - pr[i][1]) * (pr[i - 1][0] + pr[i][0]) for i in range(1, len(pr)))
    )


def heading_accuracy(h_pd: np.ndarray, h_gt: np.ndarray) -> np.ndarray:
    """`1 - |wrap(h_pd) - wrap(h_gt)| / pi` with the difference folded into [0, pi]."""
    a = _wrap(np.asarray(h_pd, np.float64))
    b = _wrap(np.asarray(h_gt, np.float64))
    d = np.abs(a - b)
    d = np.where(d > math.pi, 2 * math.pi - d, d)
    return np.clip(1.0 - d / math.pi, 0.0, 1.0)


def _wrap(a: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi) as the evaluator's NormalizeAngle (PositiveModulo)."""
    two_pi = 2 * math.pi
    x = a + math.pi
    m = x - np.trunc(x * (1 / two_pi)) * two_pi
    shifted = two_pi + m
    m = np.where(m >= 0, m, np.where(shifted >= two_pi, 0.0, shifted))
    return m - math.pi


# -- the evaluation --------------------------------------------------------------------


def _type_index(labels: np.ndarray, type_of_label: dict[str, str]) -> np.ndarray:
    lut = {lb: TYPES.index(t) for lb, t in type_of_label.items()}
    return np.array([lut.get(lb, -1) for lb in labels], dtype=np.int64)


def _band(params: np.ndarray) -> np.ndarray:
    r = np.sqrt((params[:, :3] ** 2).sum(axis=1))
    return np.searchsorted(np.asarray(RANGE_EDGES), r, side="right")


def _frame_codes(gt: BoxTable, pred: BoxTable) -> tuple[np.ndarray, np.ndarray, int]:
    both = np.concatenate([gt.frame_id, pred.frame_id]).astype(str)
    uniq, codes = np.unique(both, return_inverse=True)
    frames = set(uniq.tolist()) | set(gt.frame_set())
    return codes[: len(gt)], codes[len(gt) :], len(frames)


def _candidate_pairs(key_gt, key_pd, xyr_gt, xyr_pd, z_gt, z_pd):
    """(pred, gt) index pairs with equal key whose circumscribed circles and z ranges meet."""
    order = np.argsort(key_gt, kind="stable")
    sk = key_gt[order]
    start = np.searchsorted(sk, key_pd, side="left")
    count = np.searchsorted(sk, key_pd, side="right") - start
    out_p, out_g = [], []
    csum = np.cumsum(count)
    i0 = 0
    while i0 < len(key_pd):
        i1 = int(np.searchsorted(csum, (csum[i0 - 1] if i0 else 0) + PAIR_CHUNK, side="right"))
        i1 = max(i1, i0 + 1)
        c = count[i0:i1]
        tot = int(c.sum())
        if tot:
            p = np.repeat(np.arange(i0, i1), c)
            offs = np.arange(tot) - np.repeat(np.cumsum(c) - c, c)
            g = order[np.repeat(start[i0:i1], c) + offs]
            d2 = ((xyr_pd[p, :2] - xyr_gt[g, :2]) ** 2).sum(1)
            reach = (xyr_pd[p, 2] + xyr_gt[g, 2]) * 1.001
            ok = (d2 <= reach * reach) & (
                np.abs(z_pd[p, 0] - z_gt[g, 0]) <= z_pd[p, 1] + z_gt[g, 1]
            )
            out_p.append(p[ok])
            out_g.append(g[ok])
        i0 = i1
    if not out_p:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(out_p), np.concatenate(out_g)


def _iou(pd_params: np.ndarray, gt_params: np.ndarray) -> np.ndarray:
    """Waymo's ComputeIoU3d for paired boxes, float64, with the tiny / huge box rules."""
    if len(pd_params) == 0:
        return np.zeros(0)
    iou = iou3d_aligned(torch.from_numpy(pd_params), torch.from_numpy(gt_params)).numpy()
    dims = np.concatenate([pd_params[:, 3:6], gt_params[:, 3:6]], axis=1)
    bad = (dims <= MIN_BOX_DIM).any(1) | (dims >= MAX_BOX_DIM).any(1)
    return np.where(bad, 0.0, iou)


def _add_interval(acc: np.ndarray, shard, lo, hi, value) -> None:
    """acc[shard, lo..hi] += value on a difference array of width K + 1."""
    keep = hi >= lo
    np.add.at(acc, (shard[keep], lo[keep]), value[keep])
    np.add.at(acc, (shard[keep], hi[keep] + 1), -value[keep])


def _first_per_group(group: np.ndarray) -> np.ndarray:
    """Mask of the first element of each run of a sorted group array."""
    first = np.ones(len(group), bool)
    first[1:] = group[1:] != group[:-1]
    return first


def _match_family(
    e_pd, e_gt, e_w, e_ha, kmax, gt_shard, gt_l1, n_pd, n_gt, n_shards, n_cut, matched=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TP, sum_ha and TPs on LEVEL_1 GT per (shard, cutoff) for one breakdown family.

    `e_*`: the family's above-threshold edges (global pred / gt indices, integer weights,
    heading accuracies); `kmax[p]`: the last cutoff index at which prediction p is present;
    `matched`: the `matched_intervals` of these edges when already known.
    """
    tp = np.zeros((n_shards, n_cut + 1))
    ha = np.zeros((n_shards, n_cut + 1))
    tp1 = np.zeros((n_shards, n_cut + 1))
    if matched is None:
        matched = matched_intervals(e_pd, e_gt, e_w, kmax, n_pd, n_gt, n_cut)
    sel, lo, hi = matched
    if len(sel):
        shard = gt_shard[e_gt[sel]]
        _add_interval(tp, shard, lo, hi, np.ones(len(lo)))
        _add_interval(ha, shard, lo, hi, e_ha[sel])
        _add_interval(tp1, shard, lo, hi, gt_l1[e_gt[sel]].astype(np.float64))
    tp, ha, tp1 = (np.cumsum(x, axis=1)[:, :n_cut] for x in (tp, ha, tp1))
    return tp, ha, tp1


def components(e_pd, e_gt, n_pd: int, n_gt: int) -> np.ndarray:
    """Connected component of every node of the bipartite graph (predictions, then GT)."""
    from scipy.sparse import coo_matrix  # (imported here: a second of start-up for `train`)
    from scipy.sparse.csgraph import connected_components

    graph = coo_matrix((np.ones(len(e_pd)), (e_pd, n_pd + e_gt)), shape=(n_pd + n_gt, n_pd + n_gt))
    return connected_components(graph, directed=False)[1]


def matched_intervals(e_pd, e_gt, e_w, kmax, n_pd, n_gt, n_cut):
    """The matching at every cutoff: edge indices `sel` (into `e_*`) and, per matched
    edge, the cutoff indices `lo..hi` over which the Hungarian matching holds it."""
    none = np.zeros(0, np.int64)
    live_idx = np.flatnonzero(kmax[e_pd] >= 0)
    e_pd, e_gt, e_w = e_pd[live_idx], e_gt[live_idx], e_w[live_idx]
    if len(e_pd) == 0:
        return none, none, none
    comp_of = components(e_pd, e_gt, n_pd, n_gt)
    comp = comp_of[e_pd]
    # Number of distinct predictions and GT per component.
    pd_nodes = np.unique(e_pd)
    gt_nodes = np.unique(e_gt)
    n_comp = comp_of.max() + 1
    np_c = np.bincount(comp_of[pd_nodes], minlength=n_comp)
    ng_c = np.bincount(comp_of[n_pd + gt_nodes], minlength=n_comp)
    sel_all, lo_all, hi_all = [none], [none], [none]

    def contribute(sel, lo, hi):
        sel_all.append(sel)
        lo_all.append(np.asarray(lo, np.int64))
        hi_all.append(np.asarray(hi, np.int64))

    # One GT: at each cutoff the best present prediction (weight, then file order) wins.
    # Sorting by (component, -weight, pred) makes prediction q the match for the cutoffs
    # above the running maximum of the presence of the predictions ranked before it.
    star_gt = np.flatnonzero(ng_c[comp] == 1)
    if len(star_gt):
        o = star_gt[np.lexsort((e_pd[star_gt], -e_w[star_gt], comp[star_gt]))]
        km = kmax[e_pd[o]]
        grp = comp[o]
        first = _first_per_group(grp)
        # Exclusive running maximum of km within each group (offsets keep groups apart).
        offset = (np.cumsum(first) - 1) * (n_cut + 2)
        run = np.maximum.accumulate(km + offset) - offset
        prev = np.empty(len(o), np.int64)
        prev[1:] = run[:-1]
        prev[first] = -1
        contribute(o, prev + 1, km)
    # One prediction, several GT: it takes its best GT (weight, then file order) throughout.
    star_pd = np.flatnonzero((np_c[comp] == 1) & (ng_c[comp] > 1))
    if len(star_pd):
        o = star_pd[np.lexsort((e_gt[star_pd], -e_w[star_pd], comp[star_pd]))]
        o = o[_first_per_group(comp[o])]
        contribute(o, np.zeros(len(o), np.int64), kmax[e_pd[o]])
    # Several of each: solve per distinct prediction set above a cutoff.
    general = np.flatnonzero((np_c[comp] > 1) & (ng_c[comp] > 1))
    if len(general):
        o = general[np.argsort(comp[general], kind="stable")]
        bounds = np.flatnonzero(np.r_[True, comp[o][1:] != comp[o][:-1], True])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            contribute(*_solve_component(o[a:b], e_pd, e_gt, e_w, kmax))
    sel, lo, hi = (np.concatenate(x) for x in (sel_all, lo_all, hi_all))
    keep = hi >= lo
    return live_idx[sel[keep]], lo[keep], hi[keep]


def _solve_component(edges, e_pd, e_gt, e_w, kmax):
    """Edges matched in one component, with the cutoff interval over which each holds."""
    pds, li = np.unique(e_pd[edges], return_inverse=True)
    gts, lj = np.unique(e_gt[edges], return_inverse=True)
    npd, ngt = len(pds), len(gts)
    # Lexicographic weights: the integer IoU weight first, then earlier pred / GT on ties.
    scale = npd * ngt * min(npd, ngt) + 1
    tie = li * ngt + lj
    if 1e6 * scale * min(npd, ngt) >= 2**52:
        scale, tie = 1, np.zeros_like(tie)
    w = np.zeros((npd, ngt))
    w[li, lj] = e_w[edges].astype(np.float64) * scale - tie
    edge_of = np.full((npd, ngt), -1, np.int64)
    edge_of[li, lj] = edges
    from scipy.optimize import linear_sum_assignment

    km = kmax[pds]
    levels = np.unique(km[km >= 0])
    sel, lo, hi = [], [], []
    prev = -1
    for v in levels:  # cutoffs prev+1 .. v see the predictions present at v
        rows = np.flatnonzero(km >= v)
        r, c = linear_sum_assignment(w[rows], maximize=True)
        e = edge_of[rows[r], c]
        e = e[e >= 0]
        sel.append(e)
        lo.append(np.full(len(e), prev + 1))
        hi.append(np.full(len(e), v))
        prev = v
    return np.concatenate(sel), np.concatenate(lo), np.concatenate(hi)


@dataclass
class Prepared:
    """The evaluator's inputs after GT preprocessing, with the above-threshold edges."""

    gt: BoxTable  # kept GT (num_points > 0 when dropping, a Waymo type)
    g_type: np.ndarray  # (G,) type index
    diff: np.ndarray  # (G,) difficulty after the unset rule (1 or 2)
    pred: BoxTable  # predictions of a Waymo type
    p_type: np.ndarray  # (P,) type index
    f_gt: np.ndarray  # (G,) frame code
    f_pd: np.ndarray  # (P,) frame code
    kmax: np.ndarray  # (P,) last cutoff index at which each prediction is present
    thr32: np.ndarray  # (4,) IoU threshold per type, float32
    e_pd: np.ndarray  # above-threshold edges: prediction index
    e_gt: np.ndarray  # GT index
    e_w: np.ndarray  # matching weight round(IoU * 1e6)
    e_ha: np.ndarray  # heading accuracy of the pair
    n_cut: int
    n_frames: int
    n_gt_input: int
    n_pred_input: int


def prepare(gt: BoxTable, pred: BoxTable, settings: WaymoSettings) -> Prepared:
    """GT preprocessing of the command-line tool, presence per cutoff and the edges."""
    cut32 = np.asarray(settings.score_cutoffs, np.float32)
    g_type = _type_index(gt.label, settings.type_of_label)
    num_points = gt.num_points if gt.num_points is not None else np.ones(len(gt), np.int64)
    keep = g_type >= 0
    if settings.drop_gt_without_points:
        keep &= num_points > 0
    n_gt_input = len(gt)
    gt = gt.select(keep)
    g_type, num_points = g_type[keep], num_points[keep]
    diff = gt.difficulty if gt.difficulty is not None else np.zeros(len(gt), np.int8)
    diff = np.where(diff == 0, np.where(num_points <= settings.level_2_max_points, 2, 1), diff)
    p_type = _type_index(pred.label, settings.type_of_label)
    n_pred = len(pred)
    pred = pred.select(p_type >= 0)
    p_type = p_type[p_type >= 0]
    f_gt, f_pd, n_frames = _frame_codes(gt, pred)
    kmax = presence(pred.score, cut32)
    thr32 = np.array([settings.iou_thresholds[t] for t in TYPES], np.float32)
    e_pd, e_gt, e_w, e_ha = edges(pred.params, p_type, f_pd, gt.params, g_type, f_gt, thr32)
    return Prepared(
        gt, g_type, diff, pred, p_type, f_gt, f_pd, kmax, thr32, e_pd, e_gt, e_w, e_ha,
        len(cut32), n_frames, n_gt_input, n_pred,
    )  # fmt: skip


def presence(score: np.ndarray, cut32: np.ndarray) -> np.ndarray:
    """Per prediction the last cutoff index at which it is present (-1: never)."""
    return np.searchsorted(cut32, score.astype(np.float32), side="right") - 1


def edges(pd_params, p_type, f_pd, gt_params, g_type, f_gt, thr32):
    """Same-frame, same-type (pred, GT) pairs with IoU >= the type's threshold: indices,
    integer matching weights and heading accuracies. IoU is computed once per pair."""

    def xyr(p):
        return np.c_[p[:, :2], np.hypot(p[:, 3], p[:, 4]) / 2]

    def zr(p):
        return np.c_[p[:, 2], p[:, 5] / 2]

    cp, cg = _candidate_pairs(
        f_gt * 4 + g_type, f_pd * 4 + p_type, xyr(gt_params), xyr(pd_params), zr(gt_params),
        zr(pd_params),
    )  # fmt: skip
    iou32 = _iou(pd_params[cp], gt_params[cg]).astype(np.float32)
    ok = iou32 >= thr32[p_type[cp]]
    e_pd, e_gt, iou32 = cp[ok], cg[ok], iou32[ok]
    e_w = np.floor((iou32 * np.float32(MAX_IOU)).astype(np.float64) + 0.5).astype(np.int64)
    e_ha = heading_accuracy(pd_params[e_pd, 6], gt_params[e_gt, 6])
    return e_pd, e_gt, e_w, e_ha


def family_counts(
    family, n_cut, e_pd, e_gt, e_w, e_ha, kmax, g_type, p_type, gt_l1, bands, matched=None
):
    """Counts of one breakdown family ("OBJECT_TYPE" or "RANGE", which needs `bands` =
    (GT bands, prediction bands)) at both levels: names, TP, FP, FN, sum_ha rows.
    `matched`: OBJECT_TYPE only, the `matched_intervals` of the edges when already known."""
    if family == "OBJECT_TYPE":
        n_shards, gs, ps, emask = 4, g_type, p_type, np.ones(len(e_pd), bool)
    else:
        g_band, p_band = bands
        n_shards, gs, ps = 12, g_type * 3 + g_band, p_type * 3 + p_band
        emask = g_band[e_gt] == p_band[e_pd]
    tp, ha, tp1 = _match_family(
        e_pd[emask], e_gt[emask], e_w[emask], e_ha[emask], kmax, gs, gt_l1, len(kmax),
        len(g_type), n_shards, n_cut, matched,
    )  # fmt: skip
    # Predictions present per shard and cutoff; GT per shard and level.
    present = np.zeros((n_shards, n_cut + 1))
    live = kmax >= 0
    np.add.at(present, (ps[live], kmax[live]), 1)
    present = np.cumsum(present[:, ::-1], axis=1)[:, ::-1][:, :n_cut]
    n_all = np.bincount(gs, minlength=n_shards)[:, None]
    n_l1 = np.bincount(gs[gt_l1], minlength=n_shards)[:, None]
    names, tps, fps, fns, has = [], [], [], [], []
    for s in range(n_shards):
        t, b = (s, None) if family == "OBJECT_TYPE" else divmod(s, 3)
        for level in LEVELS:
            names.append(breakdown_name(family, t, b, level))
            tps.append(tp[s])
            fps.append(present[s] - tp[s])
            has.append(ha[s])
            fns.append((n_l1[s] - tp1[s]) if level == 1 else (n_all[s] - tp[s]))
    return names, tps, fps, fns, has


def evaluate_waymo(gt: BoxTable, pred: BoxTable, settings: WaymoSettings) -> WaymoOutput:
    prep = prepare(gt, pred, settings)
    bands = (_band(prep.gt.params), _band(prep.pred.params))
    gt_l1 = prep.diff <= 1
    rows = [
        family_counts(
            family,
            prep.n_cut,
            prep.e_pd,
            prep.e_gt,
            prep.e_w,
            prep.e_ha,
            prep.kmax,
            prep.g_type,
            prep.p_type,
            gt_l1,
            bands,
        )  # fmt: skip
        for family in ("OBJECT_TYPE", "RANGE")
    ]
    names, tps, fps, fns, has = (sum((list(r[i]) for r in rows), []) for i in range(5))
    counts = Counts(names, np.array(tps), np.array(fps), np.array(fns), np.array(has))
    metrics, per_cutoff = _metrics(counts, settings.recall_delta)
    return WaymoOutput(
        metrics=metrics,
        per_cutoff=per_cutoff,
        score_cutoffs=np.asarray(settings.score_cutoffs, np.float32),
        num_gt=prep.n_gt_input,
        num_gt_after_preprocessing=len(prep.gt),
        num_gt_level_2=int((prep.diff == 2).sum()),
        num_pred=prep.n_pred_input,
        num_frames=prep.n_frames,
    )


def _metrics(counts: Counts, delta: float):
    tp, fp, fn, sha = counts.tp, counts.fp, counts.fn, counts.sum_ha
    with np.errstate(divide="ignore", invalid="ignore"):
        det = tp + fp
        prec = np.where(det > 0, tp / np.where(det > 0, det, 1), 0.0)
        prec_ha = np.where(det > 0, sha / np.where(det > 0, det, 1), 0.0)
        gts = tp + fn
        rec = np.where(gts > 0, tp / np.where(gts > 0, gts, 1), 0.0)
    prec = np.where(rec == 0, 1.0, prec)
    prec_ha = np.where(rec == 0, 1.0, prec_ha)
    metrics, per_cutoff = {}, {}
    for i, name in enumerate(counts.names):
        metrics[name] = {
            "AP": mean_average_precision(prec[i], rec[i], delta),
            "APH": mean_average_precision(prec_ha[i], rec[i], delta),
        }
        per_cutoff[name] = {
            "tp": tp[i].round().astype(np.int64).tolist(),
            "fp": fp[i].round().astype(np.int64).tolist(),
            "fn": fn[i].round().astype(np.int64).tolist(),
            "precision": prec[i].tolist(),
            "recall": rec[i].tolist(),
            "precision_ha": prec_ha[i].tolist(),
        }
    return metrics, per_cutoff
