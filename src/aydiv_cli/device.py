"""Where to compute: `--device auto|cpu|cuda[:N]` to a torch device (one rule for every command)."""

from __future__ import annotations

import torch

from aydiv_cli.errors import UsageError


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """`auto` is CUDA when available, else CPU; plain `cuda` is this process's local GPU."""
    if name not in ("auto", "cpu", "cuda") and not name.startswith("cuda:"):
        raise UsageError(f"--device {name!r}: expected auto, cpu or cuda")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise UsageError("--device cuda: no CUDA device is available (use cpu or auto)")
        if name == "cuda":
            return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device(name)
