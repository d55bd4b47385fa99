"""Speed of the metric stages on a Waymo-sized validation set.

Prints one JSON line per measurement: seconds for the Waymo metric (all 32 breakdowns,
101 cutoffs) and the Argoverse 2 metric on `--frames` frames with about `--gt` ground-truth
boxes and `--pred` predictions each. Run it on one core, as the goal (< 60 s) is stated:

    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python benchmarks/bench_metrics.py

The scene: GT boxes (vehicles, pedestrians, cyclists, signs) uniform in a 150 m square
around the ego; predictions are jittered copies of ~85 % of them (10 % duplicated, some
flipped by pi), pedestrian crowds with overlapping boxes, and false positives.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

import numpy as np
import torch

from aydiv_cli.metrics.av2 import Av2Settings, evaluate_av2
from aydiv_cli.metrics.kitti import KittiSettings, evaluate_kitti
from aydiv_cli.metrics.waymo import WaymoSettings, evaluate_waymo
from aydiv_cli.predictions import BoxTable

SIZES = {
    "VEHICLE": (4.5, 2.0, 1.6),
    "PEDESTRIAN": (0.8, 0.8, 1.8),
    "CYCLIST": (1.8, 0.7, 1.7),
    "SIGN": (0.3, 0.6, 0.6),
}
MIX = {"VEHICLE": 0.5, "PEDESTRIAN": 0.3, "CYCLIST": 0.12, "SIGN": 0.08}


def scene(frames: int, n_gt: int, n_pred: int, seed: int = 0) -> tuple[BoxTable, BoxTable]:
    rng = np.random.default_rng(seed)
    labels = np.array(list(MIX))
    g_fid, g_lab, g_par, g_pts = [], [], [], []
    p_fid, p_lab, p_par, p_sc = [], [], [], []
    for f in range(frames):
        fid = f"segment-{f // 200:03d}/{1_000_000 + 100_000 * f}"
        n = rng.poisson(n_gt)
        lab = rng.choice(labels, n, p=list(MIX.values()))
        size = np.array([SIZES[x] for x in lab]) * rng.uniform(0.85, 1.15, (n, 3))
        xy = rng.uniform(-75, 75, (n, 2))
        crowd = lab == "PEDESTRIAN"  # pedestrians walk in groups of overlapping boxes
        xy[crowd] = xy[crowd][rng.integers(0, max(1, crowd.sum() // 3), crowd.sum())]
        xy[crowd] += rng.normal(0, 0.5, (crowd.sum(), 2))
        par = np.c_[xy, size[:, 2] / 2 + rng.normal(0, 0.2, n), size, rng.uniform(-np.pi, np.pi, n)]
        g_fid += [fid] * n
        g_lab.append(lab)
        g_par.append(par)
        g_pts.append(rng.integers(0, 400, n))
        hit = rng.random(n) < 0.85
        dup = hit & (rng.random(n) < 0.10)
        src = np.r_[np.flatnonzero(hit), np.flatnonzero(dup)]
        q = par[src].copy()
        q[:, :3] += rng.normal(0, 0.08, (len(src), 3))
        q[:, 3:6] *= rng.uniform(0.95, 1.05, (len(src), 3))
        q[:, 6] += rng.normal(0, 0.1, len(src)) + np.pi * (rng.random(len(src)) < 0.05)
        n_fp = max(0, n_pred - len(src))
        fl = rng.choice(labels, n_fp, p=list(MIX.values()))
        fp = np.c_[
            rng.uniform(-75, 75, (n_fp, 2)),
            rng.uniform(0, 2, n_fp),
            np.array([SIZES[x] for x in fl]).reshape(-1, 3),
            rng.uniform(-4, 4, n_fp),
        ]
        p_fid += [fid] * (len(src) + n_fp)
        p_lab += [lab[src], fl]
        p_par += [q, fp]
        p_sc += [np.clip(rng.normal(0.7, 0.2, len(src)), 0, 1), rng.uniform(0, 0.6, n_fp)]
    gt = BoxTable(
        np.array(g_fid, object),
        np.concatenate(g_lab).astype(object),
        np.concatenate(g_par),
        num_points=np.concatenate(g_pts),
        difficulty=np.zeros(len(g_fid), np.int8),
    )
    pred = BoxTable(
        np.array(p_fid, object),
        np.concatenate(p_lab).astype(object),
        np.concatenate(p_par),
        score=np.concatenate(p_sc),
    )
    return gt, pred


def scene_parser(doc: str) -> argparse.ArgumentParser:
    """Options of the scene's size (defaults: the Waymo-sized validation set)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--gt", type=int, default=100)
    ap.add_argument("--pred", type=int, default=150)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    return ap


def main() -> None:
    ap = scene_parser(__doc__)
    ap.add_argument("--kitti", action="store_true", help="also time the KITTI metric")
    args = ap.parse_args()
    gt, pred = scene(args.frames, args.gt, args.pred)
    common = {
        "frames": args.frames,
        "gt_boxes": len(gt),
        "predictions": len(pred),
        "threads": torch.get_num_threads(),
    }

    def emit(metric: str, t0: tuple[float, float], **extra) -> None:
        """Wall seconds and CPU seconds of this process since `t0` (CPU: robust to load)."""
        wall, cpu = time.perf_counter() - t0[0], time.process_time() - t0[1]
        doc = {"metric": metric, "seconds": round(wall, 3), "cpu_seconds": round(cpu, 3)}
        print(json.dumps({**doc, **common, **extra}), flush=True)

    def now() -> tuple[float, float]:
        return time.perf_counter(), time.process_time()

    t = now()
    out = evaluate_waymo(gt, pred, WaymoSettings())
    aph = out.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["APH"]
    emit("waymo", t, vehicle_l2_aph=round(aph, 4))

    av2_gt = BoxTable(gt.frame_id, gt.label, gt.params, num_points=gt.num_points)
    t = now()
    res = evaluate_av2(av2_gt, pred, Av2Settings(categories=tuple(MIX)))
    emit("av2", t, average_cds=round(res.metrics["AVERAGE_METRICS"]["CDS"], 4))

    if args.kitti:  # not a stated goal: KITTI val has ~3.8k frames of ~10 objects
        rng = np.random.default_rng(1)
        kitti_gt = replace(
            av2_gt,
            bbox2d=np.c_[np.zeros((len(gt), 3)), rng.uniform(15, 150, len(gt))],
            truncation=rng.choice([0.0, 0.2, 0.4], len(gt)),
            occlusion=rng.integers(0, 3, len(gt)),
        )
        kitti_pred = replace(
            pred, bbox2d=np.c_[np.zeros((len(pred), 3)), rng.uniform(15, 150, len(pred))]
        )
        classes = {"VEHICLE": "Car", "PEDESTRIAN": "Pedestrian", "CYCLIST": "Cyclist"}
        t = now()
        kres = evaluate_kitti(kitti_gt, kitti_pred, KittiSettings(class_of_label=classes))
        emit(
            "kitti",
            t,
            car_3d_moderate_r40=round(kres.metrics["Car_3d"]["moderate_R40"], 2),
        )


if __name__ == "__main__":
    main()
