"""Ablation benchmark: the paper matrix on a preset with a fixed CPU budget per row (JSON lines).

    python benchmarks/bench_ablate.py --budget-min 15                 # synth, every paper row
    python benchmarks/bench_ablate.py --preset synth-tiny --budget-min 0.2 --only full,lidar_only \\
        --set source.config.frames.train=16 --set dataset.name=synth-tiny-bench   # a smoke run

1. Sizes the schedule once for all rows: a few training steps of the matrix's reference row
   (`--probe-steps`, after a warm-up step) give seconds per step, and `train.epochs` becomes
   the nearest whole number of epochs to `--budget-min` (benchkit.py; `--epochs E` skips the
   probe).
   Every row trains this same schedule on the same data and seeds (a fair comparison),
2. runs `aydiv ablate`'s engine with `--max-minutes budget` per row as a hard cap (a row
   slower than the reference is cut there and says `stopped: budget`), validation off,
   `--threads` torch threads,
3. prints one JSON line per row: APH L2 per class and mAPH L2 (mean, std over seeds), the
   change against the reference row (`minus_reference`), steps done, how training stopped,
   training seconds and frames/s; a last `ablate-summary` line with the budget and the
   ablation files written into `--out` (ablation.md / .csv / .json / .png).

The learned depth network of the `depth_learned` row trains before that row, outside the
row's budget (its `depth.train.steps`); its time shows in that row's `seconds`.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from benchkit import fit_epochs  # noqa: E402


def emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


def probe_epochs(args, matrix, base: list[str]) -> tuple[int, float, int]:
    """Whole epochs of the reference row that fit the budget, seconds per step, steps/epoch."""
    from aydiv_cli.console import Output
    from aydiv_cli.preset import loader
    from aydiv_cli.train.engine import TrainOptions, train

    ref = matrix.rows[matrix.reference_row]
    loaded = loader.load(args.preset, [*base, *ref])
    out = Path(args.out) / "_probe"
    shutil.rmtree(out, ignore_errors=True)

    def run(**kw):
        opts = TrainOptions(out=out, cache_dir=Path(args.cache_dir), workers=args.workers,
                            json_mode=True, **kw)  # fmt: skip
        return train(loaded, opts, Output(json_mode=True))

    run(max_steps=1)  # warm-up: caches, GT database, the first step
    t = time.perf_counter()
    s = run(resume=True, max_steps=1 + args.probe_steps)
    per_step = (time.perf_counter() - t) / args.probe_steps
    shutil.rmtree(out, ignore_errors=True)
    epochs = fit_epochs(args.budget_min, per_step, s.steps_per_epoch)
    return epochs, per_step, s.steps_per_epoch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="synth")
    ap.add_argument("--matrix", default="paper")
    ap.add_argument("--budget-min", type=float, required=True, help="training minutes per row")
    ap.add_argument("--epochs", type=int, default=None, help="schedule length (skips the probe)")
    ap.add_argument("--probe-steps", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--only", default=None, help="rows, comma-separated (default: all)")
    ap.add_argument("--out", default="runs/bench-ablate")
    ap.add_argument("--cache-dir", default="aydiv-data/cache")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()

    import torch

    from aydiv_cli.ablate import AblateOptions, Ablation, build_plan, load_matrix
    from aydiv_cli.console import Output
    from aydiv_cli.train import quiet_library_warnings

    quiet_library_warnings()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    matrix, path = load_matrix(args.matrix)
    base = [*args.set, "train.val.every=0"]
    if args.epochs is None:
        epochs, per_step, steps_per_epoch = probe_epochs(args, matrix, base)
    else:
        epochs, per_step, steps_per_epoch = args.epochs, None, None
    only = [r.strip() for r in args.only.split(",")] if args.only else None
    overrides = [*base, f"train.epochs={epochs}"]
    plan = build_plan(args.preset, matrix, path, Path(args.out), only, args.seeds, overrides,
                      Path(args.cache_dir))  # fmt: skip
    opts = AblateOptions(cache_dir=Path(args.cache_dir), device=args.device,
                         workers=args.workers, threads=args.threads,
                         max_minutes=args.budget_min, json_mode=True)  # fmt: skip
    t = time.perf_counter()
    doc = Ablation(plan, opts, Output(json_mode=True)).run()
    seconds = time.perf_counter() - t
    labels = {c["key"]: c["label"] for c in doc["metric"]["columns"]}
    for row in doc["rows"]:
        if row["name"] not in plan.selected:
            continue
        runs = row["runs"]
        trains = [r["train"] or {} for r in runs]

        def r4(v):
            return None if v is None else round(v, 4)

        emit({
            "bench": "ablate",
            "row": row["name"],
            "preset": args.preset,
            "components": row["components"],
            "seeds": len(runs),
            "shared_with": runs[0]["shared_with"],  # the same resolved preset: the same runs
            "APH_L2": {labels[k]: {"mean": r4(a["mean"]), "std": r4(a["std"])}
                       for k, a in row["aggregate"].items()},
            # row minus the reference row at the same seed, mean over seeds (negative: worse)
            "minus_reference": {labels[k]: r4(d["mean"]) for k, d in row["drop"].items()},
            "steps": [t.get("global_step") for t in trains],
            "stopped": [t.get("stopped") for t in trains],
            "train_seconds": [round(t.get("seconds", 0.0), 1) for t in trains],
            "train_frames_per_s": [t.get("frames_per_s") for t in trains],
            "seconds": [r["seconds"] for r in runs],
            "status": [r["status"] for r in runs],
        })  # fmt: skip
    emit({
        "bench": "ablate-summary",
        "preset": args.preset,
        "matrix": str(path),
        "budget_min_per_row": args.budget_min,
        "epochs": epochs,
        "probe_s_per_step": None if per_step is None else round(per_step, 3),
        "steps_per_epoch": steps_per_epoch,
        "threads": args.threads,
        "seeds": args.seeds,
        "overrides": overrides,
        "seconds": round(seconds, 1),
        "complete": doc["complete"],
        "files": doc["files"],
    })  # fmt: skip


if __name__ == "__main__":
    main()
