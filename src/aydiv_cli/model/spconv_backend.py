"""The one place that imports spconv (sparse 3D convolution), with the CPU shim.

spconv 2.3's CPU build runs forward and backward of `SubMConv3d` / `SparseConv3d` on the
CPU, but its Python layer asks `torch.cuda.current_stream()` for a stream handle, which
fails without CUDA. When CUDA is unavailable, `get_current_stream` is replaced by a function
returning 0 (the null stream, which the CPU kernels ignore) in every spconv module that
imported it. With CUDA present nothing is patched (install `spconv-cu12x` there).

Everything else in aydiv imports sparse convolution from here:

    from aydiv_cli.model.spconv_backend import spconv, sparse_call

Dtypes under autocast (`sparse_call`): spconv's CUDA kernels take float16 and its autograd
functions cast their inputs to float16 under CUDA autocast themselves (`custom_fwd`), so on
CUDA a module is called as is. Its CPU kernels know float32/float64 only (no bfloat16), and
its Python layer calls `torch.mm`, which CPU autocast would turn into bfloat16: on the CPU a
sparse module therefore runs with autocast off on float32 features, and returns float32.
"""

from __future__ import annotations

import importlib

import torch

from aydiv_cli.model.precision import autocast_enabled

_SHIMMED_MODULES = (
    "spconv.pytorch.cppcore",
    "spconv.pytorch.ops",
    "spconv.pytorch.hash",
    "spconv.pytorch.utils",
)


def _null_stream() -> int:
    return 0


def _apply_cpu_shim() -> None:
    for name in _SHIMMED_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError:  # a module a given spconv version does not have
            continue
        if hasattr(module, "get_current_stream"):
            module.get_current_stream = _null_stream


import spconv.pytorch as spconv  # noqa: E402  (the shim must see the imported modules)

CPU_SHIM = not torch.cuda.is_available()
if CPU_SHIM:
    _apply_cpu_shim()

SparseConvTensor = spconv.SparseConvTensor


def sparse_call(module, x: SparseConvTensor) -> SparseConvTensor:
    """`module(x)` in the dtype spconv supports on x's device (see the module docstring)."""
    device = x.features.device.type
    if device == "cuda" or not autocast_enabled(device):
        return module(x)
    with torch.autocast(device, enabled=False):
        return module(x.replace_feature(x.features.float()))


__all__ = ["CPU_SHIM", "SparseConvTensor", "sparse_call", "spconv"]
