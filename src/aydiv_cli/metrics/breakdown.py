"""Where the AP goes: TIDE-style error breakdown of the Waymo metric (Bolya et al., ECCV 2020).

Reading of TIDE chosen here, for 3D boxes and Waymo AP / APH:

- One reference matching classifies every prediction: the Waymo metric's own Hungarian
  matching at its lowest score cutoff (all predictions present), per frame and type
  (`waymo.matched_intervals`). Matched predictions are true positives (TP).
- Each unmatched prediction (FP) gets one error type, in TIDE's order: `loc` (its best
  same-class GT has 0.1 <= IoU < the class threshold), `cls` (IoU >= the threshold of a GT
  of another class), `dupe` (IoU >= threshold with a same-class GT that another prediction
  holds), `bkg` (IoU < 0.1 with every GT), else `both` (TIDE's class-and-location error).
  `bkg` is `bkg_lookalike` when the box has 3D IoU >= 0.1 with a box the metric does not
  score (an unlabelled box of the cache: the synthetic world's distractors, any dataset's
  unmapped categories, or a labelled GT the metric drops for having no points), named by
  that box's category; otherwise `bkg_empty`.
- TP heading errors: `flip` when the heading error is within pi/12 of pi (a box pointing
  backwards), `heading_other` for the other TPs (counted when the error exceeds pi/12).
- `missed`: a GT no TP holds and no `loc` or `cls` error points at (TIDE's missed GT).
- Oracles, each applied alone to the predictions before the metric is recomputed with the
  metric's own edges, matching and AP: `loc` moves the best-scored error per GT onto it
  (centre, size and axis of the GT, the prediction's forward/backward direction kept;
  further ones and ones on GT already held are suppressed as duplicates), `cls` relabels
  it the same way, `dupe` / `both` / `bkg*` remove the errors, `heading` / `flip` /
  `heading_other` give those TPs their GT's heading in the heading accuracy (IoU is kept, so
  heading deltas are APH only: the APH - AP gap), `missed` adds each missed GT as a
  detection at the top score; `all_fp_removed` removes every FP and `all_fn_fixed` adds
  every GT without a TP (the two upper bounds TIDE reports).
- Deltas are oracle minus baseline, per OBJECT_TYPE breakdown (class x LEVEL_1 / LEVEL_2).
  Missed GT are also counted by range band (3D centre distance, the metric's bands) and by
  LiDAR points in the box (from the cache's points when a cache is given, else the GT's
  `num_points`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aydiv_cli.metrics import waymo as W
from aydiv_cli.predictions import BoxTable

BG_IOU = 0.1
FLIP_TOLERANCE = math.pi / 12
FP_ERRORS = ("loc", "cls", "dupe", "bkg_lookalike", "bkg_empty", "both")
ERRORS = ("loc", "flip", "heading_other", "cls", "dupe", "both", "bkg_lookalike", "bkg_empty")
ORACLES = (
    "loc", "heading", "flip", "heading_other", "cls", "dupe", "both", "bkg", "bkg_lookalike",
    "bkg_empty", "missed", "all_fp_removed", "all_fn_fixed",
)  # fmt: skip
POINT_BINS = ("0", "1-5", "6-20", "21-100", ">100")
POINT_EDGES = (1, 6, 21, 101)  # bin = searchsorted(edges, n, "right")


@dataclass
class Breakdown:
    """Baseline AP / APH, oracle deltas, error counts and miss histograms per Waymo type."""

    types: list[str]
    baseline: dict[str, dict[str, float]]  # OBJECT_TYPE breakdown -> {AP, APH}
    deltas: dict[str, dict[str, dict[str, float]]]  # oracle -> breakdown -> {AP, APH}
    counts: dict[str, dict[str, int]]  # type -> error (and tp, missed_LEVEL_n) -> count
    lookalike: dict[str, dict[str, int]]  # type -> category -> bkg_lookalike count
    missed_by_range: dict[str, dict[str, list[int]]]  # type -> LEVEL_n -> per band
    missed_by_points: dict[str, dict[str, list[int]]]  # type -> LEVEL_n -> per point bin
    points_source: str
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        per_type = {}
        for t in self.types:
            levels = {}
            for lv in W.LEVELS:
                key = f"OBJECT_TYPE_TYPE_{t}_LEVEL_{lv}"
                levels[f"LEVEL_{lv}"] = {
                    "baseline": self.baseline[key],
                    "delta": {o: self.deltas[o][key] for o in ORACLES},
                    "missed_by_range": dict(
                        zip(W.RANGE_BANDS, self.missed_by_range[t][f"LEVEL_{lv}"], strict=True)
                    ),
                    "missed_by_points": dict(
                        zip(POINT_BINS, self.missed_by_points[t][f"LEVEL_{lv}"], strict=True)
                    ),
                }
            per_type[t] = {
                **levels,
                "counts": self.counts[t],
                "bkg_lookalike_categories": self.lookalike[t],
            }
        return {
            "metric": "waymo",
            "reference_matching": "the metric's Hungarian matching at the lowest score cutoff",
            "points_source": self.points_source,
            "range_bands": list(W.RANGE_BANDS),
            "point_bins": list(POINT_BINS),
            "types": per_type,
            **self.extra,
        }


# -- classification -----------------------------------------------------------------------


def _pairs_any_type(a_frame, a_params, b_frame, b_params):
    """(a, b) index pairs of the same frame whose boxes may overlap, with their 3D IoU.

    Boxes are keyed by frame and a strip of x as wide as the largest reach (sum of two
    circumradii), so a pair that can touch lies in the same or a neighbouring strip."""

    def xyr(p):
        return np.c_[p[:, :2], np.hypot(p[:, 3], p[:, 4]) / 2]

    def zr(p):
        return np.c_[p[:, 2], p[:, 5] / 2]

    xa, xb = xyr(a_params), xyr(b_params)
    if len(xa) == 0 or len(xb) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    reach = 1.01 * (xa[:, 2].max() + xb[:, 2].max()) + 1e-6
    x0 = min(xa[:, 0].min(), xb[:, 0].min())
    sa, sb = (
        ((xa[:, 0] - x0) // reach).astype(np.int64),
        ((xb[:, 0] - x0) // reach).astype(np.int64),
    )
    strips = int(max(sa.max(), sb.max())) + 3
    ia, ib = [], []
    for d in (-1, 0, 1):
        i, j = W._candidate_pairs(
            b_frame * strips + sb + 1, a_frame * strips + sa + 1 + d, xb, xa, zr(b_params),
            zr(a_params),
        )  # fmt: skip
        ia.append(i)
        ib.append(j)
    ia, ib = np.concatenate(ia), np.concatenate(ib)
    return ia, ib, W._iou(a_params[ia], b_params[ib])


def _best(n: int, rows: np.ndarray, cols: np.ndarray, values: np.ndarray):
    """Per row 0..n-1 the largest value and its column (-1 / -inf where a row has none)."""
    best_v = np.full(n, -np.inf)
    best_c = np.full(n, -1, np.int64)
    if len(rows):
        o = np.lexsort((cols, -values, rows))  # per row: highest value, then first column
        o = o[W._first_per_group(rows[o])]
        best_v[rows[o]], best_c[rows[o]] = values[o], cols[o]
    return best_v, best_c


def _heading_error(h_pd: np.ndarray, h_gt: np.ndarray) -> np.ndarray:
    """Folded absolute heading difference in [0, pi] (the metric's heading accuracy reversed)."""
    return (1.0 - W.heading_accuracy(h_pd, h_gt)) * math.pi


def _unscored_boxes(gt: BoxTable, settings: W.WaymoSettings):
    """Boxes the metric does not score, and a name for each: unlabelled / unmapped boxes by
    category, labelled GT dropped for having no points as `LABEL (0 points)`."""
    g_type = W._type_index(gt.label, settings.type_of_label)
    pts = gt.num_points if gt.num_points is not None else np.ones(len(gt), np.int64)
    unmapped = g_type < 0
    empty = ~unmapped & (pts <= 0) if settings.drop_gt_without_points else np.zeros_like(unmapped)
    cat = gt.category if gt.category is not None else np.full(len(gt), None, object)
    label = np.where(np.equal(gt.label, None), "unlabelled", gt.label.astype(str))
    named = np.where(np.equal(cat, None) | np.equal(cat, ""), label, cat.astype(str))
    names = np.where(unmapped, named, np.char.add(label.astype(str), " (0 points)"))
    keep = unmapped | empty
    return gt.select(keep), names[keep].astype(object)


@dataclass
class _Reference:
    """The reference matching and every prediction's / GT's error type."""

    tp_gt: np.ndarray  # (P,) GT held by each TP, -1 for others
    fp_error: np.ndarray  # (P,) index into FP_ERRORS, -1 for TPs and absent predictions
    target: np.ndarray  # (P,) GT a loc / cls error points at, -1 else
    lookalike: np.ndarray  # (P,) name of the unscored box under a bkg_lookalike, None else
    flip: np.ndarray  # (P,) TP with a flipped heading
    heading_err: np.ndarray  # (P,) heading error of TPs, NaN for others
    missed: np.ndarray  # (G,) GT missed
    held: np.ndarray  # (G,) GT held by a TP
    matched: tuple  # the metric's `matched_intervals` of all edges
    comp: np.ndarray  # (P + G,) component of each prediction, then GT, in the edge graph


def _classify(prep: W.Prepared, unscored: BoxTable, unscored_names) -> _Reference:
    n_pd, n_gt = len(prep.pred), len(prep.gt)
    matched = W.matched_intervals(prep.e_pd, prep.e_gt, prep.e_w, prep.kmax, n_pd, n_gt, prep.n_cut)
    live = prep.kmax[prep.e_pd] >= 0
    comp = W.components(prep.e_pd[live], prep.e_gt[live], n_pd, n_gt)
    sel, lo, _ = matched
    ref = sel[lo == 0]
    tp_gt = np.full(n_pd, -1, np.int64)
    tp_gt[prep.e_pd[ref]] = prep.e_gt[ref]
    held = np.zeros(n_gt, bool)
    held[prep.e_gt[ref]] = True
    is_tp = tp_gt >= 0
    fp = np.flatnonzero((prep.kmax >= 0) & ~is_tp)

    # Frame codes shared by predictions, kept GT and unscored boxes.
    _, codes = np.unique(
        np.concatenate([prep.pred.frame_id, prep.gt.frame_id, unscored.frame_id]).astype(str),
        return_inverse=True,
    )
    f_pd, f_gt, f_un = np.split(codes, [n_pd, n_pd + n_gt])
    ip, ig, iou = _pairs_any_type(f_pd[fp], prep.pred.params[fp], f_gt, prep.gt.params)
    iou32 = iou.astype(np.float32)
    same = prep.g_type[ig] == prep.p_type[fp[ip]]
    thr_gt = prep.thr32[prep.g_type[ig]]
    n_fp = len(fp)
    best_same, arg_same = _best(n_fp, ip[same], ig[same], iou32[same])
    other = ~same & (iou32 >= thr_gt)
    _, arg_other = _best(n_fp, ip[other], ig[other], iou32[other])
    best_any, _ = _best(n_fp, ip, ig, iou32)
    thr_pd = prep.thr32[prep.p_type[fp]]

    err = np.full(n_fp, FP_ERRORS.index("both"), np.int64)
    target = np.full(n_fp, -1, np.int64)
    is_bkg = best_any < BG_IOU
    is_dupe = best_same >= thr_pd
    is_cls = arg_other >= 0
    is_loc = (best_same >= BG_IOU) & ~is_dupe
    for name, mask in (("bkg_empty", is_bkg), ("dupe", is_dupe), ("cls", is_cls)):
        err[mask] = FP_ERRORS.index(name)  # lowest priority first: TIDE's order wins
    target[is_cls] = arg_other[is_cls]
    err[is_loc] = FP_ERRORS.index("loc")
    target[is_loc] = arg_same[is_loc]
    # Background errors on a box the metric does not score.
    bkg = np.flatnonzero(err == FP_ERRORS.index("bkg_empty"))
    lookalike = np.full(n_pd, None, object)
    if len(bkg) and len(unscored):
        ub, uu, uiou = _pairs_any_type(
            f_pd[fp[bkg]], prep.pred.params[fp[bkg]], f_un, unscored.params
        )
        best_u, arg_u = _best(len(bkg), ub, uu, uiou)
        on = best_u >= BG_IOU
        err[bkg[on]] = FP_ERRORS.index("bkg_lookalike")
        lookalike[fp[bkg[on]]] = unscored_names[arg_u[on]]

    fp_error = np.full(n_pd, -1, np.int64)
    fp_error[fp] = err
    tgt = np.full(n_pd, -1, np.int64)
    tgt[fp] = target
    heading_err = np.full(n_pd, np.nan)
    tps = np.flatnonzero(is_tp)
    heading_err[tps] = _heading_error(prep.pred.params[tps, 6], prep.gt.params[tp_gt[tps], 6])
    flip = heading_err >= math.pi - FLIP_TOLERANCE  # NaN compares False
    covered = np.zeros(n_gt, bool)
    covered[tgt[tgt >= 0]] = True
    missed = ~held & ~covered
    return _Reference(
        tp_gt, fp_error, tgt, lookalike, flip, heading_err, missed, held, matched, comp
    )


# -- oracles ------------------------------------------------------------------------------


@dataclass
class _Fix:
    """One oracle's change to the predictions."""

    remove: np.ndarray | None = None  # prediction indices dropped
    change: np.ndarray | None = None  # prediction indices whose box / type change
    params: np.ndarray | None = None  # their new boxes
    p_type: np.ndarray | None = None  # their new types
    add_gt: np.ndarray | None = None  # GT indices added as detections at the top score
    heading_of: np.ndarray | None = None  # prediction indices scored with their GT's heading


def _scores(prep: W.Prepared, settings, fix: _Fix, ref: _Reference, gt_l1, incremental=True):
    """OBJECT_TYPE AP / APH after applying `fix`, with the metric's edges, matching and AP.

    Only the connected components (of the reference edge graph) that hold a prediction the
    fix removes, moves or relabels, or a GT that a moved or added box reaches, are matched
    again; the others keep the reference matching (the matching is per component)."""
    n_pd, n_gt = len(prep.pred), len(prep.gt)
    kmax, p_type = prep.kmax.copy(), prep.p_type.copy()
    keep = np.ones(len(prep.e_pd), bool)
    none = np.zeros(0, np.int64)
    touched, new = [none], []  # predictions whose presence or edges change; their new edges
    if fix.remove is not None:
        kmax[fix.remove] = -1
        touched.append(fix.remove)
    if fix.change is not None and len(fix.change):
        drop = np.zeros(n_pd, bool)
        drop[fix.change] = True
        keep = ~drop[prep.e_pd]
        p_type[fix.change] = fix.p_type
        a, g, w, h = W.edges(
            fix.params, fix.p_type, prep.f_pd[fix.change], prep.gt.params, prep.g_type,
            prep.f_gt, prep.thr32,
        )  # fmt: skip
        new.append((fix.change[a], g, w, h))
        touched.append(fix.change)
    if fix.add_gt is not None and len(fix.add_gt):
        add = fix.add_gt
        a, g, w, h = W.edges(
            prep.gt.params[add], prep.g_type[add], prep.f_gt[add], prep.gt.params, prep.g_type,
            prep.f_gt, prep.thr32,
        )  # fmt: skip
        new.append((n_pd + a, g, w, h))
        kmax = np.r_[kmax, np.full(len(add), prep.n_cut - 1)]
        p_type = np.r_[p_type, prep.g_type[add]]
    base = np.flatnonzero(keep)
    parts = [(prep.e_pd[base], prep.e_gt[base], prep.e_w[base], prep.e_ha[base]), *new]
    e_pd, e_gt, e_w, e_ha = (np.concatenate(x) for x in zip(*parts, strict=True))
    if fix.heading_of is not None and len(fix.heading_of):
        fixed = np.zeros(len(kmax), bool)
        fixed[fix.heading_of] = True
        on = np.flatnonzero(fixed[e_pd])
        heading = prep.gt.params[ref.tp_gt[e_pd[on]], 6]
        e_ha = e_ha.copy()
        e_ha[on] = W.heading_accuracy(heading, prep.gt.params[e_gt[on], 6])
    n_all = len(kmax)
    if not incremental:
        matched = W.matched_intervals(e_pd, e_gt, e_w, kmax, n_all, n_gt, prep.n_cut)
    elif new or len(np.concatenate(touched)):
        reached = np.concatenate([none] + [x[1] for x in new])
        hit = np.unique(np.r_[ref.comp[np.concatenate(touched)], ref.comp[n_pd + reached]])
        again = np.ones(n_all, bool)  # added predictions are always matched again
        again[:n_pd] = np.isin(ref.comp[:n_pd], hit)
        sel, lo, hi = ref.matched
        stay = ~again[prep.e_pd[sel]]
        position = np.full(len(prep.e_pd), -1)
        position[base] = np.arange(len(base))
        sub = np.flatnonzero(again[e_pd])
        s2, lo2, hi2 = W.matched_intervals(
            e_pd[sub], e_gt[sub], e_w[sub], kmax, n_all, n_gt, prep.n_cut
        )
        matched = (np.r_[position[sel[stay]], sub[s2]], np.r_[lo[stay], lo2], np.r_[hi[stay], hi2])
    else:
        matched = ref.matched
    names, tps, fps, fns, has = W.family_counts(
        "OBJECT_TYPE", prep.n_cut, e_pd, e_gt, e_w, e_ha, kmax, prep.g_type, p_type, gt_l1, None,
        matched,
    )  # fmt: skip
    counts = W.Counts(names, np.array(tps), np.array(fps), np.array(fns), np.array(has))
    return W._metrics(counts, settings.recall_delta)[0]


def _first_per_target(idx: np.ndarray, target: np.ndarray, score: np.ndarray):
    """Split errors pointing at GT into the best-scored one per GT and the rest."""
    o = idx[np.lexsort((idx, -score[idx], target[idx]))]
    first = W._first_per_group(target[o])
    return o[first], o[~first]


def _fixes(prep: W.Prepared, ref: _Reference) -> dict[str, _Fix]:
    err = ref.fp_error
    score = prep.pred.score

    def of(*names):
        return np.flatnonzero(np.isin(err, [FP_ERRORS.index(n) for n in names]))

    def retarget(name):
        """The best-scored error per free GT is fixed, the rest suppressed as duplicates."""
        idx = of(name)
        on_held = ref.held[ref.target[idx]]
        fixed, extra = _first_per_target(idx[~on_held], ref.target, score)
        return fixed, np.r_[idx[on_held], extra]

    loc_fix, loc_drop = retarget("loc")
    g = ref.target[loc_fix]
    loc_params = prep.gt.params[g].copy()
    backwards = _heading_error(prep.pred.params[loc_fix, 6], loc_params[:, 6]) > math.pi / 2
    loc_params[backwards, 6] += math.pi
    cls_fix, cls_drop = retarget("cls")
    tps = np.flatnonzero(ref.tp_gt >= 0)
    fps = of(*FP_ERRORS)
    return {
        "loc": _Fix(remove=loc_drop, change=loc_fix, params=loc_params, p_type=prep.g_type[g]),
        "heading": _Fix(heading_of=tps),
        "flip": _Fix(heading_of=tps[ref.flip[tps]]),
        "heading_other": _Fix(heading_of=tps[~ref.flip[tps]]),
        "cls": _Fix(
            remove=cls_drop,
            change=cls_fix,
            params=prep.pred.params[cls_fix],
            p_type=prep.g_type[ref.target[cls_fix]],
        ),
        "dupe": _Fix(remove=of("dupe")),
        "both": _Fix(remove=of("both")),
        "bkg": _Fix(remove=of("bkg_lookalike", "bkg_empty")),
        "bkg_lookalike": _Fix(remove=of("bkg_lookalike")),
        "bkg_empty": _Fix(remove=of("bkg_empty")),
        "missed": _Fix(add_gt=np.flatnonzero(ref.missed)),
        "all_fp_removed": _Fix(remove=fps),
        "all_fn_fixed": _Fix(add_gt=np.flatnonzero(~ref.held)),
    }


# -- the breakdown ------------------------------------------------------------------------


def waymo_breakdown(
    gt: BoxTable,
    pred: BoxTable,
    settings: W.WaymoSettings,
    types: list[str] | None = None,
    count_points: Callable[[BoxTable], np.ndarray] | None = None,
    incremental: bool = True,
) -> Breakdown:
    """The breakdown of `pred` against `gt` under the Waymo metric `settings`.

    `types`: the types reported (default all four). `count_points(boxes)`: LiDAR points in
    each box (e.g. `cache_point_counts`), used for the missed GT; default `gt.num_points`.
    `incremental=False` matches every oracle's predictions from scratch (slower, the same).
    """
    types = list(types or W.TYPES)
    prep = W.prepare(gt, pred, settings)
    unscored, unscored_names = _unscored_boxes(gt, settings)
    ref = _classify(prep, unscored, unscored_names)
    gt_l1 = prep.diff <= 1
    baseline = _scores(prep, settings, _Fix(), ref, gt_l1, incremental)
    deltas = {}
    for name, fix in _fixes(prep, ref).items():
        scored = _scores(prep, settings, fix, ref, gt_l1, incremental)
        deltas[name] = {
            k: {m: scored[k][m] - baseline[k][m] for m in ("AP", "APH")} for k in baseline
        }
    # Counts per type: FP errors by the prediction's type, misses by the GT's.
    missed = np.flatnonzero(ref.missed)
    if count_points is None or len(missed) == 0:
        source = "num_points of the ground truth"
        pts = prep.gt.num_points if prep.gt.num_points is not None else np.zeros(len(prep.gt))
        missed_points = np.asarray(pts, np.int64)[missed]
    else:
        source = "the cache's LiDAR points"
        missed_points = np.asarray(count_points(prep.gt.select(missed)), np.int64)
    m_type, m_l1 = prep.g_type[missed], gt_l1[missed]
    m_band = W._band(prep.gt.params[missed])
    m_bin = np.searchsorted(np.asarray(POINT_EDGES), missed_points, side="right")
    counts, lookalike, by_range, by_points = {}, {}, {}, {}
    heading_other = (ref.heading_err > FLIP_TOLERANCE) & ~ref.flip
    for t in types:
        ti = W.TYPES.index(t)
        mine = prep.p_type == ti
        c = {"tp": int(((ref.tp_gt >= 0) & mine).sum())}
        c["flip"] = int((ref.flip & mine).sum())
        c["heading_other"] = int((heading_other & mine).sum())
        for e in FP_ERRORS:
            c[e] = int(((ref.fp_error == FP_ERRORS.index(e)) & mine).sum())
        c["bkg"] = c["bkg_lookalike"] + c["bkg_empty"]
        here = m_type == ti
        for lv in W.LEVELS:
            sel = here & (m_l1 if lv == 1 else True)
            c[f"missed_LEVEL_{lv}"] = int(sel.sum())
            by_range.setdefault(t, {})[f"LEVEL_{lv}"] = np.bincount(
                m_band[sel], minlength=3
            ).tolist()
            by_points.setdefault(t, {})[f"LEVEL_{lv}"] = np.bincount(
                m_bin[sel], minlength=len(POINT_BINS)
            ).tolist()
        counts[t] = c
        names = ref.lookalike[
            np.flatnonzero(mine & (ref.fp_error == FP_ERRORS.index("bkg_lookalike")))
        ]
        cats, n = np.unique(names.astype(str), return_counts=True)
        order = np.argsort(-n, kind="stable")
        lookalike[t] = {str(cats[i]): int(n[i]) for i in order}
    return Breakdown(types, baseline, deltas, counts, lookalike, by_range, by_points, source)


def breakdown_of(stage, inputs) -> Breakdown:
    """The breakdown of what `evaluate.load_inputs` read, under a configured `waymo` stage;
    points in the missed GT come from the cache's points when the GT comes from a cache."""
    from aydiv_cli.metrics.box_points import cache_point_counts

    cache = inputs.cache
    counter = None if cache is None else (lambda boxes: cache_point_counts(cache, boxes))
    return waymo_breakdown(
        inputs.gt, inputs.predictions, stage.settings(), stage.types(), count_points=counter
    )
