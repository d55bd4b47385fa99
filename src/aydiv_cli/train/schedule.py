"""How long a run's schedule is, and sizing it to a time budget from a short probe.

`train.steps` (optimiser steps) is an alternative to `train.epochs`: the run then lasts
`steps` steps, `ceil(steps / steps_per_epoch)` epochs of which the last may be partial, and
the one-cycle (or cosine) schedule spans exactly those steps.

`aydiv train --max-minutes M` sizes `train.steps` so that the whole schedule, annealing
included, ends within the budget instead of being cut: a probe builds the run's trainer in
a scratch folder under `--out`, times `PROBE_STEPS` training steps after one warm-up
(reading and augmentation included) and one inference batch of the validation split, and

    steps = floor(SAFETY * (60 M - validations x val frames x s/frame) / s_per_step)

where the validations are those that `train.val.every` schedules for that many steps (one
fixed-point pass: the count is taken at the first estimate). The sized value is written into
the run's preset (so `--resume` continues the same schedule) and `--max-minutes` still stops
the run if the machine slows down.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from aydiv_cli.preset import loader
from aydiv_cli.preset.loader import LoadedPreset

PROBE_STEPS = 3
SAFETY = 0.9  # share of the budget the sized schedule plans for (timing noise, checkpoints)


def total_steps(cfg, steps_per_epoch: int) -> int:
    """Optimiser steps of the run: `train.steps`, else epochs x steps per epoch."""
    return int(cfg.steps) if cfg.steps else int(cfg.epochs) * int(steps_per_epoch)


def num_epochs(cfg, steps_per_epoch: int) -> int:
    """Epochs the run starts (the last one partial when `train.steps` is not a multiple)."""
    return math.ceil(total_steps(cfg, steps_per_epoch) / max(1, int(steps_per_epoch)))


def epoch_steps(cfg, steps_per_epoch: int, epoch: int) -> int:
    """Steps of epoch `epoch` (0-based): a full epoch, or what is left of the schedule."""
    return max(0, min(int(steps_per_epoch), total_steps(cfg, steps_per_epoch) -
                      epoch * int(steps_per_epoch)))  # fmt: skip


@dataclass
class Probe:
    s_per_step: float
    infer_s_per_frame: float
    steps_per_epoch: int
    val_frames: int


def steps_for_budget(cfg, probe: Probe, minutes: float) -> int:
    """`train.steps` whose whole schedule, its validations included, fits `minutes`."""
    budget = SAFETY * 60.0 * minutes

    def validations(steps: int) -> int:
        every = cfg.val.every
        if not every or not probe.val_frames:
            return 0
        epochs = math.ceil(steps / max(1, probe.steps_per_epoch))
        return epochs // every + (1 if epochs % every else 0)

    val_s = probe.val_frames * probe.infer_s_per_frame
    steps = int(budget / max(probe.s_per_step, 1e-9))
    steps = int((budget - validations(steps) * val_s) / max(probe.s_per_step, 1e-9))
    return max(1, steps)


def with_steps(loaded: LoadedPreset, steps: int, source: str) -> LoadedPreset:
    """The preset with `train.steps` set."""
    resolved = loaded.resolved
    resolved = {**resolved, "train": {**resolved["train"], "steps": int(steps)}}
    return loader.load_resolved(resolved, source)


def probe(loaded: LoadedPreset, opts, out) -> Probe:
    """Time the run's training step and inference in a scratch run folder under opts.out."""
    import torch

    from aydiv_cli.model.batch import collate
    from aydiv_cli.train.distributed import init_distributed
    from aydiv_cli.train.engine import Trainer, TrainOptions, _Quiet

    scratch = Path(opts.out) / ".probe"
    shutil.rmtree(scratch, ignore_errors=True)
    ctx = init_distributed(opts.device)
    try:
        popts = TrainOptions(out=scratch, cache_dir=opts.cache_dir, device=opts.device,
                             workers=0, json_mode=True, preset_ref=opts.preset_ref)  # fmt: skip
        t = Trainer(loaded, popts, _Quiet(), ctx)
        b = t.cfg.batch_size
        n = len(t.dataset)
        times = []
        for i in range(PROBE_STEPS + 1):
            start = time.perf_counter()
            batch = collate([t.dataset[(0, (i * b + j) % n)] for j in range(b)])
            t._train_step(batch)
            times.append(time.perf_counter() - start)
        infer_s, val_frames = 0.0, 0
        if t.val_cache is not None and len(t.val_cache):
            val_frames = len(t.val_cache)
            k = min(t.cfg.val.batch_size, val_frames)
            vb = collate([t.val_builder(t.val_cache[j]) for j in range(k)]).to(t.device)
            t.module.eval()
            with torch.no_grad():
                t.module.predict(vb)  # warm-up
                start = time.perf_counter()
                t.module.predict(vb)
                infer_s = (time.perf_counter() - start) / k
        if t.log is not None:
            t.log.close()
        return Probe(sorted(times[1:])[len(times[1:]) // 2], infer_s, t.steps_per_epoch,
                     val_frames)  # fmt: skip
    finally:
        ctx.close()
        shutil.rmtree(scratch, ignore_errors=True)


def size_to_budget(loaded: LoadedPreset, opts, out, minutes: float) -> LoadedPreset:
    """The preset with `train.steps` sized to `minutes` (see the module docstring)."""
    import os

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        out.warn(f"--max-minutes {minutes:g} under torchrun: the schedule is not sized, the "
                 "run stops at the budget")  # fmt: skip
        return loaded
    out.info(f"--max-minutes {minutes:g}: probing {PROBE_STEPS} training steps to size the "
             "schedule")  # fmt: skip
    found = probe(loaded, opts, out)
    steps = steps_for_budget(loaded.preset.train, found, minutes)
    out.info(
        f"  {found.s_per_step:.2f} s a step, {found.infer_s_per_frame:.2f} s a val frame -> "
        f"train.steps={steps} ({steps / max(1, found.steps_per_epoch):.1f} epochs)"
    )
    return with_steps(loaded, steps, f"{opts.preset_ref or 'the preset'} with --max-minutes")
