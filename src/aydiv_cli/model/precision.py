"""Where the detector leaves autocast (mixed precision: CUDA float16, CPU bfloat16).

Under autocast the layers (convolutions, linears, attention) run in the reduced dtype. What
follows the heads must not: box decoding, IoU, NMS, anchor and RoI target assignment and
every loss run in float32 with autocast off (`float32_region`), their tensor arguments cast
to float32 first. (A bfloat16 x of 30 m is only good to 0.125 m; float16 focal-loss terms
underflow.) Sparse convolutions have their own boundary (`spconv_backend.sparse_call`), and
ops that create a buffer for layer outputs take the outputs' dtype where they are written.
"""

from __future__ import annotations

import contextlib
import functools

import torch

__all__ = ["autocast_enabled", "autocast_off", "float32_region", "to_float32"]

_DEVICE_TYPES = ("cuda", "cpu")
_REDUCED = (torch.float16, torch.bfloat16)


def autocast_enabled(device_type: str) -> bool:
    """Whether autocast is on for a device type ("cuda" / "cpu"), on every torch >= 2.1."""
    try:
        return torch.is_autocast_enabled(device_type)
    except TypeError:  # torch < 2.4: no device argument
        if device_type == "cpu":
            return torch.is_autocast_cpu_enabled()
        return torch.is_autocast_enabled()


def autocast_off() -> contextlib.ExitStack:
    """A context with autocast disabled on every device type where it is enabled now."""
    stack = contextlib.ExitStack()
    for device in _DEVICE_TYPES:
        if autocast_enabled(device):
            stack.enter_context(torch.autocast(device, enabled=False))
    return stack


def to_float32(value):
    """float16 / bfloat16 tensors (also inside tuples, lists, dicts) as float32; the rest as is."""
    if isinstance(value, torch.Tensor):
        return value.float() if value.dtype in _REDUCED else value
    if isinstance(value, dict):
        return {k: to_float32(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return type(value)(to_float32(v) for v in value)
    return value


def float32_region(fn):
    """Decorator: run `fn` with autocast off on float32 arguments (gradients flow through the
    casts). Without autocast it is a plain call."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if not any(autocast_enabled(d) for d in _DEVICE_TYPES):
            return fn(*args, **kwargs)
        with autocast_off():
            return fn(*to_float32(args), **to_float32(kwargs))

    return wrapper
