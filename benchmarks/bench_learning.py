"""Learning curves: validation figures against steps and minutes, per variant and seed.

    python benchmarks/bench_learning.py                        # synth-tiny, full + lidar, seed 0
    python benchmarks/bench_learning.py --preset synth --seeds 0 1 --steps 400 --val-every 1
    python benchmarks/bench_learning.py --from-jsonl benchmarks/results/learning-synth.jsonl
    python benchmarks/bench_learning.py --from-run full=runs/full0 --from-run lidar=runs/lidar0

For each variant (benchkit.py VARIANTS: `full`, the preset's AYDIV model; `lidar`, image
backbone, SFFA and roi_fusion off) and training seed (`train.seed`), `aydiv train`'s engine
trains the preset's schedule (or `--steps N`: `train.steps`) with validation every
`--val-every K` epochs (`train.val.every`; the engine validates after epochs, and after the
last one). Its metrics.jsonl gives one JSON line per validation point (`bench: learning`):
steps, wall minutes since training started (start event to the val record, earlier
validations included), val mAPH L2, vehicle APH / AP L1 and every class's AP / APH at L1 and
L2 (the record's `per_class`). A `learning-summary` line per variant gives mean, min, max and
standard deviation over the seeds at the last point. The lines go to stdout and to `--out`;
the plot (`--out` with .png: mAPH L2 and vehicle APH L1 against steps and minutes, one line
per variant, the mean over seeds shaded from min to max) is drawn with matplotlib
(`pip install -e ".[bench]"`). `--from-jsonl FILE` draws FILE's plot again without training.

`--from-run VARIANT=DIR` (repeatable) reads the curves of runs trained elsewhere (e.g. `aydiv
train --max-minutes` runs side by side) from their metrics.jsonl and preset.yaml (the
training seed, the preset's name) instead of training, and writes the same lines and plot.

`--world-seed S` sets the synth world seed (`source.config.seed`) and names the dataset
`<dataset>-world<S>`, so its frames get their own cache.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from benchkit import VARIANTS  # noqa: E402

FIGURES = ("mAPH_L2", "vehicle_APH_L1", "vehicle_AP_L1")


def emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="synth-tiny")
    ap.add_argument("--variants", default="full,lidar", help="comma-separated, of " +
                    ", ".join(VARIANTS))  # fmt: skip
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    ap.add_argument("--steps", type=int, default=None, help="train.steps (default: preset's)")
    ap.add_argument("--val-every", type=int, default=1, help="validate every K epochs")
    ap.add_argument("--world-seed", type=int, default=None, help="synth source.config.seed")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (1: one core)")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    ap.add_argument("--cache-dir", default="aydiv-data/cache")
    ap.add_argument("--runs", default="runs/bench-learning", help="training run folders")
    ap.add_argument(
        "--out",
        default=None,
        help="results JSONL (default benchmarks/results/learning-<preset>.jsonl; with "
        "--from-run, the runs' preset)",
    )
    ap.add_argument("--from-jsonl", default=None, metavar="FILE",
                    help="draw FILE's plot (FILE with .png) and stop")  # fmt: skip
    ap.add_argument("--from-run", action="append", default=[], metavar="VARIANT=DIR",
                    help="a run trained elsewhere: read its curves, train nothing")  # fmt: skip
    args = ap.parse_args(argv)
    for spec in args.from_run:
        if "=" not in spec or not spec.split("=", 1)[0] or not spec.split("=", 1)[1]:
            ap.error(f"--from-run {spec!r}: expected VARIANT=DIR")
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        ap.error(f"--variants: no variant {unknown[0]!r} (known: {', '.join(VARIANTS)})")
    if args.steps is not None and args.steps < 1 or args.val_every < 1:
        ap.error("--steps and --val-every must be at least 1")
    if args.out is None and not args.from_run:
        args.out = f"benchmarks/results/learning-{Path(args.preset).stem}.jsonl"
    return args


def overrides(args, variant: str, seed: int, dataset: str | None) -> list[str]:
    """The `--set` list of one training run."""
    out = [*VARIANTS[variant], *args.set, f"train.seed={seed}", f"train.val.every={args.val_every}"]
    if args.steps is not None:
        out.append(f"train.steps={args.steps}")
    if args.world_seed is not None:
        out += [f"source.config.seed={args.world_seed}", f"dataset.name={dataset}"]
    return out


def _round(v):
    return None if v is None else round(v, 4)


def curve_points(log: Path, base: dict) -> list[dict]:
    """One `learning` line per `val` record of a run's metrics.jsonl."""
    recs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    start = next(r["time"] for r in recs if r.get("event") == "start")
    points = []
    for r in recs:
        if r["kind"] != "val":
            continue
        per = r.get("per_class", {})
        vehicle = per.get("VEHICLE", {})
        points.append({
            "bench": "learning", **base,
            "epoch": r["epoch"],
            "steps": r["global_step"],
            "minutes": round((r["time"] - start) / 60.0, 4),
            "mAPH_L2": _round(r["summary"].get("mAPH_L2")),
            "vehicle_APH_L1": _round(vehicle.get("APH_L1")),
            "vehicle_AP_L1": _round(vehicle.get("AP_L1")),
            "per_class": per,
        })  # fmt: skip
    return points


