"""Speed of `aydiv eval --breakdown` (the Waymo error breakdown) next to the plain metric.

Prints one JSON line: seconds of `evaluate_waymo` (32 breakdowns) and of `waymo_breakdown`
(baseline + 13 oracles, OBJECT_TYPE breakdowns) on `--frames` frames of about `--gt` GT
and `--pred` predictions (the scene of bench_metrics, plus unlabelled look-alike boxes with
predictions on some), timed alternately `--repeat` times (medians and their ratio; goal
< 3x). CPU seconds are given too, as they are robust to a loaded machine:

    OMP_NUM_THREADS=1 python benchmarks/bench_breakdown.py --out benchmarks/results/breakdown.jsonl
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np
import torch
from bench_metrics import scene, scene_parser

from aydiv_cli.metrics.breakdown import waymo_breakdown
from aydiv_cli.metrics.waymo import WaymoSettings, evaluate_waymo
from aydiv_cli.predictions import BoxTable


def with_lookalikes(gt: BoxTable, pred: BoxTable, per_frame: int, seed: int = 1):
    """Add `per_frame` unlabelled boxes per frame and a vehicle prediction on half of them."""
    rng = np.random.default_rng(seed)
    frames = np.unique(gt.frame_id.astype(str))
    fid = np.repeat(frames, per_frame).astype(object)
    n = len(fid)
    par = np.c_[rng.uniform(-75, 75, (n, 2)), np.full(n, 1.0), np.tile([3.0, 2.5, 2.0], (n, 1)),
                rng.uniform(-np.pi, np.pi, n)]  # fmt: skip
    look = BoxTable(
        fid, np.full(n, None, object), par, num_points=np.full(n, 50),
        difficulty=np.zeros(n, np.int8), category=np.full(n, "container", object),
    )  # fmt: skip
    hit = rng.random(n) < 0.5
    gt = BoxTable(
        np.r_[gt.frame_id, look.frame_id], np.r_[gt.label, look.label], np.r_[gt.params, par],
        num_points=np.r_[gt.num_points, look.num_points],
        difficulty=np.r_[gt.difficulty, look.difficulty],
        category=np.r_[np.full(len(gt), "object", object), look.category],
    )  # fmt: skip
    pred = BoxTable(
        np.r_[pred.frame_id, fid[hit]], np.r_[pred.label, np.full(hit.sum(), "VEHICLE", object)],
        np.r_[pred.params, par[hit]], score=np.r_[pred.score, rng.uniform(0.3, 0.9, hit.sum())],
    )  # fmt: skip
    return gt, pred


def main() -> None:
    ap = scene_parser(__doc__)
    ap.add_argument("--lookalikes", type=int, default=4, help="unlabelled boxes per frame")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", help="also append the JSON line to this file")
    args = ap.parse_args()
    gt, pred = with_lookalikes(*scene(args.frames, args.gt, args.pred), args.lookalikes)
    settings = WaymoSettings()
    times: dict[str, list[tuple[float, float]]] = {"plain": [], "breakdown": []}
    calls = {
        "plain": lambda: evaluate_waymo(gt, pred, settings),
        "breakdown": lambda: waymo_breakdown(gt, pred, settings),
    }
    results = {}
    for _ in range(args.repeat):  # ABAB: both see the same load
        for name, fn in calls.items():
            t, c = time.perf_counter(), time.process_time()
            results[name] = fn()
            times[name].append((time.perf_counter() - t, time.process_time() - c))
    med = {k: [statistics.median(x[i] for x in v) for i in (0, 1)] for k, v in times.items()}
    plain, bd = results["plain"], results["breakdown"]
    key = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"
    assert bd.baseline[key] == plain.metrics[key]  # the breakdown's baseline is the metric's
    doc = {
        "bench": "breakdown",
        "frames": args.frames,
        "gt_boxes": len(gt),
        "predictions": len(pred),
        "threads": torch.get_num_threads(),
        "repeat": args.repeat,
        "plain_seconds": round(med["plain"][0], 3),
        "breakdown_seconds": round(med["breakdown"][0], 3),
        "ratio": round(med["breakdown"][0] / med["plain"][0], 2),
        "plain_cpu_seconds": round(med["plain"][1], 3),
        "breakdown_cpu_seconds": round(med["breakdown"][1], 3),
        "cpu_ratio": round(med["breakdown"][1] / med["plain"][1], 2),
        "vehicle_l2": {k: round(v, 4) for k, v in bd.baseline[key].items()},
        "vehicle_counts": bd.counts["VEHICLE"],
    }
    line = json.dumps(doc)
    print(line, flush=True)
    if args.out:
        with open(args.out, "a") as f:
            f.write(line + "\n")


if __name__ == "__main__":
    main()
