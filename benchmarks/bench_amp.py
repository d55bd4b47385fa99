"""Training-step time in float32 vs mixed precision (`train.amp`), side by side in one run.

For each model variant of a preset the same two-frame batch is trained with an AdamW step
under float32 and under the device's AMP policy (`aydiv_cli.model.amp`: CPU bfloat16, CUDA
float16 + GradScaler), interleaved in blocks (ABAB...) so that load on a shared machine hits
both alike; prints one JSON line per variant with the median seconds per step of each and
their ratio (amp / float32; below 1 means AMP is faster), and the last step's losses.

    python benchmarks/bench_amp.py [--device cpu] [--preset synth-tiny] [--steps 6]
        [--rounds 4] [--threads 1] [--variants gcfat-sffa-vga,none-none-none]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_model import overrides_for  # noqa: E402
from benchkit import train_step  # noqa: E402


def build(preset: str, variant: str, device: torch.device):
    from aydiv_cli.model.batch import SampleBuilder, collate
    from aydiv_cli.model.build import build_detector
    from aydiv_cli.preset import loader

    loaded = loader.load(preset, overrides_for(preset, variant))
    frames = list(loaded.preset.source.create("source").frames("train", "00000", limit=2))
    torch.manual_seed(0)
    det = build_detector(loaded).to(device).train()
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames]).to(device)
    opt = torch.optim.AdamW(det.parameters(), lr=1e-4)
    return det, batch, opt


def step_seconds(det, batch, opt, policy, steps: int) -> tuple[list[float], dict]:
    scaler = policy.grad_scaler()
    times, out = [], {}
    for _ in range(steps):
        t = time.perf_counter()
        out = train_step(det, batch, opt, policy, scaler)
        if batch.points.is_cuda:
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return times, {k: round(float(v.detach()), 4) for k, v in out.items() if k != "stats"}


def main() -> None:
    from aydiv_cli.model.amp import amp_policy

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--preset", default="synth-tiny")
    ap.add_argument("--variants", default="gcfat-sffa-vga,none-none-none")
    ap.add_argument("--steps", type=int, default=6, help="timed steps per block")
    ap.add_argument("--rounds", type=int, default=4, help="ABAB blocks")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    policies = {"float32": amp_policy(False, dev), "amp": amp_policy(True, dev)}
    for variant in args.variants.split(","):
        det, batch, opt = build(args.preset, variant, dev)
        for p in policies.values():  # warm-up of both paths
            step_seconds(det, batch, opt, p, 1)
        times = {k: [] for k in policies}
        losses = {}
        for _ in range(args.rounds):
            for k, p in policies.items():
                t, losses[k] = step_seconds(det, batch, opt, p, args.steps)
                times[k] += t
        med = {k: statistics.median(v) for k, v in times.items()}
        print(json.dumps({
            "bench": "amp_step", "preset": args.preset, "variant": variant,
            "device": args.device, "threads": torch.get_num_threads(),
            "amp_dtype": policies["amp"].name, "frames_per_step": batch.batch_size,
            "steps_each": len(times["float32"]),
            "float32_s_per_step": round(med["float32"], 4),
            "amp_s_per_step": round(med["amp"], 4),
            "amp_over_float32": round(med["amp"] / med["float32"], 3),
            "last_losses": losses,
        }), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
