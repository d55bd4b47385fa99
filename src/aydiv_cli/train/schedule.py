"""How long a run's schedule is, and sizing it to a time budget from a short probe.

`train.steps` (optimiser steps) is an alternative to `train.epochs`: the run then lasts
`steps` steps, `ceil(steps / steps_per_epoch)` epochs of which the last may be partial, and
the one-cycle (or cosine) schedule spans exactly those steps.

`aydiv train --max-minutes M` sizes `train.steps` so that the whole command, start-up and
annealing included, ends within the budget instead of being cut. The budget counts from
the process's start (`command_origin`: a fresh `aydiv train`, its imports included), or from
the command's body in an older process (a test running the command in-process). A probe
builds the run's trainer in a scratch folder under `--out` (timed: the real run builds it
again), times `PROBE_STEPS` training steps after one warm-up (reading and augmentation
included), one checkpoint save and one inference batch of the validation split (reading
and building its samples included; the metric is not timed).
`train.steps` is then the largest n with

    elapsed + set-up + n x s_per_step + validations(n) x val frames x s/frame
        + saves(n) x checkpoint_s  <=  SAFETY x 60 M

where elapsed is the budget already spent (imports, the preset, the probe), validations
are those `train.val.every` schedules for n steps, and saves the checkpoints the run writes
for n steps (last.pt and the `checkpoint.every` epoch file at each epoch end, best.pt after
a validation, the final save). The sized value is written into the run's preset (so
`--resume` continues the same schedule) and `--max-minutes` still stops the run, counted
from the same origin, if the machine slows down.

The probe's few steps run while the command is still starting (and, for runs started side
by side, while the others probe): they misjudge the step time both ways on the shared
2-core machine. Round 11's four 110-minute runs ended 13-26 minutes early where SAFETY
leaves 11; round 12's first start sized the full model at 3.0-3.3 s a step and then ran
at 4 s, on course to be cut by the budget before its one-cycle annealed.
So the trainer re-sizes once, inside the first epoch, before any checkpoint or validation:
after `RESIZE_AT` of the sized steps (at least `RESIZE_MIN_STEPS` timed, the run's first
step not counted) it puts its own mean step time into the same formula, with the budget
spent so far as `elapsed` and only the remaining steps timed, and rebuilds the lr schedule
for the new length at the current step (inside the warm-up, so the lr barely moves). A
change under `RESIZE_TOLERANCE` keeps the schedule. The machine can still slow down later
(round 12's full model went from 3.2 to 4.3 s a step within 30 minutes, on course to be cut
at 85 % of its schedule), so every `REFIT_EVERY` steps after that the run projects its end
from the mean of those steps (validations and saves behind it not counted again); if that
overruns the budget, the schedule is shortened to fit SAFETY of it again, at the current
step. The lr then drops to the shorter schedule's value at this step and anneals fully,
where the budget stop would have cut the one-cycle before its annealing.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from aydiv_cli.preset import loader
from aydiv_cli.preset.loader import LoadedPreset

PROBE_STEPS = 3
SAFETY = 0.9  # share of the budget the sized schedule plans for (timing noise)
RESIZE_AT = 0.05  # share of the sized schedule after which the trainer re-sizes it
RESIZE_MIN_STEPS = 20  # timed steps a re-size needs
RESIZE_TOLERANCE = 0.02  # a smaller relative change keeps the schedule
REFIT_EVERY = 50  # steps between the later looks at the budget (shortening only)
FRESH_PROCESS_S = 60.0  # a process younger than this at the command's start was started for it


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
    setup_s: float = 0.0  # building the trainer (caches, model, optimiser)
    checkpoint_s: float = 0.0  # one checkpoint save
    elapsed_s: float = 0.0  # budget spent when the probe ended (loading, the probe)


def _process_age() -> float | None:
    """Seconds since this process started (Linux /proc), or None where unknown."""
    try:
        stat = Path("/proc/self/stat").read_text()
        start_ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return uptime - start_ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def command_origin() -> float:
    """The `time.perf_counter()` value a command's budget counts from: the process's start
    when it started less than `FRESH_PROCESS_S` ago, else now."""
    now = time.perf_counter()
    age = _process_age()
    return now - age if age is not None and 0 <= age < FRESH_PROCESS_S else now


def _every(epochs: int, every: int) -> int:
    """Epoch ends out of `epochs` with epoch % every == 0 or the last one."""
    return epochs // every + (1 if epochs % every else 0)


def planned_seconds(cfg, probe: Probe, steps: int, done: int = 0, epochs_done: int = 0) -> float:
    """Wall seconds the command takes for a `steps` schedule of which `done` steps and
    `epochs_done` whole epochs (their validations and saves) are behind it (see the module
    docstring)."""
    epochs = math.ceil(steps / max(1, probe.steps_per_epoch))
    every, ck_every = cfg.val.every, max(1, cfg.checkpoint.every)
    vals = _every(epochs, every) if every and probe.val_frames else 0
    vals_done = epochs_done // every if every and probe.val_frames else 0
    saves = epochs + _every(epochs, ck_every) + vals + 1
    saves_done = epochs_done + epochs_done // ck_every + vals_done
    return (probe.elapsed_s + probe.setup_s + (steps - done) * probe.s_per_step
            + (vals - vals_done) * probe.val_frames * probe.infer_s_per_frame
            + (saves - saves_done) * probe.checkpoint_s)  # fmt: skip


def steps_for_budget(cfg, probe: Probe, minutes: float, done: int = 0, epochs_done: int = 0) -> int:
    """The largest `train.steps` whose whole command fits `SAFETY x minutes` (at least
    `done + 1`: `done` steps, `epochs_done` of them whole epochs, are behind the run)."""
    budget = SAFETY * 60.0 * minutes
    lo = done + 1
    hi = max(lo, done + int(budget / max(probe.s_per_step, 1e-9)))
    while lo < hi:  # planned_seconds grows with steps: bisect for the last that fits
        mid = (lo + hi + 1) // 2
        if planned_seconds(cfg, probe, mid, done, epochs_done) <= budget:
            lo = mid
        else:
            hi = mid - 1
    return lo


def with_steps(loaded: LoadedPreset, steps: int, source: str) -> LoadedPreset:
    """The preset with `train.steps` set."""
    resolved = loaded.resolved
    resolved = {**resolved, "train": {**resolved["train"], "steps": int(steps)}}
    return loader.load_resolved(resolved, source)


def probe(loaded: LoadedPreset, opts, out, origin: float | None = None, clock=time.perf_counter):
    """Time the run's set-up, training step, checkpoint and inference in a scratch run folder
    under opts.out; `elapsed_s` counts from `origin` (a `clock` value; None: the probe's
    start)."""
    import torch

    from aydiv_cli import startup_gc
    from aydiv_cli.model.batch import collate
    from aydiv_cli.train.distributed import init_distributed
    from aydiv_cli.train.engine import Trainer, TrainOptions, _Quiet

    scratch = Path(opts.out) / ".probe"
    shutil.rmtree(scratch, ignore_errors=True)
    began = clock()
    origin = began if origin is None else origin
    ctx = init_distributed(opts.device)
    try:
        popts = TrainOptions(out=scratch, cache_dir=opts.cache_dir, device=opts.device,
                             workers=0, json_mode=True, preset_ref=opts.preset_ref)  # fmt: skip
        t = Trainer(loaded, popts, _Quiet(), ctx)
        startup_gc.resume()  # the probed steps run as the training's will (Trainer.run)
        setup_s = clock() - began
        b = t.cfg.batch_size
        n = len(t.dataset)
        times = []
        for i in range(PROBE_STEPS + 1):
            start = clock()
            batch = collate([t.dataset[(0, (i * b + j) % n)] for j in range(b)])
            t._train_step(batch)
            times.append(clock() - start)
        start = clock()
        t._save()
        checkpoint_s = clock() - start
        infer_s, val_frames = 0.0, 0
        if t.val_cache is not None and len(t.val_cache):
            val_frames = len(t.val_cache)
            k = min(t.cfg.val.batch_size, val_frames)

            def val_batch():  # reading and building the samples, as validation does
                return collate([t.val_builder(t.val_cache[j]) for j in range(k)]).to(t.device)

            t.module.eval()
            with torch.no_grad():
                t.module.predict(val_batch())  # warm-up
                start = clock()
                t.module.predict(val_batch())
                infer_s = (clock() - start) / k
        if t.log is not None:
            t.log.close()
        return Probe(sorted(times[1:])[len(times[1:]) // 2], infer_s, t.steps_per_epoch,
                     val_frames, setup_s, checkpoint_s, clock() - origin)  # fmt: skip
    finally:
        ctx.close()
        shutil.rmtree(scratch, ignore_errors=True)


def size_to_budget(
    loaded: LoadedPreset, opts, out, minutes: float, origin: float | None = None
) -> tuple[LoadedPreset, Probe | None]:
    """The preset with `train.steps` sized to `minutes` from `origin` (a perf_counter value,
    default: `opts.budget_origin`; see the module docstring), and the probe it was sized
    from (None: not sized), which the trainer re-sizes from once warm."""
    import os

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        out.warn(f"--max-minutes {minutes:g} under torchrun: the schedule is not sized, the "
                 "run stops at the budget")  # fmt: skip
        return loaded, None
    out.info(f"--max-minutes {minutes:g}: probing {PROBE_STEPS} training steps to size the "
             "schedule")  # fmt: skip
    found = probe(loaded, opts, out, opts.budget_origin if origin is None else origin)
    steps = steps_for_budget(loaded.preset.train, found, minutes)
    out.info(
        f"  {found.s_per_step:.2f} s a step, {found.infer_s_per_frame:.2f} s a val frame, "
        f"{found.checkpoint_s:.2f} s a checkpoint, {found.setup_s:.1f} s set-up, "
        f"{found.elapsed_s:.1f} s spent -> train.steps={steps} "
        f"({steps / max(1, found.steps_per_epoch):.1f} epochs)"
    )
    return with_steps(loaded, steps, budget_source(opts)), found


def budget_source(opts) -> str:
    """What a budget-sized preset says it came from."""
    return f"{opts.preset_ref or 'the preset'} with --max-minutes"


def warm_probe(probe: Probe, s_per_step: float, elapsed_s: float) -> Probe:
    """The sizing probe with a run's own mean step time and the budget it has spent (its
    set-up is behind it)."""
    return dataclasses.replace(probe, s_per_step=s_per_step, setup_s=0.0, elapsed_s=elapsed_s)
