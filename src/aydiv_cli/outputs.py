"""Output formats of predictions: one dispatch shared by `aydiv infer` and `aydiv ensemble`.

The predictions Parquet (`predictions.write_predictions`) is always written; a `--format`
other than `parquet` also writes that format's file beside it. A writer takes the
predictions path, the table (ego-frame boxes) and `frame_meta` (frame_id -> (segment,
timestamp_us)) and returns {name: path written}; a new format is one entry in `WRITERS`.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable

__all__ = ["WRITERS", "check_format", "write_format"]


def _av2(target: Path, table: BoxTable, frame_meta) -> dict[str, str]:
    from aydiv_cli.infer import write_av2_feather

    feather = target.with_suffix(".feather")
    write_av2_feather(feather, table, frame_meta)
    return {"av2": str(feather)}


WRITERS: dict[str, Callable[[Path, BoxTable, dict], dict[str, str]] | None] = {
    "parquet": None,
    "av2": _av2,
}


def check_format(fmt: str) -> None:
    if fmt not in WRITERS:
        raise UsageError(f"--format {fmt!r}: expected one of {', '.join(WRITERS)}")


def write_format(fmt: str, target: Path, table: BoxTable, frame_meta) -> dict[str, str]:
    """Write `fmt`'s file beside the predictions Parquet `target`; {name: path} written."""
    check_format(fmt)
    writer = WRITERS[fmt]
    return {} if writer is None else writer(Path(target), table, frame_meta)
