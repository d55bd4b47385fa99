"""Arrow arrays as numpy without pyarrow's `to_numpy`, which imports pandas on first use
(~0.15 CPU s of `aydiv train`'s start-up, paid in the first batch's read).

`numeric(arr)` returns what `arr.to_numpy(zero_copy_only=False)` returns for integer and
floating arrays: a view of the data buffer when there are no nulls; with nulls a copy holding
NaN at the nulls (float64 for integers, as pyarrow does). `numeric(arr, fill=v)` is
`arr.fill_null(v).to_numpy()` (the array's own dtype), without `pyarrow.compute` and the
pandas import of `pa.scalar`. Other types go through pyarrow's own conversion.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa


def valid_mask(arr: pa.Array) -> np.ndarray:
    """Which entries of `arr` are not null (its validity bitmap; Arrow bitmaps are LSB first)."""
    if arr.null_count == 0:
        return np.ones(len(arr), bool)
    bits = np.frombuffer(arr.buffers()[0], np.uint8)
    return np.unpackbits(bits, bitorder="little")[arr.offset : arr.offset + len(arr)].astype(bool)


def numeric(arr: pa.Array | pa.ChunkedArray, fill: float | None = None) -> np.ndarray:
    """`arr.to_numpy(zero_copy_only=False)` (nulls as `fill` when given), without pandas."""
    if isinstance(arr, pa.ChunkedArray):
        arr = arr.combine_chunks()
    kind = arr.type
    if not (pa.types.is_integer(kind) or pa.types.is_floating(kind)):
        arr = arr if fill is None else arr.fill_null(fill)
        return arr.to_numpy(zero_copy_only=False)
    dtype = np.dtype(kind.to_pandas_dtype())
    if len(arr) == 0:
        return np.empty(0, dtype)
    values = np.frombuffer(arr.buffers()[1], dtype, len(arr), arr.offset * dtype.itemsize)
    if arr.null_count == 0:
        return values
    if fill is not None:
        out = values.copy()
        out[~valid_mask(arr)] = fill
        return out
    out = values.astype(np.float64 if pa.types.is_integer(kind) else dtype)
    out[~valid_mask(arr)] = np.nan
    return out
