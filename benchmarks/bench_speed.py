"""Training-step and inference speed, side by side with a base commit (JSON lines).

    git worktree add /tmp/base 7135632
    python benchmarks/bench_speed.py --base /tmp/base --rounds 5          # synth-tiny, full
    python benchmarks/bench_speed.py --base /tmp/base --variant lidar --preset synth
    python benchmarks/bench_speed.py --parts --threads 1                   # this tree only
    python benchmarks/bench_speed.py --base /tmp/base --startup --rounds 3  # start-up

Each measurement runs in a fresh child process (`--child`), alternating this tree and the
base tree (ABAB...) so that a busy shared machine slows both alike; the base tree is put
first on `sys.path` through a folder of links (its `src/aydiv_cli`, `stages`, `presets`).
A child builds the preset's detector and optimiser as `aydiv train` does, reads and
augments `--steps` batches of epoch 0 (timed: `data`), then runs one warm-up and `--steps`
training steps (forward, backward, clipping, AdamW), and `--infer-frames` of inference on
the val split. It reports the median seconds per step, training and inference frames/s,
the loss of every step (equal between trees at one thread), the step's floating-point
operations (`torch.utils.flop_counter`, one step: the dense and sparse-conv matmuls and
convolutions, forward and backward) and, with `--parts`, the exclusive seconds per part of
the step (each part's time minus the parts it calls). `--ops` adds where those seconds go
below the parts: the operator calls per part that reach the dispatcher (one step, forward
per part and the whole backward) and each aten operator's share of the step's self CPU
time under `torch.profiler` (shares, since the profiler's own cost inflates the seconds).
`--compile-pool` runs the RoI voxel-query pooling through `torch.compile` (an experiment:
the product runs eager), the warm-up step's wall seconds then include the compilation.

Lines: one `child` line per run, then per tree and thread count a `summary` line (medians
over rounds), a `compare` line (change / base ratios) and a `peak` line: a 2048^3 float32
matmul's FLOP/s on the same threads, next to the step's achieved FLOP/s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from benchkit import VARIANTS  # noqa: E402

# Part name -> (module path, attribute path) of what is wrapped by the timer, in a tree of
# either commit (missing attributes are skipped).
PARTS = {
    "voxelize": ("aydiv_cli.model.detector", "voxelize"),
    "backbone3d": ("model", "backbone3d.level"),
    "image_backbone": ("aydiv_cli.model.detector", "encode_cameras"),
    "sffa": ("model", "fusion.forward"),
    "bev": ("model", "bev.forward"),
    "rpn_head": ("model", "rpn.forward"),
    "rpn_targets": ("aydiv_cli.model.rpn", "assign_anchors"),
    "rpn_loss": ("model", "rpn.loss"),
    "proposal_nms": ("model", "rpn.proposals"),
    "roi_targets": ("model", "roi_head.sample_targets"),
    "roi_pool": ("aydiv_cli.model.voxel_query", "VoxelQueryPool.forward"),
    "query_neighbours": ("aydiv_cli.model.voxel_query", "query_neighbours"),
    "vga": ("model", "roi_head.roi_fusion.forward"),
    "roi_fc": ("model", "roi_head.shared_fc.forward"),
    "roi_loss": ("model", "roi_head.loss"),
}


def emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


class PartTimer:
    """Exclusive CPU time per named part: a wrapped call's time minus its wrapped callees.

    CPU time of the process (all its threads), not wall time: on a shared machine it does
    not count the time other processes hold the cores."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._stack: list[list] = []
        self._undo: list = []

    def part(self, name: str, fn):
        def timed(*a, **k):
            self._stack.append([name, 0.0])
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                dt = time.process_time() - t
                _, inner = self._stack.pop()
                self.seconds[name] = self.seconds.get(name, 0.0) + dt - inner
                if self._stack:
                    self._stack[-1][1] += dt

        return timed

    def wrap(self, model) -> None:
        import importlib

        for name, (where, attr) in PARTS.items():
            owner = model if where == "model" else importlib.import_module(where)
            *path, last = attr.split(".")
            try:
                for p in path:
                    owner = getattr(owner, p)
                fn = getattr(owner, last)
            except AttributeError:
                continue
            if owner is None or fn is None:
                continue
            setattr(owner, last, self.part(name, fn))
            self._undo.append((owner, last, fn))

    def timed(self, name: str, fn, *a, **k):
        return self.part(name, fn)(*a, **k)

    def restore(self) -> None:
        """Put back what `wrap` replaced (modules stay patched otherwise)."""
        while self._undo:
            owner, name, fn = self._undo.pop()
            setattr(owner, name, fn)


