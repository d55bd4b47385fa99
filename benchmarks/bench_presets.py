"""Training step time and peak memory of the av2, kitti and waymo presets' models (full sizes)
on one CPU frame, so that a GPU user can size a run.

One JSON line per measurement, each in its own subprocess (so `ru_maxrss` is that model's
own peak and the thread count is fixed before torch starts): build the preset's detector,
one synthetic frame (the `synth` world's LiDAR and boxes, relabelled to the preset's
classes, with the dataset's camera rig: waymo 5 x 1920x1280, av2 7 x 2048x1550, kitti 1 x
1242x375 noise JPEGs), one warm-up step, then `--repeat` timed steps of forward, backward
and AdamW (fp32: CPU has no autocast here). `--range R` overrides the perception range to
+-R m; `--lidar-only` drops the image branch; `--dense-only` times only the range-dependent
dense part (BEV backbone, RPN head and loss on a random BEV input of the grid's size).

    python benchmarks/bench_presets.py [--preset av2,kitti,waymo] [--range 50,100]
        [--lidar-only] [--dense-only] [--set KEY=VALUE] [--repeat 1] [--threads 1]
        [--mem-limit-gb 16] [--timeout 900]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

RIGS = {"waymo": (5, (1920, 1280)), "av2": (7, (2048, 1550)), "kitti": (1, (1242, 375))}
RELABEL = {
    "waymo": {"VEHICLE": "VEHICLE", "PEDESTRIAN": "PEDESTRIAN", "CYCLIST": "CYCLIST"},
    "av2": {"VEHICLE": "REGULAR_VEHICLE", "PEDESTRIAN": "PEDESTRIAN", "CYCLIST": "BICYCLIST"},
    "kitti": {"VEHICLE": "Car", "PEDESTRIAN": "Pedestrian", "CYCLIST": "Cyclist"},
}
LIDAR_ONLY = ["model.image_backbone.name=none", "model.fusion.name=none",
              "model.roi_fusion.name=none"]  # fmt: skip


def overrides(args) -> list[str]:
    out = list(LIDAR_ONLY) if args.lidar_only else []
    out += args.set
    if args.range:
        from aydiv_cli.preset import loader

        pr = loader.load(args.preset).preset.model.voxel.point_range
        r = float(args.range)
        x0 = 0.0 if args.preset == "kitti" else -r  # KITTI sees only ahead
        out.append(f"model.voxel.point_range=[{x0},{-r},{pr[2]},{r},{r},{pr[5]}]")
    return out


def measure(args) -> dict:
    import numpy as np
    import torch
    from bench_model import waymo_like_frame

    from aydiv_cli.model.batch import SampleBuilder, collate
    from aydiv_cli.model.build import build_detector
    from aydiv_cli.preset import loader

    torch.manual_seed(0)
    loaded = loader.load(args.preset, overrides(args))
    det = build_detector(loaded)
    src = loader.load("synth").preset.source.create("source")
    frame = next(iter(src.frames("train", "00000", limit=1)))
    n, size = RIGS[args.preset]
    frame_cams = waymo_like_frame(frame, size, cameras=n)
    frame_cams.boxes = frame.boxes
    table = RELABEL[args.preset]
    frame_cams.boxes.label = np.array([table.get(x) for x in frame.boxes.label], dtype=object)
    if args.lidar_only:
        frame_cams.cameras = []
    sample = SampleBuilder.for_preset(loaded)(frame_cams)
    batch = collate([sample])
    opt = torch.optim.AdamW(det.parameters(), lr=1e-3)
    det.train()
    vx = loaded.preset.model.voxel
    bev_hw = [round((vx.point_range[i + 3] - vx.point_range[i]) / vx.voxel_size[i] / 8)
              for i in (1, 0)]  # fmt: skip
    bev_in = next(m for m in det.bev.modules() if isinstance(m, torch.nn.Conv2d)).in_channels

    def step():
        if args.dense_only:  # the BEV backbone, RPN head and RPN loss on a random BEV input
            x = torch.randn(1, bev_in, *bev_hw)
            out = det.rpn(det.bev(x))
            losses, _ = det.rpn.loss(out, batch.gt_boxes, batch.gt_labels)
            out = {"total": sum(losses.values())}
        else:
            out = det(batch)
        opt.zero_grad(set_to_none=True)
        out["total"].backward()
        opt.step()
        return float(out["total"])

    t = time.perf_counter()
    loss = step()
    times = [time.perf_counter() - t] if args.repeat == 0 else []  # 0: the warm-up step alone
    for _ in range(args.repeat):
        t = time.perf_counter()
        loss = step()
        times.append(time.perf_counter() - t)
    return {
        "bench": "preset_train_step",
        "preset": args.preset,
        "overrides": args.set,
        "point_range": list(vx.point_range),
        "voxel_size": list(vx.voxel_size),
        "image_branch": not args.lidar_only,
        "part": "bev+rpn (random BEV input)" if args.dense_only else "whole detector",
        "bev_input": [bev_in, *bev_hw],
        "cameras": 0 if batch.cameras is None else int(batch.cameras.valid.sum()),
        "image_input": None if batch.cameras is None else list(batch.cameras.images.shape[-2:]),
        "points": int(batch.points.shape[0]),
        "gt_boxes": int(sum(lb is not None for lb in frame_cams.boxes.label)),
        "params": det.parameter_counts(),
        "device": "cpu",
        "threads": torch.get_num_threads(),
        "batch": 1,
        "dtype": "float32",
        "step_s_best": round(min(times), 2),
        "timed": "first step (warm-up)" if args.repeat == 0 else f"best of {args.repeat}",
        "repeat": args.repeat,
        "loss": round(loss, 4),
        "peak_mem_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "peak_mem_kind": "process_max_rss",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="av2,kitti,waymo")
    ap.add_argument("--range", default="", help="comma list of perception ranges (m)")
    ap.add_argument("--lidar-only", action="store_true")
    ap.add_argument("--dense-only", action="store_true", help="only BEV backbone + RPN + loss")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], help="a preset override (repeatable)")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--mem-limit-gb", type=float, default=16.0)
    ap.add_argument("--timeout", type=int, default=900)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        limit = int(args.mem_limit_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        print(json.dumps(measure(args)))
        return
    env = {**os.environ, "OMP_NUM_THREADS": args.threads, "PYTHONPATH": os.path.dirname(__file__)}
    for preset in args.preset.split(","):
        for r in args.range.split(",") if args.range else [""]:
            cmd = [sys.executable, __file__, "--child", "--preset", preset, "--range", r]
            cmd += ["--repeat", str(args.repeat), "--mem-limit-gb", str(args.mem_limit_gb)]
            cmd += ["--lidar-only"] if args.lidar_only else []
            cmd += ["--dense-only"] if args.dense_only else []
            cmd += [a for o in args.set for a in ("--set", o)]
            try:
                p = subprocess.run(cmd, capture_output=True, text=True, env=env,
                                   timeout=args.timeout)  # fmt: skip
                line = p.stdout.strip().splitlines()[-1] if p.returncode == 0 else None
                err = None if line else (p.stderr.strip().splitlines() or ["?"])[-1]
            except subprocess.TimeoutExpired:
                line, err = None, f"over {args.timeout} s"
            if line:
                print(line, flush=True)
            else:
                doc = {"bench": "preset_train_step", "preset": preset, "range": r or None,
                       "image_branch": not args.lidar_only, "failed": err,
                       "mem_limit_gb": args.mem_limit_gb}  # fmt: skip
                print(json.dumps(doc), flush=True)


if __name__ == "__main__":
    main()
