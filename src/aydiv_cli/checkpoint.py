"""Checkpoints: atomic `torch.save`, `weights_only=True` loads, RNG state capture/restore.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts (so it loads
with `weights_only=True`: no pickled code). Writers go through a temporary name and a
rename, so a crash never leaves a truncated `last.pt`. Each checkpoint carries the
`content_sha256` of everything else it holds (`aydiv_cli.content_hash`), checked on load:
a file whose bytes changed after it was written fails with one line instead of resuming
from damaged weights. (Checkpoints written before this key existed load unchecked.)
"""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aydiv_cli.atomic import atomic_path
from aydiv_cli.content_hash import content_sha256
from aydiv_cli.errors import DataError

HASH_KEY = "content_sha256"


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    state = {**state, HASH_KEY: content_sha256(state)}
    try:
        with atomic_path(path) as tmp:
            torch.save(state, tmp)
    except (OSError, RuntimeError) as e:  # torch's zip writer reports OSErrors as RuntimeError
        why = e.strerror if isinstance(e, OSError) and e.strerror else str(e).splitlines()[0]
        raise DataError(f"{path}: cannot write the checkpoint ({why})") from None


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, ValueError, pickle.UnpicklingError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DataError(f"{path}: not a loadable aydiv checkpoint ({first})") from None
    if not isinstance(state, dict):
        raise DataError(f"{path}: not an aydiv checkpoint (top level is not a dict)")
    if HASH_KEY in state:
        want = state.pop(HASH_KEY)
        if content_sha256(state) != want:
            raise DataError(
                f"{path}: checkpoint content does not match the hash it was saved with (the "
                "file changed or was damaged after it was written); use another checkpoint "
                "(e.g. checkpoints/epoch-NNNN.pt) or train again"
            )
    return state


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU + CUDA) RNG states, weights_only-loadable."""
    py = random.getstate()
    np_state = np.random.get_state()  # noqa: NPY002 (global state other code may use)
    state = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": {
            "key": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        ("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
         n["cached_gaussian"])
    )  # fmt: skip
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