def train_curve(args, variant: str, seed: int) -> list[dict]:
    """Train one (variant, seed) run and read its validation points."""
    from aydiv_cli.console import Output
    from aydiv_cli.preset import loader
    from aydiv_cli.train.engine import TrainOptions, train

    dataset = None
    if args.world_seed is not None:
        dataset = f"{loader.load(args.preset, args.set).preset.dataset.name}-world{args.world_seed}"
    loaded = loader.load(args.preset, overrides(args, variant, seed, dataset))
    out = Path(args.runs) / Path(args.preset).stem / f"{variant}-seed{seed}"
    shutil.rmtree(out, ignore_errors=True)
    opts = TrainOptions(out=out, cache_dir=Path(args.cache_dir), workers=args.workers,
                        json_mode=True)  # fmt: skip
    t = time.perf_counter()
    s = train(loaded, opts, Output(json_mode=True))
    base = {"preset": loaded.preset.name, "variant": variant, "seed": seed,
            "world_seed": args.world_seed, "threads": args.threads}  # fmt: skip
    points = curve_points(out / "metrics.jsonl", base)
    for p in points:
        p["run_seconds"] = round(time.perf_counter() - t, 1)
        p["stopped"] = s.stopped
    return points


def run_points(spec: str) -> list[dict]:
    """The `learning` lines of one `VARIANT=DIR` run trained elsewhere."""
    import yaml

    variant, run = spec.split("=", 1)
    run_dir = Path(run)
    try:
        preset = yaml.safe_load((run_dir / "preset.yaml").read_text())
        log = run_dir / "metrics.jsonl"
        world = preset["source"]["config"].get("seed")
        base = {"preset": preset["name"], "variant": variant, "seed": preset["train"]["seed"],
                "world_seed": world}  # fmt: skip
        points = curve_points(log, base)
    except OSError as e:
        raise SystemExit(f"--from-run {run}: cannot read {e.filename} ({e.strerror})") from None
    except (KeyError, TypeError, ValueError, StopIteration) as e:
        raise SystemExit(f"--from-run {run}: not a training run's folder ({e!r})") from None
    if not points:
        raise SystemExit(f"--from-run {run}: its metrics.jsonl has no validation record")
    return points


def _spread(values: list[float | None]) -> dict:
    vals = [v for v in values if v is not None]
    if not vals:
        return {"mean": None, "min": None, "max": None, "std": None}
    std = statistics.pstdev(vals) if len(vals) > 1 else 0.0
    return {"mean": _round(statistics.fmean(vals)), "min": _round(min(vals)),
            "max": _round(max(vals)), "std": _round(std)}  # fmt: skip


def summaries(points: list[dict]) -> list[dict]:
    """One `learning-summary` line per variant: the seeds' last points."""
    out = []
    for variant in dict.fromkeys(p["variant"] for p in points):
        last = {}
        for p in points:
            if p["variant"] == variant:
                last[p["seed"]] = p  # each run's points come in step order
        runs = list(last.values())
        out.append({
            "bench": "learning-summary",
            "preset": runs[0]["preset"],
            "variant": variant,
            "seeds": list(last),
            "steps": [r["steps"] for r in runs],
            "minutes": _spread([r["minutes"] for r in runs]),
            **{f: _spread([r[f] for r in runs]) for f in FIGURES},
        })  # fmt: skip
    return out


