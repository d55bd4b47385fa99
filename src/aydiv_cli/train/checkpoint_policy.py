"""Checkpoint policy of the training engine: which run directory may be trained or resumed,
what a checkpoint holds, when it is written (last.pt always, epoch files every
`train.checkpoint.every` epochs, keep-N pruning, best.pt on a better validation), and how a
run is restored from it (`aydiv_cli.model.checkpoints` holds the file format).
"""

from __future__ import annotations

from typing import Any

from aydiv_cli.checkpoint import rng_state, save_checkpoint, set_rng_state
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.model import checkpoints as C
from aydiv_cli.preset import loader
from aydiv_cli.train.progress import _Means


class CheckpointPolicy:
    """Mixin of `engine.Trainer`: its run directory and checkpoints."""

    def _check_run_dir(self) -> None:
        run, last = self.run_dir, self.run_dir.last_checkpoint
        if self.opts.resume:
            if not last.is_file():
                raise DataError(f"{run.path}: nothing to resume (no {last.relative_to(run.path)})")
            stored = loader.load_run(run)
            if stored.hash != self.loaded.hash:
                keys = loader.differing_keys(stored.resolved, self.loaded.resolved)
                raise UsageError(
                    f"{run.path}: the run was trained with a different preset (differs in "
                    f"{', '.join(keys[:5]) or 'its hash'}); resume with the run's own preset "
                    "(drop --preset/--set) or train into a new --out"
                )
        elif last.is_file():
            raise UsageError(
                f"{run.path} already holds a run ({last.relative_to(run.path)}); continue it "
                "with --resume, or choose another --out"
            )

    def _restore(self) -> None:
        path = self.run_dir.last_checkpoint
        ckpt = C.read(path, resume=True)
        C.load_model_state(self.module, ckpt, path, self.loaded.preset, self.loaded.preset.model)
        try:
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.scheduler.load_state_dict(ckpt["scheduler"])
            if self.scaler is not None and ckpt.get("scaler"):
                self.scaler.load_state_dict(ckpt["scaler"])
        except (KeyError, ValueError, RuntimeError) as e:
            raise DataError(f"{path}: optimiser / scheduler state does not fit ({e})") from None
        self.epoch, self.step = int(ckpt["epoch"]), int(ckpt["step"])
        self.global_step = int(ckpt["global_step"])
        self.val_pending = bool(ckpt.get("val_pending", False))
        self.best, self.last_val = ckpt.get("best"), ckpt.get("last_val")
        self.nonfinite = int(ckpt.get("nonfinite", 0))
        self.skipped = int(ckpt.get("skipped", 0))
        self.window = _Means(ckpt.get("log_window"))
        self.epoch_means = _Means(ckpt.get("log_epoch"))
        if ckpt.get("rng"):
            set_rng_state(ckpt["rng"])

    def _state(self) -> dict[str, Any]:
        p = self.loaded.preset
        return {
            "format": C.FORMAT,
            "model": self.module.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict() if self.scaler is not None else None,
            "epoch": self.epoch,
            "step": self.step,
            "global_step": self.global_step,
            "val_pending": self.val_pending,
            "best": self.best,
            "last_val": self.last_val,
            "nonfinite": self.nonfinite,
            "skipped": self.skipped,
            "log_window": self.window.state(),
            "log_epoch": self.epoch_means.state(),
            "rng": rng_state(),
            "preset": p.name,
            "preset_hash": self.loaded.hash,
            "stages": C.stages_of(p.model),
            "classes": self.classes,
            "world_size": self.ctx.world,
        }

    def _save(self, epoch_file: bool = False, best: bool = False) -> None:
        if not self.ctx.is_main:
            return
        state = self._state()
        ck = self.run_dir.checkpoints
        save_checkpoint(self.run_dir.last_checkpoint, state)
        if epoch_file:
            save_checkpoint(C.epoch_file(ck, self.epoch), state)
            C.prune(ck, self.cfg.checkpoint.keep)
        if best:
            save_checkpoint(self.run_dir.best_checkpoint, state)

    def _epoch_due(self) -> bool:
        every = self.cfg.checkpoint.every
        return self.epoch % every == 0 or self.epoch == self.epochs
