"""A content hash of a checkpoint-style state: nested dicts / lists of tensors and scalars.

The digest covers every tensor's dtype, shape and bytes and every other value's type and
repr, in a fixed walk order (dict keys sorted by repr), so it identifies the content rather
than the file's byte layout: `torch.save` then `torch.load` gives the same digest, and a
flipped bit in any tensor's data gives another. Tensors are hashed through a byte view
(no copy on the CPU).
"""

from __future__ import annotations

import hashlib
from typing import Any

import torch


def _update(h, obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(obj, dict):
        h.update(b"D%d" % len(obj))
        for key in sorted(obj, key=repr):
            h.update(repr(key).encode())
            _update(h, obj[key])
    elif isinstance(obj, list | tuple):
        h.update(b"L%d" % len(obj))
        for item in obj:
            _update(h, item)
    else:
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


def content_sha256(state: Any) -> str:
    h = hashlib.sha256()
    _update(h, state)
    return h.hexdigest()