def curves(points: list[dict], variant: str, x: str, y: str):
    """(x, mean, min, max) of one variant: the seeds' i-th validation points together."""
    import numpy as np

    by_seed: dict[int, list[dict]] = {}
    for p in points:
        if p["variant"] == variant:
            by_seed.setdefault(p["seed"], []).append(p)
    n = min(len(v) for v in by_seed.values())
    xs = np.array([[run[i][x] for i in range(n)] for run in by_seed.values()], float)
    ys = np.array([[run[i][y] for i in range(n)] for run in by_seed.values()], float)
    return xs.mean(0), ys.mean(0), ys.min(0), ys.max(0)


def plot(points: list[dict], png: Path) -> Path:
    """mAPH L2 and vehicle APH L1 against steps and minutes, one line per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aydiv_cli.atomic import atomic_path

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for row, (y, label) in enumerate((("mAPH_L2", "val mAPH L2"),
                                      ("vehicle_APH_L1", "vehicle APH L1"))):  # fmt: skip
        for col, (x, xlabel) in enumerate((("steps", "steps"), ("minutes", "wall minutes"))):
            ax = axes[row][col]
            for variant in dict.fromkeys(p["variant"] for p in points):
                xs, mean, lo, hi = curves(points, variant, x, y)
                (line,) = ax.plot(xs, mean, marker="o", label=variant)
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
            ax.set_ylim(0.0, max(ax.get_ylim()[1], 0.05))  # figures in [0, 1]
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0][0].legend()
    preset = points[0]["preset"]
    seeds = sorted({p["seed"] for p in points})
    fig.suptitle(f"{preset}: mean over seeds {seeds}, shaded min..max")
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return png


def read_points(path: Path) -> list[dict]:
    """The `learning` lines of a results file."""
    try:
        lines = path.read_text().splitlines()
    except OSError as e:
        raise SystemExit(f"--from-jsonl {path}: cannot read it ({e.strerror})") from None
    points = []
    for n, line in enumerate(lines, 1):
        try:
            rec = json.loads(line)
        except ValueError:
            raise SystemExit(f"{path}:{n}: not a JSON line") from None
        if rec.get("bench") == "learning":
            missing = [k for k in ("variant", "seed", "steps", "minutes", *FIGURES[:2])
                       if k not in rec]  # fmt: skip
            if missing:
                raise SystemExit(f"{path}:{n}: learning line without {missing[0]!r}")
            points.append(rec)
    if not points:
        raise SystemExit(f"{path}: no `learning` lines to plot")
    return points


def run(args) -> tuple[list[dict], Path]:
    """Train every (variant, seed), write the JSONL lines and the plot; (lines, png)."""
    import torch

    from aydiv_cli.atomic import write_text
    from aydiv_cli.train import quiet_library_warnings

    quiet_library_warnings()
    torch.set_num_threads(args.threads)
    if args.from_run:
        found = (p for spec in args.from_run for p in run_points(spec))
    else:
        found = (
            p
            for variant in args.variants.split(",")
            for seed in args.seeds
            for p in train_curve(args, variant, seed)
        )
    points = []
    for p in found:
        emit(p)
        points.append(p)
    lines = [*points, *summaries(points)]
    for s in lines[len(points) :]:
        emit(s)
    out = Path(args.out or f"benchmarks/results/learning-{points[0]['preset']}.jsonl")
    write_text(out, "".join(json.dumps(r) + "\n" for r in lines))
    return lines, plot(points, out.with_suffix(".png"))


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise SystemExit('the plot needs matplotlib: pip install -e ".[bench]"') from None
    if args.from_jsonl:
        path = Path(args.from_jsonl)
        print(plot(read_points(path), path.with_suffix(".png")))
        return
    from aydiv_cli.errors import AydivError

    try:
        run(args)
    except AydivError as e:
        print(f"bench_learning: error: {e}", file=sys.stderr)
        raise SystemExit(e.exit_code) from None


if __name__ == "__main__":
    main()
