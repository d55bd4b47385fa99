"""Throughput of the geometry core: rotated IoU (vs shapely), 3D IoU, rotated NMS, projection.

Prints one JSON line per measurement. `python benchmarks/bench_geometry.py [--device cuda]
[--dtype float32|float64] [--quick]`. Times are the best of `--repeat` runs after a warm-up.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from benchkit import best_time

from aydiv_cli import geometry as G


def boxes(rng, n, spread):
    """Car-to-pedestrian sized boxes, centres uniform in a square of half-side `spread` m."""
    b = np.empty((n, 7))
    b[:, :2] = rng.uniform(-spread, spread, (n, 2))
    b[:, 2] = rng.uniform(-1, 1, n)
    b[:, 3:6] = rng.uniform(0.5, 5.0, (n, 3))
    b[:, 6] = rng.uniform(-np.pi, np.pi, n)
    return b


def emit(**kw):
    print(json.dumps(kw), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--dtype", default="float64", choices=["float32", "float64"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="smaller problem sizes")
    args = ap.parse_args()
    dev, dt, rep = args.device, getattr(torch, args.dtype), args.repeat
    common = {"device": dev, "dtype": args.dtype, "threads": torch.get_num_threads()}
    rng = np.random.default_rng(0)
    k = 4 if args.quick else 1

    def T(x):
        return torch.as_tensor(x, dtype=dt, device=dev)

    # Paired kernel on overlapping boxes (every pair needs clipping).
    n = 1_000_000 // k
    a, b = boxes(rng, n, 2.0), boxes(rng, n, 2.0)
    ta, tb = T(a), T(b)
    for name, fn in (("bev_iou_aligned", G.bev_iou_aligned), ("iou3d_aligned", G.iou3d_aligned)):
        s, _ = best_time(lambda fn=fn: fn(ta, tb), dev, rep)
        emit(bench=name, impl="aydiv", scene="overlapping", pairs=n, seconds=s,
             pairs_per_s=n / s, **common)  # fmt: skip

    # shapely (vectorised GEOS, float64, CPU) on the same kind of pairs.
    import shapely

    m = 100_000 // k
    ca = G.bev_corners(torch.from_numpy(a[:m])).numpy()
    cb = G.bev_corners(torch.from_numpy(b[:m])).numpy()

    def shp():
        pa, pb = shapely.polygons(ca), shapely.polygons(cb)
        inter = shapely.area(shapely.intersection(pa, pb))
        return inter / (shapely.area(pa) + shapely.area(pb) - inter)

    s, _ = best_time(shp, "cpu", rep)
    emit(bench="bev_iou_aligned", impl="shapely", scene="overlapping", pairs=m, seconds=s,
         pairs_per_s=m / s, device="cpu", dtype="float64")  # fmt: skip

    # Pairwise: dense (all pairs overlap-candidates) and a 100 m x 100 m scene (eval-like).
    for scene, nb, spread in (("dense", 1000 // k, 2.0), ("scene", 4000 // k, 50.0)):
        pa, pb = T(boxes(rng, nb, spread)), T(boxes(rng, nb, spread))
        for name, fn in (("bev_iou", G.bev_iou), ("iou3d", G.iou3d)):
            s, _ = best_time(lambda fn=fn, pa=pa, pb=pb: fn(pa, pb), dev, rep)
            emit(bench=name, impl="aydiv", scene=scene, n=nb, m=nb, pairs=nb * nb, seconds=s,
                 pairs_per_s=nb * nb / s, **common)  # fmt: skip
        s, _ = best_time(lambda pa=pa, pb=pb: G.nearest_bev_iou(pa, pb), dev, rep)
        emit(bench="nearest_bev_iou", impl="aydiv", scene=scene, n=nb, m=nb, pairs=nb * nb,
             seconds=s, pairs_per_s=nb * nb / s, **common)  # fmt: skip

    # NMS of 4096 proposals: jittered copies of 60 objects (RPN-like), and a sparse scene.
    nn = 4096
    for scene in ("proposals", "scene"):
        bx = boxes(rng, nn, 50.0)
        if scene == "proposals":
            obj = boxes(rng, 60, 50.0)[rng.integers(0, 60, nn)]
            bx[:, :3] = obj[:, :3] + rng.normal(0, 0.3, (nn, 3))
            bx[:, 3:6] = obj[:, 3:6] * rng.uniform(0.9, 1.1, (nn, 3))
            bx[:, 6] = obj[:, 6] + rng.normal(0, 0.1, nn)
        tbx, ts = T(bx), T(rng.uniform(0, 1, nn))
        for thr in (0.7, 0.1):
            s, kept = best_time(
                lambda tbx=tbx, ts=ts, thr=thr: G.rotated_nms(tbx, ts, thr), dev, rep
            )
            emit(bench="rotated_nms", impl="aydiv", scene=scene, boxes=nn, iou_threshold=thr,
                 kept=int(kept.numel()), seconds=s, **common)  # fmt: skip

    # Projection of 200k points into 6 distorted cameras.
    npts, c = 200_000 // k, 6
    pts = T(rng.uniform(-60, 60, (npts, 3)))
    K = T(np.tile([[1000.0, 0, 960], [0, 1000, 640], [0, 0, 1]], (c, 1, 1)))
    dist = T(np.tile([-0.3, 0.1, 1e-3, -5e-4, -0.02], (c, 1)))
    Tm = np.tile(np.eye(4), (c, 1, 1))
    Tm[:, :3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]
    s, _ = best_time(lambda: G.project_points(pts, K, dist, T(Tm), 1920, 1280), dev, rep)
    emit(bench="project_points", impl="aydiv", points=npts, cameras=c, seconds=s,
         points_per_s=npts * c / s, **common)  # fmt: skip


if __name__ == "__main__":
    main()
