"""KITTI 3D object detection AP (R40 and R11), as OpenPCDet's `kitti_object_eval_python`.

METRICS.md §3. Per class (Car, Pedestrian, Cyclist), difficulty and metric (3D, BEV):

- Difficulty (`clean_data`, cumulative): a GT of the class is *ignored* at a level if its
  occlusion or truncation exceeds the level's maximum (0 / 1 / 2 and 0.15 / 0.30 / 0.50) or
  its 2D box height is `<=` the minimum (40 / 25 / 25 px); GT of the neighbouring class (Van
  for Car, Person_sitting for Pedestrian) are ignored too. Ignored GT are not FNs, and a
  detection matched to one is neither TP nor FP. Other GT play no part.
- A detection whose 2D box height is `<` the minimum is ignored, *whatever its class* (so
  an ignored detection of another class can still absorb a GT, as in the original code);
  otherwise detections of other classes play no part.
- Matching is greedy and GT-driven with `overlap > min_overlap` (strict; 3D / BEV IoU 0.7
  for Car, 0.5 for Pedestrian and Cyclist). A first pass, each GT taking the unassigned
  candidate with the highest score, collects the TP scores; `get_thresholds` turns them into
  up to 41 score thresholds at recall steps of 1/40. At each threshold each GT takes the
  unassigned non-ignored detection with the highest overlap (first in file order on ties),
  else the first ignored one; FP are the unassigned non-ignored detections above it.
- precision[i] = max(precision[i:]) over the 41 slots (slots past the last threshold stay 0);
  R40 = sum(p[1:41]) / 40 * 100, R11 = sum(p[0:41:4]) / 11 * 100.

Keys follow OpenPCDet: `Car_3d/moderate_R40` (R40) and `Car_3d/moderate` (R11), values in
percent. Differences from OpenPCDet, by construction: IoUs are the exact rotated IoUs in the
ego frame in float64 (OpenPCDet: float32 numba kernels in the rectified camera frame); a
detection's 2D box is its 3D box projected into the frame's camera and clipped to the image
(`boxes3d_kitti_camera_to_imageboxes`), corners behind the camera left out. The bbox / AOS
metrics are not computed (the cache drops DontCare regions, which they need).

Vectorised over frames and thresholds; the greedy assignment loops over the GT rank within
a frame (a few dozen steps at most).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from aydiv_cli.geometry import bev_iou_aligned, box_corners, iou3d_aligned
from aydiv_cli.geometry.camera import distort
from aydiv_cli.predictions import BoxTable

KITTI_CLASSES = ("Car", "Pedestrian", "Cyclist")
DIFFICULTIES = ("easy", "moderate", "hard")
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
N_SAMPLE_PTS = 41
FRAME_CHUNK = 512


@dataclass
class KittiSettings:
    class_of_label: dict[str, str] = field(default_factory=lambda: {c: c for c in KITTI_CLASSES})
    neighbours: dict[str, list[str]] = field(
        default_factory=lambda: {"Car": ["Van"], "Pedestrian": ["Person_sitting"]}
    )
    min_overlap_3d: dict[str, float] = field(
        default_factory=lambda: {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
    )
    min_overlap_bev: dict[str, float] = field(
        default_factory=lambda: {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}
    )


@dataclass
class KittiOutput:
    classes: tuple[str, ...]
    metrics: dict[str, dict[str, float]]  # "Car_3d" -> {"moderate_R40": ..., "moderate": ...}
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]  # "Car_3d" -> level -> (r, p)
    # (recall, precision) at the score thresholds actually used, after the envelope
    counts: dict[str, dict[str, int]]


# -- 2D boxes ----------------------------------------------------------------------------


def project_bbox2d(params, K, dist, T_cam_from_ego, width, height, min_depth=0.1):
    """Image boxes (N, 4) (left, top, right, bottom) of 3D boxes, clipped to the image.

    Per box its camera: K (N, 3, 3), dist (N, 5), T (N, 4, 4), width / height (N,). The 8
    corners in front of the camera are projected (OpenCV model); a box with no corner in
    front gets a zero-size box at the image origin.
    """
    p = torch.as_tensor(np.asarray(params, np.float64))
    if len(p) == 0:
        return np.zeros((0, 4))
    corners = box_corners(p)  # (N, 8, 3)
    T = torch.as_tensor(np.asarray(T_cam_from_ego, np.float64))
    cam = corners @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
    z = cam[..., 2]
    front = z > min_depth
    zs = torch.where(front, z, torch.ones_like(z))
    xd, yd = distort(cam[..., 0] / zs, cam[..., 1] / zs, torch.as_tensor(np.asarray(dist)))
    Kt = torch.as_tensor(np.asarray(K, np.float64))
    u = Kt[:, 0, 0, None] * xd + Kt[:, 0, 1, None] * yd + Kt[:, 0, 2, None]
    v = Kt[:, 1, 1, None] * yd + Kt[:, 1, 2, None]
    inf = torch.full_like(u, float("inf"))
    left = torch.where(front, u, inf).amin(1)
    top = torch.where(front, v, inf).amin(1)
    right = torch.where(front, u, -inf).amax(1)
    bottom = torch.where(front, v, -inf).amax(1)
    box = torch.stack([left, top, right, bottom], 1).numpy()
    w1 = np.asarray(width, np.float64) - 1
    h1 = np.asarray(height, np.float64) - 1
    box[:, 0] = np.clip(box[:, 0], 0, w1)
    box[:, 2] = np.clip(box[:, 2], 0, w1)
    box[:, 1] = np.clip(box[:, 1], 0, h1)
    box[:, 3] = np.clip(box[:, 3], 0, h1)
    none = ~front.any(1).numpy()
    box[none] = 0.0
    return box


# -- the evaluation --------------------------------------------------------------------


def get_thresholds(scores: np.ndarray, num_gt: int, num_sample_pts: int = N_SAMPLE_PTS):
    """OpenPCDet's `get_thresholds`: TP scores at recall steps of 1 / (num_sample_pts - 1)."""
    scores = np.sort(np.asarray(scores, np.float64))[::-1]
    current_recall = 0.0
    thresholds = []
    n = len(scores)
    for i, score in enumerate(scores):
        l_recall = (i + 1) / num_gt
        r_recall = (i + 2) / num_gt if i < n - 1 else l_recall
        if (r_recall - current_recall) < (current_recall - l_recall) and i < n - 1:
            continue
        thresholds.append(score)
        current_recall += 1 / (num_sample_pts - 1.0)
    return np.array(thresholds)