def _api():
    """(load, build_detector, builder_for, resolve_split) of whichever tree is on the path:
    this layout (preset/, model/build.py) or the base commit's (config/, model/detector.py)."""
    try:
        from aydiv_cli.evaluate import resolve_split
        from aydiv_cli.model.batch import SampleBuilder
        from aydiv_cli.model.build import build_detector
        from aydiv_cli.preset.loader import load

        def builder_for(loaded, cache_dir, split):
            return SampleBuilder.for_split(loaded, cache_dir, split)
    except ImportError:
        from aydiv_cli.config.loader import load

        from aydiv_cli.metrics import resolve_split
        from aydiv_cli.model.detector import build_detector

        def builder_for(loaded, cache_dir, split):
            return build_detector(loaded).sample_builder_for(loaded, cache_dir, split)

    return load, build_detector, builder_for, resolve_split


def _batches(loaded, cache_dir: Path, n: int):
    from aydiv_cli.console import Output
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.data.augment import Augmenter
    from aydiv_cli.data.dataset import EpochBatchSampler, TrainDataset
    from aydiv_cli.data.gtdb import ensure_database
    from aydiv_cli.model.batch import collate

    p = loaded.preset
    quiet = Output(json_mode=True)
    cache = ensure_split(loaded, cache_dir, p.dataset.splits.train, quiet)
    builder = _api()[2](loaded, cache_dir, p.dataset.splits.train)
    db = ensure_database(cache, quiet) if p.augment.gt_sampling.enabled else None
    aug = Augmenter(p.augment, list(p.dataset.classes), p.model.voxel.point_range, db)
    ds = TrainDataset(cache, builder, aug, p.train.seed, p.model.voxel.point_range)
    sampler = EpochBatchSampler(len(ds), p.train.batch_size, p.train.seed, 0)
    keys = list(sampler)
    t = time.perf_counter()
    out = [collate([ds[k] for k in keys[i % len(keys)]]) for i in range(n)]
    return out, (time.perf_counter() - t) / n


def _flops(step) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        step()
    return int(fc.get_total_flops())


def run_child(args) -> dict:
    import torch

    from aydiv_cli.train import quiet_library_warnings
    from aydiv_cli.train.optim import build_optimizer

    load, build_detector, _, _ = _api()
    quiet_library_warnings()
    torch.set_num_threads(args.threads or os.cpu_count())
    loaded = load(args.preset, [*VARIANTS[args.variant], *args.set])
    cfg = loaded.preset.train
    batches, data_s = _batches(loaded, args.cache_dir, args.steps + 1)
    torch.manual_seed(cfg.seed)
    model = build_detector(loaded)
    params = [q for q in model.parameters() if q.requires_grad]
    opt = build_optimizer(params, cfg)
    if args.compile_pool:  # inductor's fused kernels for the RoI voxel-query pooling
        from aydiv_cli.model.voxel_query import VoxelQueryPool

        for m in model.modules():
            if isinstance(m, VoxelQueryPool):
                m.forward = torch.compile(m.forward, dynamic=True)
    timer = PartTimer()
    if args.parts:
        timer.wrap(model)

    def step(batch, i):
        torch.manual_seed(1000 + i)
        model.train()
        out = model(batch)
        opt.zero_grad(set_to_none=True)
        timer.timed("backward", out["total"].backward)
        timer.timed("optimizer", torch.nn.utils.clip_grad_norm_, params, cfg.grad_clip)
        timer.timed("optimizer", opt.step)
        return float(out["total"].detach())

    t = time.perf_counter()
    losses = [step(batches[0], 0)]  # warm-up
    warmup_s = time.perf_counter() - t
    timer.seconds.clear()
    times, cpu = [], []
    for i, b in enumerate(batches[1:], 1):
        t, c = time.perf_counter(), time.process_time()
        losses.append(step(b, i))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    rec = {
        "kind": "child",
        "tree": args.tree,
        "preset": args.preset,
        "variant": args.variant,
        "threads": torch.get_num_threads(),
        "batch": cfg.batch_size,
        "steps": args.steps,
        "s_per_step": statistics.median(times),
        "cpu_s_per_step": statistics.median(cpu),
        "data_s_per_step": data_s,
        "warmup_step_s": warmup_s,
        "compile_pool": args.compile_pool,
        "train_frames_per_s": cfg.batch_size / statistics.median(times),
        "losses": losses,
    }
    if args.parts:
        n = len(times)
        parts = {k: v / n for k, v in sorted(timer.seconds.items(), key=lambda kv: -kv[1])}
        parts["rest_of_forward"] = statistics.mean(cpu) - sum(parts.values())
        rec["parts_s_per_step"] = parts
    if args.flops:
        rec["step_flops"] = flops = _flops(lambda: step(batches[0], 0))
        rec["achieved_gflops"] = flops / statistics.median(times) / 1e9
        rec["gflops_per_cpu_s"] = flops / statistics.median(cpu) / 1e9  # per busy core
    if args.ops:
        rec.update(_ops(step, batches, timer))
    if args.infer_frames:
        rec["infer_frames_per_s"] = _infer(model, loaded, args, torch)
    return rec


