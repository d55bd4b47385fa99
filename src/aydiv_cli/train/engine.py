"""The training engine behind `aydiv train`: the loop (this module); its checkpoint policy
(`checkpoint_policy`), validation (`validation`) and progress / logging (`progress`).

    summary = train(loaded_preset, TrainOptions(out=Path("runs/x"), cache_dir=...), Output())

One step: read a global batch (each process its slice, `data.dataset.EpochBatchSampler`),
forward, backward (DDP averages gradients), clip, and either step the optimiser or — when
the loss or the gradient is not finite on any process — skip the update (the batch is still
consumed and the schedule advances), warn, and abort after `train.max_nonfinite` such steps
in a row. Before each step the torch RNG is reseeded from (seed, rank, global step), so
dropout and RoI sampling do not depend on what ran before (validation, a resume).

Stopping and resuming. The position is (epoch, batch in epoch); `checkpoints/last.pt` is
written at the end of every epoch and whenever the run stops early: Ctrl-C / SIGTERM (the
current step finishes first; a second Ctrl-C stops at once), `--max-steps`,
`--max-minutes`. `--resume` restores model, optimiser, scheduler, AMP scaler, position,
best-so-far, the log's running means and RNG states, and the sampler skips the batches
already done, so an interrupted run continues exactly as if it had not stopped. Validation
interrupted by Ctrl-C is marked pending and runs first on resume.

Validation runs every `train.val.every` epochs and after the last one, on the preset's eval
split with the preset's metric (`aydiv_cli.metrics`); `checkpoints/best.pt` keeps the best
value of `train.val.metric` (default: the metric's headline, higher is better).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from aydiv_cli import evaluate as M
from aydiv_cli import procs, startup_gc
from aydiv_cli.cache import FrameCache
from aydiv_cli.console import Output
from aydiv_cli.convert import ensure_split
from aydiv_cli.data.augment import Augmenter, check_region
from aydiv_cli.data.dataset import EpochBatchSampler, TrainDataset, worker_init
from aydiv_cli.data.gtdb import ensure_database
from aydiv_cli.environment import write_run_record
from aydiv_cli.errors import AydivError, UsageError
from aydiv_cli.model.amp import amp_policy
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset.loader import LoadedPreset
from aydiv_cli.rundir import RunDir
from aydiv_cli.train import schedule as S
from aydiv_cli.train.checkpoint_policy import CheckpointPolicy
from aydiv_cli.train.distributed import DistContext, init_distributed
from aydiv_cli.train.logging import RunLog
from aydiv_cli.train.optim import build_optimizer, build_scheduler, param_groups
from aydiv_cli.train.progress import Progress, _Means, _Quiet
from aydiv_cli.train.validation import Validation

__all__ = ["TrainOptions", "TrainSummary", "TrainingDiverged", "train"]


class TrainingDiverged(AydivError):
    """Too many non-finite losses in a row (exit 1)."""

    exit_code = 1


@dataclass
class TrainOptions:
    out: Path
    cache_dir: Path
    resume: bool = False
    device: str = "auto"
    workers: int = 2
    max_steps: int | None = None  # stop (resumable) once this many steps are done in total
    max_minutes: float | None = None  # stop (resumable) after this much training time
    #: perf_counter value --max-minutes counts from (the command's start); None: the loop's
    budget_origin: float | None = None
    json_mode: bool = False
    preset_ref: str | None = None
    #: the probe `--max-minutes` sized train.steps from: the run re-sizes once warm, then
    #: shortens its schedule should it overrun
    budget_probe: S.Probe | None = None
    #: test hook, called before each step with (rank, global_step, frame ids of this rank)
    on_batch: Callable[[int, int, list[str]], None] | None = None


@dataclass
class TrainSummary:
    run: str
    preset: str
    preset_hash: str
    stopped: str  # completed | max_steps | budget | interrupted
    epoch: int  # epochs completed
    step: int  # batches done in the current epoch
    global_step: int
    steps_per_epoch: int
    epochs: int
    seconds: float
    frames: int
    skipped_steps: int
    last_checkpoint: str
    best: dict | None
    last_val: dict | None
    world_size: int
    rank: int = 0
    total_steps: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in ("extra", "rank")}
        d["frames_per_s"] = round(self.frames_per_s, 3)
        d.update(self.extra)
        return d


StopSignal = procs.StopRequest  # SIGINT / SIGTERM -> a stop at the next step boundary


def step_seed(seed: int, rank: int, global_step: int) -> int:
    return int(np.random.SeedSequence([seed, rank, global_step]).generate_state(1)[0])


def _loss_terms(out: dict) -> dict[str, torch.Tensor]:
    return {k: v for k, v in out.items() if k != "stats" and isinstance(v, torch.Tensor)}


def train(loaded: LoadedPreset, opts: TrainOptions, out: Output) -> TrainSummary:
    ctx = init_distributed(opts.device)
    try:
        return Trainer(loaded, opts, out if ctx.is_main else _Quiet(), ctx).run()
    finally:
        ctx.close()


class Trainer(CheckpointPolicy, Validation, Progress):
    """The loop; checkpoint policy, validation and progress come from their mixins."""

    def __init__(self, loaded: LoadedPreset, opts: TrainOptions, out: Output, ctx: DistContext):
        self.loaded, self.opts, self.out, self.ctx = loaded, opts, out, ctx
        p = loaded.preset
        if p.model is None:
            raise UsageError(f"preset {p.name} has no model section: nothing to train")
        self.cfg = p.train
        self.classes = list(p.dataset.classes)
        self.device = ctx.device
        self.run_dir = RunDir(Path(opts.out))
        if self.cfg.batch_size % ctx.world:
            raise UsageError(
                f"train.batch_size {self.cfg.batch_size} does not divide by the "
                f"{ctx.world} processes"
            )
        if self.cfg.sync_bn and ctx.distributed and self.device.type != "cuda":
            raise UsageError("train.sync_bn needs CUDA (SyncBatchNorm has no CPU kernel)")
        self._check_run_dir()

        # data (rank 0 creates caches / the GT database first, the others then open them)
        self.train_cache = self._collective(lambda: self._cache(p.dataset.splits.train))
        self.val_cache = None
        if self.cfg.val.every:
            split = M.resolve_split(loaded, self.cfg.val.split or p.eval.split)
            self.val_cache = self._collective(lambda: self._cache(split))
        n = len(self.train_cache)
        self.steps_per_epoch = n // self.cfg.batch_size
        if self.steps_per_epoch == 0:
            raise UsageError(
                f"train.batch_size {self.cfg.batch_size} exceeds the {n} frames of "
                f"{self.train_cache.path}"
            )
        torch.manual_seed(self.cfg.seed)  # model initialisation, identical on every rank
        self.model = build_detector(loaded).to(self.device)
        uses_images = self.model.image_backbone is not None
        check_region(p.augment, uses_images)
        self.builder = SampleBuilder.for_split(loaded, self.opts.cache_dir, p.dataset.splits.train)
        self.val_builder = None
        if self.val_cache is not None:
            self.val_builder = SampleBuilder.for_split(
                loaded, self.opts.cache_dir, self.val_cache.path.name
            )
        point_range = p.model.voxel.point_range
        augmenter = None
        if p.augment.enabled:
            db = None
            if p.augment.gt_sampling.enabled:
                db = self._collective(lambda: ensure_database(self.train_cache, self.out))
            augmenter = Augmenter(p.augment, self.classes, point_range, db)
        self.dataset = TrainDataset(
            self.train_cache, self.builder, augmenter, self.cfg.seed, point_range
        )

        if self.cfg.sync_bn and ctx.distributed:
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.module = self.model
        trainable = [(n, q) for n, q in self.model.named_parameters() if q.requires_grad]
        self.params = [q for _, q in trainable]
        self.optimizer = build_optimizer(param_groups(trainable, self.cfg), self.cfg)
        self._build_schedule()
        self.precision = amp_policy(self.cfg.amp, self.device)
        self.scaler = self.precision.grad_scaler()
        if ctx.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.model = DDP(
                self.model,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=self.cfg.find_unused_parameters,
            )

        # position and bookkeeping
        self.epoch, self.step, self.global_step = 0, 0, 0
        self.val_pending = False
        self.best: dict | None = None
        self.last_val: dict | None = None
        self.nonfinite = 0
        self.skipped = 0
        self.window, self.epoch_means = _Means(), _Means()
        # keep inside --max-minutes (a probe without a budget has nothing to fit)
        fits = not opts.resume and opts.max_minutes is not None
        self.fit_from = opts.budget_probe if fits else None
        self.warm_fitted = False  # the first-epoch re-size is behind the run
        self.timed_steps, self.timed_s = 0, 0.0  # timed since the last look at the budget
        resume_step = None
        if opts.resume:
            self._restore()
            resume_step = self.global_step
        self.log = None
        if ctx.is_main:
            if not opts.resume:
                self.run_dir.write_preset(loaded)
            write_run_record(self.run_dir.path, cache_dir=opts.cache_dir)  # run.json
            tb = self.run_dir.path / "tensorboard"
            self.log = RunLog(self.run_dir.log_file, tb, resume_step)

    # -- set-up helpers ---------------------------------------------------------------------

    def _collective(self, fn):
        """Run `fn` on rank 0 first (it may create files), then on the others."""
        result = fn() if self.ctx.is_main else None
        self.ctx.barrier()
        if not self.ctx.is_main:
            result = fn()
        return result

    def _cache(self, split: str) -> FrameCache:
        return ensure_split(self.loaded, self.opts.cache_dir, split, self.out, self.opts.preset_ref)

    # -- the loop ---------------------------------------------------------------------------

    def run(self) -> TrainSummary:
        startup_gc.resume()  # set-up done (`aydiv train` paused the collector for it)
        cfg, ctx, out = self.cfg, self.ctx, self.out
        started = time.perf_counter()
        frames_done = 0
        stopped = "completed"
        B = cfg.batch_size
        if self.log is not None:
            self.log.write(
                "event", event="resume" if self.opts.resume else "start",
                global_step=self.global_step, epoch=self.epoch, step=self.step,
                world_size=ctx.world, device=str(self.device), precision=self.precision.name,
                steps_per_epoch=self.steps_per_epoch, total_steps=self.total_steps,
            )  # fmt: skip
        if self.opts.resume:
            out.info(
                f"resuming {self.run_dir.path} at epoch {self.epoch + 1}, batch {self.step} "
                f"(step {self.global_step} of {self.total_steps})"
            )
        with StopSignal() as stop:
            self.stop = stop
            if self.val_pending and not self._validate():
                self._save()
                return self._finish("interrupted", started, frames_done)
            while self.epoch < self.epochs:
                if self._stop_reason(started):
                    break
                sampler = EpochBatchSampler(
                    len(self.dataset), B, cfg.seed, self.epoch, ctx.rank, ctx.world, self.step
                )
                loader = DataLoader(
                    self.dataset,
                    batch_sampler=sampler,
                    collate_fn=collate,
                    num_workers=self.opts.workers,
                    worker_init_fn=worker_init if self.opts.workers else None,
                    pin_memory=self.device.type == "cuda",
                    prefetch_factor=2 if self.opts.workers else None,
                )
                first = self.step  # of this bar: a resumed epoch starts inside
                with out.progress(*self._epoch_bar(first), "frames") as bar:
                    t_last = time.perf_counter()
                    for batch in loader:
                        self._train_step(batch)
                        now = time.perf_counter()
                        for means in (self.window, self.epoch_means):
                            means.tick(B, now - t_last)  # reading + computing
                        frames_done += B
                        self.step += 1
                        self.global_step += 1
                        if self.fit_from is not None and self._fit_budget(now - t_last, started):
                            title, total = self._epoch_bar(first)  # the re-sized schedule's
                            bar.update(description=title, total=total)
                        t_last = now
                        end_of_epoch = self.step == self._epoch_len()
                        if self.global_step % cfg.log_every == 0 or end_of_epoch:
                            self._log_window()
                        bar.advance(B, status=self._status())
                        if end_of_epoch:
                            break
                        if self._stop_reason(started):
                            break
                    del loader
                if self.step < self._epoch_len():  # stopped inside the epoch
                    stopped = self._stop_reason(started) or "interrupted"
                    self._save()
                    break
                self._end_epoch()
                if self.val_pending and not self._validate():
                    stopped = "interrupted"  # the epoch is done; its validation stays pending
                    self._save(epoch_file=self._epoch_due())
                    break
                self._save(epoch_file=self._epoch_due())
            else:
                stopped = "completed"
            if stopped == "completed" and self.epoch < self.epochs:
                stopped = self._stop_reason(started) or "interrupted"
                self._save()
        return self._finish(stopped, started, frames_done)

    def _fit_budget(self, seconds: float, started: float) -> bool:
        """Keep the `--max-minutes` schedule inside the budget from this run's own step
        times (`seconds`: the step just done; the run's first is not timed): once in the
        first epoch, re-size it either way; then every `REFIT_EVERY` steps, shorten it if
        it would overrun. See `schedule`'s docstring. True when the schedule changed."""
        if self.global_step > 1:
            self.timed_steps += 1
            self.timed_s += seconds
        n = self.timed_steps
        if not self.warm_fitted:
            due = max(S.RESIZE_MIN_STEPS, round(S.RESIZE_AT * self.total_steps))
            if n < due and self.step < self._epoch_len():
                return False
            self.warm_fitted = True
            if n >= S.RESIZE_MIN_STEPS:  # else the first epoch is too short to time
                return self._refit(n, started, warm=True)
        elif n >= S.REFIT_EVERY:
            return self._refit(n, started, warm=False)
        return False

    def _refit(self, n: int, started: float, warm: bool) -> bool:
        """Re-size from the mean of the `n` steps timed since the last look (`warm`: the
        first-epoch re-size, either way; else only a shortening, if the run would overrun).
        True when the schedule changed."""
        assert self.fit_from is not None and self.opts.max_minutes is not None
        origin = started if self.opts.budget_origin is None else self.opts.budget_origin
        s_step = self.timed_s / n
        self.timed_steps, self.timed_s = 0, 0.0
        probe = S.warm_probe(self.fit_from, s_step, time.perf_counter() - origin)
        before, at = self.total_steps, (self.global_step, self.epoch)
        minutes = self.opts.max_minutes
        if not warm and S.planned_seconds(self.cfg, probe, before, *at) <= 60.0 * minutes:
            return False  # on course
        steps = S.steps_for_budget(self.cfg, probe, minutes, *at)
        kept = abs(steps - before) < S.RESIZE_TOLERANCE * before if warm else steps >= before
        if self.log is not None:
            self.log.write(
                "event", event="resize", reason="warm" if warm else "overrun",
                global_step=self.global_step, timed_steps=n, s_per_step=round(s_step, 4),
                probe_s_per_step=round(self.fit_from.s_per_step, 4),
                total_steps_before=before, total_steps=before if kept else steps,
            )  # fmt: skip
        why = "" if warm else ", on course to overrun the budget"
        self.out.info(
            f"  {s_step:.2f} s a step over {n} steps (the probe: {self.fit_from.s_per_step:.2f}"
            f"{why}) -> "
            + (f"train.steps={before} kept" if kept else f"train.steps={steps} (was {before})")
        )
        if kept:
            return False
        self.loaded = S.with_steps(self.loaded, steps, S.budget_source(self.opts))
        self.cfg = self.loaded.preset.train
        self._build_schedule()
        self.scheduler.last_epoch = self.global_step - 1  # the new schedule, at this step
        self._step_scheduler()
        if self.ctx.is_main:
            self.run_dir.write_preset(self.loaded)  # --resume continues the new schedule
        return True

    def _build_schedule(self) -> None:
        """The run's length (train.steps or epochs) and its lr scheduler, from self.cfg."""
        self.total_steps = S.total_steps(self.cfg, self.steps_per_epoch)
        self.epochs = S.num_epochs(self.cfg, self.steps_per_epoch)
        self.scheduler = build_scheduler(self.optimizer, self.cfg, self.total_steps)

    def _step_scheduler(self) -> None:
        """One scheduler step where no optimiser step preceded it (torch would warn)."""
        with warnings.catch_warnings():  # "scheduler.step() before optimizer.step()"
            warnings.simplefilter("ignore", UserWarning)
            self.scheduler.step()

    def _epoch_bar(self, first: int) -> tuple[str, int]:
        """The epoch's progress title and the frames from its step `first` to its end."""
        frames = (self._epoch_len() - first) * self.cfg.batch_size
        return f"epoch {self.epoch + 1}/{self.epochs}", frames

    def _epoch_len(self) -> int:
        """Steps of the current epoch (the last one of a `train.steps` run may be partial)."""
        return S.epoch_steps(self.cfg, self.steps_per_epoch, self.epoch)

    def _stop_reason(self, started: float) -> str | None:
        """Why to stop now (the same answer on every rank), or None."""
        reason = None
        origin = started if self.opts.budget_origin is None else self.opts.budget_origin
        if self.stop.requested:
            reason = "interrupted"
        elif self.opts.max_steps is not None and self.global_step >= self.opts.max_steps:
            reason = "max_steps"
        elif (
            self.opts.max_minutes is not None
            and time.perf_counter() - origin >= 60.0 * self.opts.max_minutes
        ):
            reason = "budget"
        codes = {None: 0, "budget": 1, "max_steps": 2, "interrupted": 3}
        if self.ctx.distributed:
            t = torch.tensor([codes[reason]], dtype=torch.float64, device=self._comm())
            torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
            reason = {v: k for k, v in codes.items()}[int(t.item())]
        return reason

    def _comm(self) -> torch.device:
        backend = torch.distributed.get_backend() if self.ctx.distributed else "gloo"
        return self.device if backend == "nccl" else torch.device("cpu")

    def _train_step(self, batch) -> None:
        cfg, ctx = self.cfg, self.ctx
        if self.opts.on_batch is not None:
            self.opts.on_batch(ctx.rank, self.global_step, list(batch.frame_ids))
        torch.manual_seed(step_seed(cfg.seed, ctx.rank, self.global_step))
        self.model.train()
        batch = batch.to(self.device)
        with self.precision.autocast():
            out = self.model(batch)
        terms = _loss_terms(out)
        loss = terms["total"]
        stacked = torch.stack([v.detach().float() for v in terms.values()])
        loss_finite = bool(torch.isfinite(stacked).all())
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            loss.backward()
        clip = cfg.grad_clip if cfg.grad_clip > 0 else math.inf
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, clip)
        grad_finite = bool(torch.isfinite(grad_norm))
        all_loss_finite, all_grad_finite = ctx.all_flags(loss_finite, grad_finite)
        if not all_loss_finite or (self.scaler is None and not all_grad_finite):
            self._skip(terms, batch.frame_ids, "loss" if not all_loss_finite else "gradient")
            if self.scaler is not None:
                self.scaler.update()
            self._step_scheduler()
            return
        else:
            if self.scaler is not None:
                self.scaler.step(self.optimizer)  # skips by itself on AMP gradient overflow
                self.scaler.update()
            else:
                self.optimizer.step()
            self.nonfinite = 0
            values = {k: float(v.detach()) for k, v in terms.items()}
            values.update({f"stats/{k}": float(v) for k, v in out.get("stats", {}).items()})
            if grad_finite:  # (an AMP overflow step: the scaler skipped it and backs off)
                values["grad_norm"] = float(grad_norm)
            self.window.add(values)
            self.epoch_means.add(values)
        self.scheduler.step()

    def _skip(self, terms, frame_ids, what: str) -> None:
        self.nonfinite += 1
        self.skipped += 1
        bad = ", ".join(
            f"{k}={float(v.detach()):g}" for k, v in terms.items() if not torch.isfinite(v).all()
        )
        frames = [f for ids in self.ctx.gather_objects(list(frame_ids)) for f in ids]
        shown = ", ".join(frames[:4]) + (", ..." if len(frames) > 4 else "")
        where = f"step {self.global_step + 1} (epoch {self.epoch + 1})"
        msg = f"{where}: non-finite {what} ({bad or 'gradient norm'}) on frames {shown}"
        self.out.warn(f"{msg}; update skipped ({self.nonfinite} in a row)")
        if self.log is not None:
            self.log.write("event", event="skip", global_step=self.global_step + 1,
                           what=what, terms=bad, frames=frames)  # fmt: skip
        if self.nonfinite >= self.cfg.max_nonfinite:
            last = self.run_dir.last_checkpoint
            kept = f"{last} holds the last saved state" if last.is_file() else "no checkpoint yet"
            raise TrainingDiverged(
                f"training diverged: {self.nonfinite} non-finite losses in a row "
                f"(train.max_nonfinite); last at {msg}. Lower train.optimizer.lr or check those "
                f"frames; {kept}"
            )

    def _gpu_memory(self) -> dict[str, float]:
        """Peak CUDA memory allocated by this process so far (nothing on the CPU)."""
        if self.device.type != "cuda":
            return {}
        return {"gpu_mem_peak_mb": round(torch.cuda.max_memory_allocated(self.device) / 2**20, 1)}

    def _end_epoch(self) -> None:
        m = self._reduced_means(self.epoch_means)
        frames, seconds = self.epoch_means.frames, self.epoch_means.seconds
        self.epoch += 1
        self.step = 0
        if self.log is not None:
            self.log.write("epoch", epoch=self.epoch, global_step=self.global_step,
                           seconds=round(seconds, 3), frames=frames,
                           frames_per_s=round(frames / max(seconds, 1e-9), 3),
                           **self._split(m))  # fmt: skip
        if not self.opts.json_mode:
            total = m.get("total", float("nan"))
            self.out.info(
                f"epoch {self.epoch}/{self.epochs}: loss {total:.4f}, "
                f"{frames / max(seconds, 1e-9):.1f} frames/s, {seconds:.0f} s"
            )
        self.epoch_means = _Means()
        every = self.cfg.val.every
        self.val_pending = bool(
            self.val_cache is not None and every and
            (self.epoch % every == 0 or self.epoch == self.epochs)
        )  # fmt: skip

    def _finish(self, stopped: str, started: float, frames: int) -> TrainSummary:
        if self.log is not None:
            self.log.write("event", event="stop", reason=stopped, global_step=self.global_step,
                           epoch=self.epoch, step=self.step)  # fmt: skip
            self.log.close()
        self.ctx.barrier()
        return TrainSummary(
            run=str(self.run_dir.path),
            preset=self.loaded.preset.name,
            preset_hash=self.loaded.hash,
            stopped=stopped,
            epoch=self.epoch,
            step=self.step,
            global_step=self.global_step,
            steps_per_epoch=self.steps_per_epoch,
            epochs=self.epochs,
            seconds=time.perf_counter() - started,
            frames=frames,
            skipped_steps=self.skipped,
            last_checkpoint=str(self.run_dir.last_checkpoint),
            best=self.best,
            last_val=self.last_val,
            world_size=self.ctx.world,
            rank=self.ctx.rank,
            total_steps=self.total_steps,
            extra={"precision": self.precision.name, **self._gpu_memory()},
        )
