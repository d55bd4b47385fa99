"""Output formats of predictions: the one dispatch that `aydiv infer` and `aydiv ensemble` call.

The predictions Parquet (`predictions.write_predictions`) is always written; a `--format`
other than `parquet` also writes that leaderboard submission beside it through
`aydiv_cli.submission` (waymo `.bin`, av2 `.feather`, kitti `label_2` folder).
"""

from __future__ import annotations

from pathlib import Path

from aydiv_cli import submission
from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable
from aydiv_cli.submission import FrameInfo

__all__ = ["FORMATS", "check_format", "write_format"]

FORMATS = ("parquet", *submission.FORMATS)


def check_format(fmt: str, classes, source_dir: Path | None = None) -> None:
    """UsageError (exit 2) before any work: unknown format, classes it cannot name, ..."""
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt != "parquet":
        submission.check_submission(fmt, list(classes), source_dir)


def write_format(
    fmt: str, target: Path, table: BoxTable, classes, frames: FrameInfo | None
) -> dict[str, str | list[str]]:
    """Write `fmt`'s file beside the predictions Parquet `target`; {format: path(s) written}."""
    if fmt == "parquet":
        return {}
    assert frames is not None, "a submission format needs the frames' FrameInfo"
    out = submission.submission_path(fmt, Path(target))
    paths = submission.write_submission(fmt, table, out, classes=list(classes), frames=frames)
    return {fmt: str(paths[0]) if len(paths) == 1 else [str(q) for q in paths]}
