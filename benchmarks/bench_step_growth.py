"""Does a training step get slower as the run goes on? Per-part CPU seconds by window (JSON lines).

    python benchmarks/bench_step_growth.py --variant full --steps 400 \
        --set model.fusion.config.detach_image=true --set model.roi_head.camera_grid=true \
        --set model.fusion_to_bev=false --set model.roi_head.sampler.easy_bg=score
    python benchmarks/bench_step_growth.py --variant lidar --steps 400   # side by side

Trains `--steps` steps of the preset in this process exactly as `aydiv train` does (its
trainer, DataLoader workers, schedule; validation off, into a scratch folder that is
removed), with `bench_speed.py`'s part timer around the detector's parts. Every `--every`
steps one `window` line: wall and main-process CPU seconds a step, each part's exclusive
CPU seconds a step (`rest`: the backward pass, the optimiser and everything outside the
timed parts), the process's resident memory, and the tensors Python holds (count and MB,
from `gc`: a leak of tensors shows there, glibc keeping freed buffers does not). Then a
`growth` line: each part's mean over the last (up to) three windows over its mean over the
first three. Run two variants side by side with
the same seed and they read the same frames in the same order, so a part that grows in
one and not the other grows for the process's own reasons, not the data's.
"""

from __future__ import annotations

import argparse
import gc
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path
from statistics import fmean

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_speed import PartTimer  # noqa: E402
from benchkit import VARIANTS  # noqa: E402


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="synth")
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="full")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache-dir", type=Path, default=Path("aydiv-data/cache"))
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    import aydiv_cli.train.engine as engine
    from aydiv_cli.console import Output
    from aydiv_cli.preset import loader

    sets = [*VARIANTS[args.variant], *args.set, "train.val.every=0", f"train.seed={args.seed}"]
    loaded = loader.load(args.preset, sets)
    timer, build = PartTimer(), engine.build_detector

    def timed_detector(preset):
        model = build(preset)
        timer.wrap(model)
        return model

    engine.build_detector = timed_detector
    windows: list[dict] = []
    last: dict = {}

    def on_batch(_rank: int, step: int, _ids) -> None:
        if step % args.every:
            return
        now, cpu = time.perf_counter(), time.process_time()
        with warnings.catch_warnings():  # touching deprecated torch objects warns
            warnings.simplefilter("ignore")
            tensors = [o for o in gc.get_objects() if torch.is_tensor(o)]
        held = sum(t.numel() * t.element_size() for t in tensors) / 2**20
        rec = {"kind": "window", "variant": args.variant, "step": step, "rss_mb": round(rss_mb()),
               "tensors": len(tensors), "tensor_mb": round(held, 1)}  # fmt: skip
        if last:
            n = step - last["step"]
            parts = {k: round(v / n, 4) for k, v in sorted(timer.seconds.items())}
            rec["s_per_step"] = round((now - last["t"]) / n, 3)
            rec["cpu_s_per_step"] = round((cpu - last["cpu"]) / n, 3)
            rest = round(rec["cpu_s_per_step"] - sum(parts.values()), 4)
            rec["parts_cpu_s_per_step"] = {**parts, "rest": rest}
            windows.append(rec)
        print(json.dumps(rec), flush=True)
        timer.seconds.clear()
        last.update(step=step, t=time.perf_counter(), cpu=time.process_time())

    scratch = Path(tempfile.mkdtemp(prefix="bench-growth-"))
    try:
        opts = engine.TrainOptions(
            out=scratch / "run",
            cache_dir=args.cache_dir,
            workers=args.workers,
            max_steps=args.steps,
            on_batch=on_batch,
        )
        engine.train(loaded, opts, Output(json_mode=True))
    finally:
        engine.build_detector = build
        timer.restore()
        shutil.rmtree(scratch, ignore_errors=True)
    k = min(3, len(windows) // 2)
    if k:
        head, tail = windows[:k], windows[-k:]
        ends = (head, tail)
        part_mean = {
            p: [fmean(w["parts_cpu_s_per_step"][p] for w in ws) for ws in ends]
            for p in head[0]["parts_cpu_s_per_step"]
        }
        rec = {
            "kind": "growth", "variant": args.variant, "preset": args.preset, "sets": sets,
            "windows": k, "steps": [[ws[0]["step"], ws[-1]["step"]] for ws in ends],
            "cpu_s_per_step": [round(fmean(w["cpu_s_per_step"] for w in ws), 3) for ws in ends],
            "rss_mb": [round(fmean(w["rss_mb"] for w in ws)) for ws in ends],
            "last_over_first": {p: round(b / a, 3) for p, (a, b) in part_mean.items() if a > 0},
        }  # fmt: skip
        print(json.dumps(rec))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
