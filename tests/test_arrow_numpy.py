"""`cache.arrow_numpy`: the same arrays as pyarrow's `to_numpy` / `fill_null`, without pandas."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

from aydiv_cli.cache.arrow_numpy import numeric, valid_mask

ARRAYS = {
    "int32 with nulls": pa.array([1, 2, None, 4], pa.int32()),
    "float32 with nulls": pa.array([1.5, None, 3.0], pa.float32()),
    "int64 slice": pa.array(np.arange(20, dtype=np.int64)).slice(3, 9),
    "float64 slice across nulls": pa.array([None] * 3 + [1.0] * 10, pa.float64()).slice(2, 8),
    "empty int8": pa.array([], pa.int8()),
    "uint16": pa.array([1, 65535], pa.uint16()),
    "float16": pa.array(np.array([0.5, -2.0], np.float16)),
    "chunked with a null": pa.chunked_array([pa.array([1, 2]), pa.array([None, 3])]),
    "strings (pyarrow's path)": pa.array(["a", None]),
}


@pytest.mark.parametrize("name", list(ARRAYS))
def test_numeric_equals_to_numpy(name):
    arr = ARRAYS[name]
    flat = arr.combine_chunks() if isinstance(arr, pa.ChunkedArray) else arr
    want = flat.to_numpy(zero_copy_only=False)
    got = numeric(arr)
    assert got.dtype == want.dtype and got.shape == want.shape
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("fill", [0, -1, np.nan])
def test_fill_equals_fill_null(fill):
    kind = pa.float32() if fill != fill else pa.int8()
    arr = pa.array([3, None, 5, None, None, 7], kind).slice(1, 4)
    want = arr.fill_null(fill).to_numpy()
    got = numeric(arr, fill)
    assert got.dtype == want.dtype
    np.testing.assert_array_equal(got, want)
    assert valid_mask(arr).tolist() == [False, True, False, False]


def test_reading_numbers_does_not_import_pandas():
    code = (
        "import sys, pyarrow as pa, numpy as np\n"
        "from aydiv_cli.cache.arrow_numpy import numeric\n"
        "a = pa.Array.from_buffers(pa.int64(), 3, [None, pa.py_buffer(np.arange(3).tobytes())])\n"
        "assert numeric(a).tolist() == [0, 1, 2]\n"
        "assert numeric(a.slice(1), fill=0).tolist() == [1, 2]\n"
        "print('pandas' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