def _pad_index(frame: np.ndarray, n_frames: int):
    """Per element its rank within its frame (elements in file order) and the max count."""
    order = np.argsort(frame, kind="stable")
    counts = np.bincount(frame, minlength=n_frames)
    starts = np.cumsum(counts) - counts
    rank = np.empty(len(frame), np.int64)
    rank[order] = np.arange(len(frame)) - np.repeat(starts, counts)
    return rank, int(counts.max()) if len(frame) else 0


@dataclass
class _Problem:
    """Padded per-frame arrays of one (class, difficulty, metric)."""

    overlap: np.ndarray  # (F, G, D) float, -1 where no pair
    gt_real: np.ndarray  # (F, G) bool
    gt_ign: np.ndarray  # (F, G) bool: ignored GT (ignored_gt == 1)
    dt_real: np.ndarray  # (F, D)
    dt_ign: np.ndarray  # (F, D) bool: ignored detection (ignored_det == 1)
    score: np.ndarray  # (F, D)
    num_valid_gt: int


def _assign(pb: _Problem, min_overlap: float, thresholds: np.ndarray | None):
    """The greedy GT-driven assignment of `compute_statistics_jit`, for all frames at once.

    thresholds None: the first pass (highest score wins; returns TP scores). Otherwise per
    threshold (T,): tp, fp, fn counts.
    """
    F, G, D = pb.overlap.shape
    T = 1 if thresholds is None else len(thresholds)
    if D == 0:  # no detection of the class in these frames (argmax needs one)
        if thresholds is None:
            return np.zeros(0)
        valid = int((pb.gt_real & ~pb.gt_ign).sum())
        return np.zeros(T, np.int64), np.zeros(T, np.int64), np.full(T, valid, np.int64)
    ok = pb.overlap > min_overlap  # (F, G, D)
    assigned = np.zeros((T, F, D), bool)
    if thresholds is None:
        present = np.broadcast_to(pb.dt_real, (T, F, D))
    else:
        present = pb.dt_real[None] & (pb.score[None] >= thresholds[:, None, None])
    tp = np.zeros(T, np.int64)
    fn = np.zeros(T, np.int64)
    tp_scores = []
    fi = np.arange(F)[None, :]
    for g in range(G):
        cand = ok[None, :, g, :] & present & ~assigned & pb.gt_real[None, :, g, None]
        if thresholds is None:
            pick = np.where(cand, pb.score[None], -np.inf).argmax(-1)
            has = cand.any(-1)
            is_tp = has & ~pb.gt_ign[None, :, g] & ~pb.dt_ign[fi, pick]
            tp_scores.append(pb.score[fi, pick][is_tp])
        else:
            cand0 = cand & ~pb.dt_ign[None]
            cand1 = cand & pb.dt_ign[None]
            has0, has1 = cand0.any(-1), cand1.any(-1)
            pick0 = np.where(cand0, pb.overlap[None, :, g, :], -np.inf).argmax(-1)
            pick = np.where(has0, pick0, cand1.argmax(-1))
            has = has0 | has1
            valid_gt = pb.gt_real[None, :, g] & ~pb.gt_ign[None, :, g]
            is_tp = has0 & valid_gt
            fn += (~has & valid_gt).sum(-1)
        tp += is_tp.sum(-1)
        t_idx, f_idx = np.nonzero(has)
        assigned[t_idx, f_idx, pick[t_idx, f_idx]] = True
    if thresholds is None:
        return np.concatenate(tp_scores) if tp_scores else np.zeros(0)
    fp = (present & ~pb.dt_ign[None] & ~assigned).sum((1, 2))
    return tp, fp, fn


