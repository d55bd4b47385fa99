"""Progress and logging of the training engine: running means of the loss terms and stats
(kept in checkpoints, so a resumed run logs as if uninterrupted), their reduction over
processes, the metrics.jsonl records of each window and epoch, the progress-bar status, and
the silent console of non-zero ranks.
"""

from __future__ import annotations

from typing import Any

import torch

from aydiv_cli.console import Output
from aydiv_cli.train.optim import base_lr


class _Quiet(Output):
    """What non-zero ranks print: nothing."""

    quiet = True

    def __init__(self):
        super().__init__(json_mode=True)

    def info(self, message: str) -> None:
        pass

    def warn(self, message: str) -> None:
        pass


class _Means:
    """Running sums of named values (loss terms, stats) and frame counts; plain data."""

    def __init__(self, state: dict | None = None):
        state = state or {}
        self.sums: dict[str, float] = dict(state.get("sums", {}))
        self.count = int(state.get("count", 0))
        self.frames = int(state.get("frames", 0))
        self.seconds = float(state.get("seconds", 0.0))

    def add(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1

    def tick(self, frames: int, seconds: float) -> None:
        self.frames += frames
        self.seconds += seconds

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def means(self) -> dict[str, float]:
        return {k: v / max(1, self.count) for k, v in self.sums.items()}

    def state(self) -> dict:
        return {
            "sums": dict(self.sums),
            "count": self.count,
            "frames": self.frames,
            "seconds": self.seconds,
        }


class Progress:
    """Mixin of `engine.Trainer`: what it logs and shows."""

    def _reduced_means(self, means: _Means) -> dict[str, float]:
        m = means.means()
        if not self.ctx.distributed or not m:
            return m
        keys = sorted(m)
        t = torch.tensor([m[k] for k in keys], dtype=torch.float64, device=self._comm())
        torch.distributed.all_reduce(t)
        return dict(zip(keys, (t / self.ctx.world).tolist(), strict=True))

    def _split(self, m: dict[str, float]) -> dict[str, Any]:
        loss = {k: round(v, 6) for k, v in m.items() if "/" not in k and k != "grad_norm"}
        stats = {k.split("/", 1)[1]: round(v, 6) for k, v in m.items() if k.startswith("stats/")}
        return {"loss": loss, "stats": stats, "grad_norm": round(m.get("grad_norm", 0.0), 6)}

    def _log_window(self) -> None:
        m = self._reduced_means(self.window)
        if self.log is not None and self.window.count:
            self.log.write(
                "step", epoch=self.epoch + 1, step=self.step, global_step=self.global_step,
                lr=base_lr(self.optimizer),
                frames_per_s=round(self.window.frames_per_s, 3), **self._split(m),
                **self._gpu_memory(),
            )  # fmt: skip
        self._last_loss = m.get("total", getattr(self, "_last_loss", None))
        self.window = _Means()

    def _status(self) -> str:
        loss = getattr(self, "_last_loss", None)
        lr = base_lr(self.optimizer)
        return (f"loss {loss:.3f} " if loss is not None else "") + f"lr {lr:.2e}"