def _ops(step, batches, timer) -> dict:
    """Dispatcher-level operator calls of one step by part, and the aten operators' shares
    of the step's self CPU time (profiled over every measured batch); calls outside a timed
    part count as `forward`."""
    from collections import Counter

    from torch.profiler import ProfilerActivity, profile
    from torch.utils._python_dispatch import TorchDispatchMode

    calls: Counter = Counter()
    where = timer._stack  # the part being run (the model's parts only with --parts)

    class Count(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            calls[where[-1][0] if where else "forward"] += 1
            return func(*args, **(kwargs or {}))

    with Count():
        step(batches[0], 0)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i, b in enumerate(batches[1:], 1):
            step(b, i)
    self_us = {e.key: e.self_cpu_time_total for e in prof.key_averages()}
    total = sum(self_us.values())
    top = sorted(self_us.items(), key=lambda kv: -kv[1])[:20]
    return {"op_calls_per_step": sum(calls.values()), "op_calls_by_part": dict(calls.most_common()),
            "op_self_cpu_share": {k: round(v / total, 4) for k, v in top}}  # fmt: skip


def _infer(model, loaded, args, torch) -> float:
    from aydiv_cli.console import Output
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.model.batch import collate

    _, _, builder_for, resolve_split = _api()
    p = loaded.preset
    split = resolve_split(loaded)
    cache = ensure_split(loaded, args.cache_dir, split, Output(json_mode=True))
    builder = builder_for(loaded, args.cache_dir, split)
    bs = p.infer.batch_size
    n = min(args.infer_frames, len(cache))
    batches = [
        collate([builder(cache[j]) for j in range(i, min(n, i + bs))]) for i in range(0, n, bs)
    ]
    model.eval()
    with torch.no_grad():
        model.predict(batches[0])  # warm-up
        t = time.perf_counter()
        for b in batches:
            model.predict(b)
    return n / (time.perf_counter() - t)


def peak_gflops(threads: int) -> tuple[float, float]:
    """A 2048^3 float32 matmul: best GFLOP/s of 5 by wall time, and per CPU second."""
    import torch

    torch.set_num_threads(threads or os.cpu_count())
    a = torch.randn(2048, 2048)
    b = torch.randn(2048, 2048)
    a @ b
    best, best_cpu = float("inf"), float("inf")
    for _ in range(5):
        t, c = time.perf_counter(), time.process_time()
        a @ b
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    return 2 * 2048**3 / best / 1e9, 2 * 2048**3 / best_cpu / 1e9


def _link_tree(base: Path, where: Path) -> Path:
    """A folder whose aydiv_cli / aydiv_stages / aydiv_presets are the base tree's."""
    where.mkdir(parents=True, exist_ok=True)
    for name, target in (("aydiv_cli", "src/aydiv_cli"), ("aydiv_stages", "stages"),
                         ("aydiv_presets", "presets")):  # fmt: skip
        (where / name).symlink_to((base / target).resolve())
    return where


def _spawn(args, tree: str, threads: int, path: Path | None) -> dict | None:
    cmd = [sys.executable, __file__, "--child", "--tree", tree, "--threads", str(threads),
           "--preset", args.preset, "--variant", args.variant, "--steps", str(args.steps),
           "--cache-dir", str(args.cache_dir),
           "--infer-frames", str(args.infer_frames)]  # fmt: skip
    cmd += [x for s in args.set for x in ("--set", s)]
    cmd += ["--parts"] if args.parts else []
    cmd += ["--flops"] if args.flops else []
    cmd += ["--ops"] if args.ops else []
    cmd += ["--compile-pool"] if args.compile_pool else []
    env = dict(os.environ)
    if path is not None:
        env["PYTHONPATH"] = str(path)
    env["OMP_NUM_THREADS"] = str(threads or os.cpu_count())
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
    if res.returncode or not lines:
        print(f"{tree} child failed ({res.returncode}): {res.stderr[-2000:]}", file=sys.stderr)
        return None
    rec = json.loads(lines[-1])
    emit(rec)
    return rec


def _startup(args, tree: str, path: Path | None, tmp: Path) -> dict | None:
    """`aydiv train --max-steps 1 --deterministic` in a fresh process, run through
    `startup_probe.py`: wall seconds from the spawn to the first step's start (`to_step_s`)
    and end (`through_step_s`), the process's CPU seconds at those points, the garbage
    collector's passes and seconds before the step, and the whole process's wall and CPU
    seconds (the checkpoint written after the step included)."""
    import resource

    out = tmp / f"startup-{tree}-{time.monotonic_ns()}"
    marks = out.with_suffix(".json")
    cmd = [sys.executable, str(Path(__file__).parent / "startup_probe.py"), str(marks),
           "train", "--preset", args.preset, "--out", str(out),
           "--cache-dir", str(args.cache_dir), "--max-steps", "1", "--workers", "0",
           "--set", "train.val.every=0", "--json", "--deterministic"]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if path is not None:
        env["PYTHONPATH"] = str(path)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0, t = time.time(), time.perf_counter()
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if res.returncode or not marks.is_file():
        print(f"{tree} start-up run failed: {res.stderr[-2000:]}", file=sys.stderr)
        return None
    m = json.loads(marks.read_text())
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    rec = {"kind": "startup", "tree": tree, "preset": args.preset,
           "to_step_s": m["start_time"] - t0, "to_step_cpu_s": m["start_cpu_s"],
           "through_step_s": m["end_time"] - t0, "through_step_cpu_s": m["end_cpu_s"],
           "wall_s": wall, "cpu_s": cpu, "gc_passes_to_step": m["gc_passes"],
           "gc_full_passes_to_step": m["gc_full_passes"], "gc_s_to_step": m["gc_s"]}  # fmt: skip
    emit(rec)
    return rec


def _loadavg() -> str:
    """The 1, 5 and 15 minute load averages (how busy the shared machine was)."""
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


STARTUP_KEYS = ("to_step_s", "to_step_cpu_s", "through_step_s", "through_step_cpu_s",
                "wall_s", "cpu_s", "gc_s_to_step")  # fmt: skip


def _summary(recs: list[dict]) -> dict:
    def med(key):
        vals = [r[key] for r in recs if key in r]
        return statistics.median(vals) if vals else None

    keys = ("s_per_step", "cpu_s_per_step", "train_frames_per_s", "infer_frames_per_s",
            "data_s_per_step", "achieved_gflops", "gflops_per_cpu_s", "step_flops")  # fmt: skip
    out = {k: med(k) for k in keys}
    if "parts_s_per_step" in recs[0]:
        names = recs[0]["parts_s_per_step"]
        out["parts_s_per_step"] = {
            k: statistics.median(r["parts_s_per_step"].get(k, 0.0) for r in recs) for k in names
        }
    out["losses"] = recs[0]["losses"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="synth-tiny")
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="full")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--base", type=Path, help="a worktree of the base commit, run side by side")
    ap.add_argument("--change", type=Path,
                    help="a worktree of the change (default: the installed aydiv)")  # fmt: skip
    ap.add_argument("--threads", type=int, action="append",
                    help="torch threads (0: all cores); repeatable; default 1 and 0")  # fmt: skip
    ap.add_argument("--base-threads", type=int, default=1,
                    help="the base tree's threads (1: its default)")  # fmt: skip
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--infer-frames", type=int, default=8)
    ap.add_argument("--parts", action="store_true", help="time the step by part")
    ap.add_argument("--flops", action="store_true", help="count the step's FLOPs")
    ap.add_argument("--ops", action="store_true", help="operator calls and shares of the step")
    ap.add_argument("--compile-pool", action="store_true",
                    help="torch.compile the RoI voxel-query pooling (inductor)")  # fmt: skip
    ap.add_argument("--cache-dir", type=Path, default=Path("aydiv-data/cache"))
    ap.add_argument("--timeout", type=float, default=1200)
    ap.add_argument("--startup", action="store_true",
                    help="time `aydiv train --max-steps 1` start-up instead of steps")  # fmt: skip
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", default="change", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        args.threads = args.threads[0] if args.threads else 1
        emit(run_child(args))
        return 0
    threads = args.threads or [1, 0]
    runs: dict[tuple[str, int], list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = _link_tree(args.base, Path(tmp) / "base") if args.base else None
        mine = _link_tree(args.change, Path(tmp) / "change") if args.change else None
        if args.startup:
            emit({"kind": "load", "when": "start", "loadavg": _loadavg()})
            got: dict[str, list[dict]] = {}
            for _ in range(args.rounds):
                for tree, p in ((("base", path),) if path else ()) + (("change", mine),):
                    rec = _startup(args, tree, p, Path(tmp))
                    if rec:
                        got.setdefault(tree, []).append(rec)
            meds = {tree: {k: statistics.median(r[k] for r in recs) for k in STARTUP_KEYS}
                    for tree, recs in got.items()}  # fmt: skip
            for tree, recs in got.items():
                emit({"kind": "startup_summary", "tree": tree, "rounds": len(recs), **meds[tree]})
            if "base" in meds and "change" in meds:
                emit({"kind": "startup_compare", "preset": args.preset,
                      **{f"{k}_ratio": meds["base"][k] / meds["change"][k]
                         for k in STARTUP_KEYS}})  # fmt: skip
            emit({"kind": "load", "when": "end", "loadavg": _loadavg()})
            return 0
        for _ in range(args.rounds):
            if path is not None:
                rec = _spawn(args, "base", args.base_threads, path)
                if rec:
                    runs.setdefault(("base", args.base_threads), []).append(rec)
            for n in threads:
                rec = _spawn(args, "change", n, mine)
                if rec:
                    runs.setdefault(("change", n), []).append(rec)
    sums = {}
    for (tree, n), recs in runs.items():
        sums[tree, n] = s = _summary(recs)
        emit({"kind": "summary", "tree": tree, "threads": n or os.cpu_count(),
              "preset": args.preset, "variant": args.variant,
              "rounds": len(recs), **s})  # fmt: skip
    base = sums.get(("base", args.base_threads))
    for (tree, n), s in sums.items():
        if tree != "change" or base is None:
            continue
        diff = max(abs(a - b) for a, b in zip(s["losses"], base["losses"], strict=False))
        emit({
            "kind": "compare", "preset": args.preset, "variant": args.variant,
            "base_threads": args.base_threads, "threads": n or os.cpu_count(),
            "step_speedup": base["s_per_step"] / s["s_per_step"],
            "step_cpu_ratio": base["cpu_s_per_step"] / s["cpu_s_per_step"],
            "infer_speedup": (s["infer_frames_per_s"] or 0) / (base["infer_frames_per_s"] or 1),
            "max_loss_diff": diff,
        })  # fmt: skip
    for n in sorted(set(threads) | ({args.base_threads} if args.base else set())):
        wall, per_cpu = peak_gflops(n)
        emit({"kind": "peak", "threads": n or os.cpu_count(), "matmul_gflops": wall,
              "matmul_gflops_per_cpu_s": per_cpu})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