def _precision_curve(pb_chunks, min_overlap: float, num_valid_gt: int):
    """41-slot precision and recall of one (class, difficulty, metric), OpenPCDet style."""
    scores = [_assign(pb, min_overlap, None) for pb in pb_chunks]
    scores = np.concatenate(scores) if scores else np.zeros(0)
    precision = np.zeros(N_SAMPLE_PTS)
    recall = np.zeros(N_SAMPLE_PTS)
    if num_valid_gt == 0 or len(scores) == 0:
        return precision, recall, 0
    thresholds = get_thresholds(scores, num_valid_gt)
    tp = np.zeros(len(thresholds), np.int64)
    fp = np.zeros_like(tp)
    fn = np.zeros_like(tp)
    for pb in pb_chunks:
        a, b, c = _assign(pb, min_overlap, thresholds)
        tp, fp, fn = tp + a, fp + b, fn + c
    n = len(thresholds)
    with np.errstate(divide="ignore", invalid="ignore"):
        recall[:n] = np.nan_to_num(tp / (tp + fn))
        precision[:n] = np.nan_to_num(tp / (tp + fp))
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    recall = np.maximum.accumulate(recall[::-1])[::-1]
    return precision, recall, n


def ap_r40(precision: np.ndarray) -> float:
    return float(precision[1:].sum() / 40 * 100)


def ap_r11(precision: np.ndarray) -> float:
    return float(precision[0::4].sum() / 11 * 100)


