"""The `source` stage contract: turn a dataset (or the synthetic world) into Frames.

A source splits each split into *work units* (a segment, a log, a chunk of indices): the
unit is the shard of the frame cache, the granule of `--workers`, `--shard i/n` and of
resuming after an interruption. `frames(split, unit)` must be deterministic, so a unit
converted twice gives the same bytes.

Bad input: a source calls `self.problem(path, message)`. Under `on_error="fail"` (default)
that raises a DataError naming the file; under `"skip"` it records the problem in
`self.skipped` and the source moves on to the next frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from aydiv_cli.errors import DataError
from aydiv_cli.frames import Frame
from aydiv_cli.registry import Stage, StageConfig

OnError = Literal["fail", "skip"]


@dataclass(frozen=True)
class WorkUnit:
    """One shard's worth of frames; `frames` is the count when cheaply known, else None."""

    name: str
    frames: int | None = None


class SourceStage(Stage):
    kind: ClassVar[str] = "source"
    #: False for sources that generate their data (synth): no --source-dir, and commands
    #: that need the cache generate it on the fly.
    needs_source_dir: ClassVar[bool] = True

    def __init__(
        self,
        config: StageConfig | None = None,
        source_dir: str | Path | None = None,
        on_error: OnError = "fail",
    ):
        super().__init__(config)
        if self.needs_source_dir:
            if source_dir is None:
                raise DataError(f"source {self.name!r} needs --source-dir DIR")
            source_dir = Path(source_dir)
            if not source_dir.is_dir():
                raise DataError(f"{source_dir}: source directory does not exist")
        self.source_dir = Path(source_dir) if source_dir is not None else None
        self.on_error = on_error
        self.skipped: list[tuple[str, str]] = []

    # -- what a source implements ------------------------------------------------------
    def splits(self) -> list[str]:
        """Split names this source can produce (e.g. train, val, test)."""
        raise NotImplementedError

    def point_features(self) -> tuple[str, ...]:
        """Names of the point columns, starting with x, y, z, intensity."""
        raise NotImplementedError

    def units(self, split: str) -> list[WorkUnit]:
        raise NotImplementedError

    def frames(self, split: str, unit: str, limit: int | None = None) -> Iterator[Frame]:
        raise NotImplementedError

    # -- shared helpers ------------------------------------------------------------------
    def problem(self, path: str | Path, message: str) -> None:
        """Report bad input: raise (on_error=fail) or record and continue (skip)."""
        if self.on_error == "fail":
            raise DataError(f"{path}: {message}")
        self.skipped.append((str(path), message))
