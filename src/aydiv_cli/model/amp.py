"""What `train.amp` means on a device: the autocast dtype and whether a GradScaler runs.

    policy = amp_policy(preset.train.amp, torch.device("cuda"))
    with policy.autocast():
        out = model(batch)
    scaler = policy.grad_scaler()          # a torch.amp.GradScaler, or None

- CUDA: float16 autocast with a GradScaler (it skips the steps whose gradients overflow and
  backs the scale off), the usual mixed-precision recipe.
- CPU: bfloat16 autocast (`torch.autocast("cpu", torch.bfloat16)`), useful on CPUs with
  bfloat16 units (AVX512-BF16, AMX); bfloat16 has float32's range, so no scaler.
- `amp: false`: float32 throughout.
- `amp: auto` (the default): CUDA float16, CPU float32. The CPU half was chosen from
  `benchmarks/bench_amp.py` on this project's 2-core CPU with AMX bfloat16 units: with one
  thread a bfloat16 step took 0.90-0.95x of a float32 one (synth-tiny full and LiDAR-only,
  synth full; the sparse convs stay float32 on a CPU), with two threads 1.03-1.32x: a gain
  too small and unsteady (and, on CPUs without bfloat16 units, a loss) to give up float32's
  precision by default; `amp: true` is there for those who want it.

Sparse convolutions and the float32 parts of the detector have their own boundaries
(`model.spconv_backend.sparse_call`, `model.precision.float32_region`).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import torch

__all__ = ["AmpPolicy", "amp_policy"]


@dataclass(frozen=True)
class AmpPolicy:
    device_type: str  # "cuda" | "cpu"
    dtype: torch.dtype | None  # None: float32 throughout

    @property
    def enabled(self) -> bool:
        return self.dtype is not None

    @property
    def name(self) -> str:
        return "float32" if self.dtype is None else str(self.dtype).removeprefix("torch.")

    def autocast(self):
        """The autocast context of this policy (a no-op context when disabled)."""
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device_type, dtype=self.dtype)

    def grad_scaler(self) -> torch.amp.GradScaler | None:
        """A GradScaler for CUDA float16 (the only dtype whose gradients underflow), else None."""
        if self.device_type == "cuda" and self.dtype == torch.float16:
            return torch.amp.GradScaler("cuda")
        return None


def amp_policy(amp: bool | str, device: torch.device | str) -> AmpPolicy:
    """The policy of `train.amp` (true, false or "auto") on `device` (module docstring)."""
    kind = torch.device(device).type
    if amp == "auto":
        amp = kind == "cuda"
    if not amp or kind not in ("cuda", "cpu"):
        return AmpPolicy(kind, None)
    return AmpPolicy(kind, torch.float16 if kind == "cuda" else torch.bfloat16)
