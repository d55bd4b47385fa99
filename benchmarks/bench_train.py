"""Learning benchmark: train on the CPU for a fixed budget, evaluate on val (JSON lines).

    python benchmarks/bench_train.py --budget-min 15            # synth, full model + LiDAR only
    python benchmarks/bench_train.py --budget-min 2 --set dataset.name=synth-small \\
        --set source.config.frames.train=40 --set source.config.frames.val=20   # a quick look

For each variant (`full`: the preset's AYDIV model; `lidar`: image backbone, SFFA and
roi_fusion off, everything else equal) it

1. times a few training steps (`--probe-steps`, after one warm-up step) to size the one-cycle
   schedule: `train.epochs` = the nearest whole number of epochs to the budget (benchkit.py),
2. trains with `aydiv train`'s engine under `--max-minutes budget` (validation off; data
   loaded in the training process unless `--workers`), `--threads` torch threads (1: one core),
3. predicts the val split and scores it with the preset's metric,

and prints one JSON line per variant: mAPH L2, APH L1 / L2 per class, APH L2 per class and
range band, epochs / steps done, training frames/s (reading and augmentation included) and
inference frames/s. A `compare` line gives full minus LiDAR-only APH L2 per class and band,
and the goals (vehicle APH L1 >= 0.7; full ahead of LiDAR-only at 50 m and beyond). The
`waymo-size` line times one training step and one inference of a single Waymo-sized frame
(the waymo preset's model; synth LiDAR, five 1920x1280 noise cameras) unless --skip-waymo.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from benchkit import VARIANTS, fit_epochs  # noqa: E402

CLASSES = ("VEHICLE", "PEDESTRIAN", "CYCLIST")
BANDS = ("[0, 30)", "[30, 50)", "[50, +inf)")


def emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


def _train(loaded, out: Path, cache: Path, workers: int, **kw):
    from aydiv_cli.console import Output
    from aydiv_cli.train.engine import TrainOptions, train

    opts = TrainOptions(out=out, cache_dir=cache, workers=workers, json_mode=True, **kw)
    return train(loaded, opts, Output(json_mode=True))


def run_variant(args, name: str) -> dict:
    from aydiv_cli import evaluate as M
    from aydiv_cli.console import Output
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.model import checkpoints as C
    from aydiv_cli.model.batch import SampleBuilder
    from aydiv_cli.model.build import build_detector
    from aydiv_cli.predict import predict_cache
    from aydiv_cli.preset import loader

    base = [*VARIANTS[name], *args.set, "train.val.every=0"]
    out = Path(args.out) / name
    shutil.rmtree(out, ignore_errors=True)
    probe = _train(
        loader.load(args.preset, base), out / "probe", args.cache_dir, args.workers, max_steps=1
    )  # fmt: skip  (warm-up: caches, GT database, first step)
    t0 = time.perf_counter()
    probe = _train(loader.load(args.preset, base), out / "probe", args.cache_dir, args.workers,
                   resume=True, max_steps=1 + args.probe_steps)  # fmt: skip
    s_step = (time.perf_counter() - t0) / args.probe_steps
    epochs = fit_epochs(args.budget_min, s_step, probe.steps_per_epoch)
    loaded = loader.load(args.preset, [*base, f"train.epochs={epochs}"])
    s = _train(loaded, out / "run", args.cache_dir, args.workers, max_minutes=args.budget_min)

    p = loaded.preset
    model = build_detector(loaded)
    C.load_model_state(model, C.read(out / "run/checkpoints/last.pt"), "last.pt", p, p.model)
    split = M.resolve_split(loaded, "val")
    cache = ensure_split(loaded, Path(args.cache_dir), split, Output(json_mode=True))
    builder = SampleBuilder.for_split(loaded, Path(args.cache_dir), split)  # the preset's depth
    res = predict_cache(model, cache, builder, list(p.dataset.classes),
                        torch.device("cpu"), p.infer.batch_size, args.workers)  # fmt: skip
    result = M.evaluate_cache(loaded, cache, res.table)
    m = result.metrics

    def aph(key):
        v = m.get(key, {}).get("APH")
        return None if v is None or (isinstance(v, float) and math.isnan(v)) else round(v, 4)

    rec = {
        "bench": "train",
        "variant": name,
        "preset": p.name,
        "budget_min": args.budget_min,
        "threads": args.threads,
        "probe_s_per_step": round(s_step, 3),
        "epochs_planned": epochs,
        "epochs_done": s.epoch,
        "steps_done": s.global_step,
        "stopped": s.stopped,
        "train_seconds": round(s.seconds, 1),
        "train_frames_per_s": round(s.frames_per_s, 3),
        "val_frames": res.frames,
        "infer_frames_per_s": round(res.frames_per_s, 3),
        "infer_model_frames_per_s": round(res.model_frames_per_s, 3),
        "mAPH_L2": round(result.summary.get("mAPH_L2", float("nan")), 4),
        "mAPH_L1": round(result.summary.get("mAPH_L1", float("nan")), 4),
        "APH": {
            c: {f"L{lv}": aph(f"OBJECT_TYPE_TYPE_{c}_LEVEL_{lv}") for lv in (1, 2)} for c in CLASSES
        },
        "APH_L2_range": {
            c: {b: aph(f"RANGE_TYPE_{c}_{b}_LEVEL_2") for b in BANDS} for c in CLASSES
        },
        "predictions": len(res.table),
    }
    rec["goal_vehicle_APH_L1_0.7"] = bool((rec["APH"]["VEHICLE"]["L1"] or 0) >= 0.7)
    return rec


def compare(full: dict, lidar: dict) -> dict:
    diff = {}
    for c in CLASSES:
        diff[c] = {}
        for b in BANDS:
            a, b_ = full["APH_L2_range"][c][b], lidar["APH_L2_range"][c][b]
            diff[c][b] = None if a is None or b_ is None else round(a - b_, 4)
    far = [v for c in CLASSES if (v := diff[c]["[50, +inf)"]) is not None]
    return {
        "bench": "train-compare",
        "full_minus_lidar_APH_L2_range": diff,
        "full_minus_lidar_mAPH_L2": round(full["mAPH_L2"] - lidar["mAPH_L2"], 4),
        "goal_full_ahead_at_50m": bool(far) and all(v > 0 for v in far),
        "goal_vehicle_APH_L1_0.7": full["goal_vehicle_APH_L1_0.7"],
    }


def waymo_size(args) -> dict:
    """One training step and one inference of a Waymo-sized frame (waymo preset's model)."""
    from bench_model import waymo_like_frame

    from aydiv_cli.data.augment import world_transform
    from aydiv_cli.data.config import WorldAugConfig
    from aydiv_cli.model.batch import SampleBuilder, collate
    from aydiv_cli.model.build import build_detector
    from aydiv_cli.preset import loader

    raw = loader.load_raw("waymo")
    raw["source"] = {"name": "synth"}  # the waymo source stage is not needed to build the model
    loaded = loader.load_resolved(loader.validate(raw).model_dump(mode="json"), "waymo")
    synth = loader.load("synth")
    src = synth.preset.source.create("source")
    frame = waymo_like_frame(next(iter(src.frames("val", "00000", limit=1))))
    torch.manual_seed(0)
    det = build_detector(loaded)
    builder = SampleBuilder.for_preset(loaded)
    t = time.perf_counter()
    sample = builder(frame)
    prep = time.perf_counter() - t
    opt = torch.optim.AdamW(det.parameters(), lr=1e-3)
    det.train()
    import numpy as np

    sample = sample.augmented(world_transform(WorldAugConfig(), np.random.default_rng(0)))
    batch = collate([sample])
    t = time.perf_counter()
    out = det(batch)
    out["total"].backward()
    opt.step()
    train_s = time.perf_counter() - t
    det.eval()
    batch = collate([builder(frame)])
    t = time.perf_counter()
    det.predict(batch)
    infer_s = time.perf_counter() - t
    return {
        "bench": "waymo-size",
        "threads": args.threads,
        "points": int(len(frame.points)),
        "cameras": len(frame.cameras),
        "image_input": list(loaded.preset.model.image.size),
        "prepare_s": round(prep, 3),
        "train_step_s": round(train_s, 3),
        "train_frames_per_s": round(1.0 / train_s, 4),
        "infer_s": round(infer_s, 3),
        "infer_frames_per_s": round(1.0 / infer_s, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="synth")
    ap.add_argument("--budget-min", type=float, default=15.0, help="training minutes per variant")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: one core)")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    ap.add_argument("--probe-steps", type=int, default=3)
    ap.add_argument("--variants", default="full,lidar")
    ap.add_argument("--cache-dir", default="aydiv-data/cache")
    ap.add_argument("--out", default="runs/bench-train")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--skip-waymo", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    done = {}
    for name in args.variants.split(","):
        done[name] = run_variant(args, name)
        emit(done[name])
    if "full" in done and "lidar" in done:
        emit(compare(done["full"], done["lidar"]))
    if not args.skip_waymo:
        emit(waymo_size(args))


if __name__ == "__main__":
    main()