def evaluate_kitti(gt: BoxTable, dt: BoxTable, settings: KittiSettings) -> KittiOutput:
    """KITTI AP; `gt.bbox2d` / `dt.bbox2d` must hold the 2D boxes (NaN height: not ignored)."""
    classes = tuple(c for c in KITTI_CLASSES if c in set(settings.class_of_label.values()))
    cls_code = {c: i for i, c in enumerate(KITTI_CLASSES)}

    def kitti_class(labels):
        return np.array(
            [cls_code.get(settings.class_of_label.get(x, ""), -1) for x in labels], np.int64
        )

    g_cls, d_cls = kitti_class(gt.label), kitti_class(dt.label)
    g_cat = gt.category if gt.category is not None else gt.label
    g_name = np.array(
        [
            (c if c is not None else (lb or "")).lower()
            for c, lb in zip(g_cat, gt.label, strict=True)
        ],
        dtype=object,
    )
    neighbour_of = np.full(len(gt), -1, np.int64)
    for c, names in settings.neighbours.items():
        if c in cls_code:
            lower = {n.lower() for n in names}
            neighbour_of[(g_cls < 0) & np.isin(g_name, list(lower))] = cls_code[c]
    relevant = (g_cls >= 0) | (neighbour_of >= 0)
    gt = gt.select(relevant)
    g_cls, neighbour_of = g_cls[relevant], neighbour_of[relevant]
    n_gt = len(gt)
    g_bbox = gt.bbox2d if gt.bbox2d is not None else np.full((n_gt, 4), np.nan)
    g_h = g_bbox[:, 3] - g_bbox[:, 1]
    g_occ = gt.occlusion if gt.occlusion is not None else np.full(n_gt, -1, np.int8)
    g_trunc = gt.truncation if gt.truncation is not None else np.full(n_gt, np.nan, np.float32)
    if dt.bbox2d is None and len(dt):
        raise ValueError("KITTI evaluation needs the detections' 2D boxes")
    d_h = np.abs(dt.bbox2d[:, 3] - dt.bbox2d[:, 1]) if len(dt) else np.zeros(0)

    both = np.concatenate([gt.frame_id, dt.frame_id]).astype(str)
    _, codes = np.unique(both, return_inverse=True)
    f_gt, f_dt = codes[:n_gt], codes[n_gt:]
    n_frames = int(codes.max()) + 1 if len(codes) else 0

    # IoUs of every relevant GT with every detection of the same frame, once.
    pd_idx, gt_idx = _frame_pairs(f_gt, f_dt, gt.params, dt.params)
    ious = {}
    if len(pd_idx):
        a = torch.from_numpy(dt.params[pd_idx])
        b = torch.from_numpy(gt.params[gt_idx])
        ious = {"3d": iou3d_aligned(a, b).numpy(), "bev": bev_iou_aligned(a, b).numpy()}
    else:
        ious = {"3d": np.zeros(0), "bev": np.zeros(0)}

    metrics: dict[str, dict[str, float]] = {}
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    counts: dict[str, dict[str, int]] = {}
    for c in classes:
        k = cls_code[c]
        for metric, overlaps in (
            ("3d", settings.min_overlap_3d),
            ("bev", settings.min_overlap_bev),
        ):
            key = f"{c}_{metric}"
            metrics[key], curves[key] = {}, {}
            for lv, level in enumerate(DIFFICULTIES):
                ignore = (
                    (g_occ > MAX_OCCLUSION[lv])
                    | (g_trunc > MAX_TRUNCATION[lv])
                    | (g_h <= MIN_HEIGHT[lv])
                )
                g_in = (g_cls == k) | (neighbour_of == k)
                g_ign = (neighbour_of == k) | ((g_cls == k) & ignore)
                d_ign = d_h < MIN_HEIGHT[lv]
                d_in = d_ign | (d_cls == k)
                num_valid = int((g_in & ~g_ign).sum())
                chunks = _problems(
                    g_in,
                    g_ign,
                    d_in,
                    d_ign,
                    f_gt,
                    f_dt,
                    dt.score,
                    pd_idx,
                    gt_idx,
                    ious[metric],
                    n_frames,
                )
                prec, rec, n_thr = _precision_curve(chunks, overlaps[c], num_valid)
                metrics[key][f"{level}_R40"] = ap_r40(prec)
                metrics[key][level] = ap_r11(prec)
                curves[key][level] = (rec[:n_thr], prec[:n_thr])
                counts[f"{key}/{level}"] = {"num_valid_gt": num_valid, "num_thresholds": n_thr}
    return KittiOutput(classes, metrics, curves, counts)


