"""The fields a training checkpoint must hold to be resumed, with the types they must have.

`check_fields` turns a malformed checkpoint (a hand-edited or foreign file that loads but
holds e.g. a string epoch, no optimiser state or a broken RNG record) into one line naming
the field, instead of a traceback from deep inside the resume.
"""

from __future__ import annotations

from typing import Any

import torch

from aydiv_cli.errors import DataError


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


REQUIRED: dict[str, tuple[str, Any]] = {
    "model": ("a dict of tensors", lambda v: isinstance(v, dict)),
}
RESUME: dict[str, tuple[str, Any]] = {  # required to continue training, typed when present
    "optimizer": ("a dict", lambda v: isinstance(v, dict)),
    "scheduler": ("a dict", lambda v: isinstance(v, dict)),
    "epoch": ("a whole number >= 0", _count),
    "step": ("a whole number >= 0", _count),
    "global_step": ("a whole number >= 0", _count),
}
OPTIONAL: dict[str, tuple[str, Any]] = {
    "nonfinite": ("a whole number >= 0", _count),
    "skipped": ("a whole number >= 0", _count),
    "val_pending": ("true or false", lambda v: isinstance(v, bool)),
    "best": (
        "null or a dict with name and value",
        lambda v: v is None or (isinstance(v, dict) and {"name", "value"} <= set(v)),
    ),
    "rng": (
        "a dict with python, numpy and torch RNG states",
        lambda v: (
            isinstance(v, dict)
            and isinstance(v.get("python"), list | tuple)
            and len(v["python"]) == 3
            and isinstance(v.get("numpy"), dict)
            and isinstance(v["numpy"].get("key"), torch.Tensor)
            and isinstance(v.get("torch"), torch.Tensor)
            and v["torch"].dtype == torch.uint8
        ),
    ),
    "preset": ("a string", lambda v: isinstance(v, str)),
}


def check_fields(ckpt: dict[str, Any], path, resume: bool = False) -> None:
    """DataError naming the first missing or mistyped field of a training checkpoint
    (`resume`: also the fields training continues from)."""
    required = {**REQUIRED, **RESUME} if resume else REQUIRED
    for name, (want, ok) in required.items():
        if name not in ckpt:
            raise DataError(f"{path}: malformed checkpoint: field {name!r} is missing")
        if not ok(ckpt[name]):
            raise DataError(
                f"{path}: malformed checkpoint: field {name!r} is {_shown(ckpt[name])}, "
                f"expected {want}"
            )
    for name, (want, ok) in {**RESUME, **OPTIONAL}.items():
        if name in ckpt and not ok(ckpt[name]):
            raise DataError(
                f"{path}: malformed checkpoint: field {name!r} is {_shown(ckpt[name])}, "
                f"expected {want}"
            )
    bad = [k for k, v in ckpt["model"].items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise DataError(f"{path}: malformed checkpoint: model entry {bad[0]!r} is not a tensor")


def _shown(v) -> str:
    text = repr(v) if not isinstance(v, dict | torch.Tensor) else type(v).__name__
    return text if len(text) <= 40 else text[:37] + "..."
