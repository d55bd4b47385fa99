"""Training checkpoints: what they hold, how a model is fitted to one, keep-N pruning.

A checkpoint is a plain dict (loads with `weights_only=True`, see `aydiv_cli.checkpoint`):

    format        "aydiv.train/1"
    model         the detector's state_dict (unwrapped from DDP)
    optimizer, scheduler, scaler    their state_dicts (scaler None without AMP)
    epoch, step   the position to continue from: epoch index and batch within it
    global_step   optimiser steps taken (skipped non-finite steps included)
    val_pending   validation of the finished epoch `epoch - 1` has not run yet
    best          {"name", "value", "epoch"} of the best validation so far, or None
    nonfinite     non-finite losses in a row at this point
    rng           Python / numpy / torch RNG states (the engine also reseeds per step)
    preset, preset_hash, stages     the run's preset name and hash, the model's stage choices
    world_size    processes that trained it
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch

from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.errors import DataError
from aydiv_cli.model.checkpoint_fields import check_fields

FORMAT = "aydiv.train/1"


def stages_of(model_cfg) -> dict[str, str]:
    return {k: getattr(model_cfg, k).name for k in ("image_backbone", "fusion", "roi_fusion")}


def _module_of(key: str) -> str:
    return key.rsplit(".", 1)[0] if "." in key else key


def _common_prefix(keys: list[str]) -> str:
    parts = [_module_of(k).split(".") for k in keys]
    out = []
    for group in zip(*parts, strict=False):
        if all(p == group[0] for p in group):
            out.append(group[0])
        else:
            break
    return ".".join(out) or keys[0].split(".")[0]


def fit_problems(model_state: dict[str, torch.Tensor], ckpt_state: dict[str, Any]) -> list[str]:
    """One line per top-level module whose tensors do not match the checkpoint's."""
    missing = [k for k in model_state if k not in ckpt_state]
    extra = [k for k in ckpt_state if k not in model_state]
    shape = [
        k
        for k in model_state
        if k in ckpt_state
        and isinstance(ckpt_state[k], torch.Tensor)
        and tuple(ckpt_state[k].shape) != tuple(model_state[k].shape)
    ]
    groups: dict[str, dict[str, list[str]]] = {}
    for kind, keys in (("missing", missing), ("extra", extra), ("shape", shape)):
        for k in keys:
            groups.setdefault(k.split(".")[0], {}).setdefault(kind, []).append(k)
    lines = []
    for kinds in groups.values():
        for kind, keys in kinds.items():
            mod = _common_prefix(keys)
            if kind == "missing":
                lines.append(f"module {mod}: in this model but not in the checkpoint "
                             f"({len(keys)} tensors, e.g. {keys[0]})")  # fmt: skip
            elif kind == "extra":
                lines.append(f"module {mod}: in the checkpoint but not in this model "
                             f"({len(keys)} tensors, e.g. {keys[0]})")  # fmt: skip
            else:
                k = keys[0]
                lines.append(
                    f"module {mod}: {len(keys)} tensors differ in shape (e.g. {k}: checkpoint "
                    f"{list(ckpt_state[k].shape)}, model {list(model_state[k].shape)})"
                )
    return lines


def load_model_state(model: torch.nn.Module, ckpt: dict[str, Any], path, preset, model_cfg):
    """Load `ckpt["model"]` into `model`; a checkpoint of another model fails with a message
    naming the mismatching modules and what the checkpoint was trained with."""
    state = ckpt.get("model")
    if not isinstance(state, dict):
        raise DataError(f"{path}: not an aydiv training checkpoint (no model weights)")
    problems = fit_problems(model.state_dict(), state)
    if problems:
        theirs = ckpt.get("stages") or {}
        mine = stages_of(model_cfg)
        trained = ", ".join(f"{k} {v}" for k, v in theirs.items()) or "unknown stages"
        here = ", ".join(f"{k} {v}" for k, v in mine.items())
        raise DataError(
            f"{path}: checkpoint does not fit the model of preset {preset.name} "
            f"({'; '.join(problems)}); it was trained with preset {ckpt.get('preset', '?')} "
            f"({trained}), this model has {here}"
        )
    model.load_state_dict(state)


def read(path: str | os.PathLike, resume: bool = False) -> dict[str, Any]:
    ckpt = load_checkpoint(path)
    if ckpt.get("format") != FORMAT:
        raise DataError(
            f"{path}: not an aydiv training checkpoint (format {ckpt.get('format')!r}, "
            f"expected {FORMAT!r})"
        )
    check_fields(ckpt, path, resume)
    return ckpt


def peek_step(path: str | os.PathLike) -> int | None:
    """A checkpoint's `global_step`, its tensors left unread (memory-mapped, unhashed): a
    look for a message, never a load. None when the file is missing, of the old
    serialisation or unreadable."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except (OSError, RuntimeError, EOFError, ValueError, pickle.UnpicklingError):
        return None
    step = state.get("global_step") if isinstance(state, dict) else None
    return step if isinstance(step, int) else None


def epoch_file(directory: Path, epoch: int) -> Path:
    return directory / f"epoch-{epoch:04d}.pt"


def prune(directory: Path, keep: int) -> list[Path]:
    """Remove all but the newest `keep` epoch checkpoints (0: keep all)."""
    if keep <= 0:
        return []
    files = sorted(directory.glob("epoch-[0-9][0-9][0-9][0-9].pt"))
    gone = files[:-keep]
    for f in gone:
        f.unlink(missing_ok=True)
    return gone