def _frame_pairs(f_gt, f_dt, g_params, d_params):
    """(det, gt) pairs of the same frame whose BEV circumscribed circles meet."""
    order = np.argsort(f_gt, kind="stable")
    sf = f_gt[order]
    start = np.searchsorted(sf, f_dt, side="left")
    count = np.searchsorted(sf, f_dt, side="right") - start
    if count.sum() == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    p = np.repeat(np.arange(len(f_dt)), count)
    offs = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    g = order[np.repeat(start, count) + offs]
    rg = np.hypot(g_params[g, 3], g_params[g, 4]) / 2
    rp = np.hypot(d_params[p, 3], d_params[p, 4]) / 2
    d2 = ((g_params[g, :2] - d_params[p, :2]) ** 2).sum(1)
    ok = d2 <= ((rg + rp) * 1.001) ** 2
    return p[ok], g[ok]


def _problems(g_in, g_ign, d_in, d_ign, f_gt, f_dt, score, pd_idx, gt_idx, iou, n_frames):
    """Padded `_Problem`s over chunks of frames for one (class, difficulty, metric)."""
    gi, di = np.flatnonzero(g_in), np.flatnonzero(d_in)
    g_rank, G = _pad_index(f_gt[gi], n_frames)
    d_rank, D = _pad_index(f_dt[di], n_frames)
    g_slot = np.full(len(g_in), -1, np.int64)
    g_slot[gi] = g_rank
    d_slot = np.full(len(d_in), -1, np.int64)
    d_slot[di] = d_rank
    num_valid = int((g_in & ~g_ign).sum())
    out = []
    for f0 in range(0, max(n_frames, 1), FRAME_CHUNK):
        f1 = min(n_frames, f0 + FRAME_CHUNK)
        nf = f1 - f0
        overlap = np.full((nf, G, D), -1.0)
        gt_real = np.zeros((nf, G), bool)
        gt_ign = np.zeros((nf, G), bool)
        dt_real = np.zeros((nf, D), bool)
        dt_ign = np.zeros((nf, D), bool)
        sc = np.zeros((nf, D))
        gs = gi[(f_gt[gi] >= f0) & (f_gt[gi] < f1)]
        ds = di[(f_dt[di] >= f0) & (f_dt[di] < f1)]
        gt_real[f_gt[gs] - f0, g_slot[gs]] = True
        gt_ign[f_gt[gs] - f0, g_slot[gs]] = g_ign[gs]
        dt_real[f_dt[ds] - f0, d_slot[ds]] = True
        dt_ign[f_dt[ds] - f0, d_slot[ds]] = d_ign[ds]
        sc[f_dt[ds] - f0, d_slot[ds]] = score[ds]
        sel = (g_slot[gt_idx] >= 0) & (d_slot[pd_idx] >= 0)
        fr = f_dt[pd_idx]
        sel &= (fr >= f0) & (fr < f1)
        overlap[fr[sel] - f0, g_slot[gt_idx[sel]], d_slot[pd_idx[sel]]] = iou[sel]
        out.append(_Problem(overlap, gt_real, gt_ign, dt_real, dt_ign, sc, num_valid))
    return out
