"""What the benchmarks share: timing a call, and sizing a training schedule to a budget."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch

#: benchmark variants: the preset's AYDIV model, and LiDAR-only (the same model without
#: image backbone, SFFA and roi_fusion)
VARIANTS = {
    "full": [],
    "lidar": [
        "model.image_backbone.name=none",
        "model.fusion.name=none",
        "model.roi_fusion.name=none",
    ],
}


def best_time(fn: Callable[[], Any], device: str, repeat: int) -> tuple[float, Any]:
    """Seconds of the fastest of `repeat` calls after one warm-up (CUDA synchronised), and
    the last call's result."""

    def sync() -> None:
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    fn()
    sync()
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        sync()
        best = min(best, time.perf_counter() - t)
    return best, out


def fit_epochs(budget_min: float, s_per_step: float, steps_per_epoch: int) -> int:
    """Whole epochs of a one-cycle schedule for a training budget: the nearest number to
    what the budget allows at the probed speed (at least one). Training then runs under
    `--max-minutes budget`, so a schedule a little longer than the budget is cut in its
    final, low-lr part rather than a budget of 1.9 epochs buying only one."""
    epoch_s = max(s_per_step * steps_per_epoch, 1e-9)
    return max(1, round(60.0 * budget_min / epoch_s))


def train_step(det, batch, opt, policy, scaler) -> dict:
    """One training step of a detector under an AMP policy (`aydiv_cli.model.amp`), with the
    GradScaler when one is given; returns the forward's outputs."""
    with policy.autocast():
        out = det(batch)
    opt.zero_grad(set_to_none=True)
    if scaler is not None:
        scaler.scale(out["total"]).backward()
        scaler.step(opt)
        scaler.update()
    else:
        out["total"].backward()
        opt.step()
    return out
