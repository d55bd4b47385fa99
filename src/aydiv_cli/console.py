"""Where output goes: machine-readable results on stdout, everything human on stderr.

Under `--json` stdout holds exactly one JSON document and stderr the same human output
(tables, messages, progress) as without it. Progress is a rich bar when stderr is a
terminal, else a plain line every few seconds (`plain_progress`), so CI logs show life.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Iterator
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from aydiv_cli.plain_progress import ProgressLines, period

# Off a terminal (pipes, CI logs) rich would wrap tables at 80 columns; use a wider page.
stderr = Console(stderr=True, highlight=False, width=None if sys.stderr.isatty() else 160)
stdout = Console(highlight=False, width=None if sys.stdout.isatty() else 160)


class RateColumn(ProgressColumn):
    """Items per second, with the task's unit name (frames/s, steps/s)."""

    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        unit = task.fields.get("unit", "it")
        return Text(f"{speed:,.1f} {unit}/s" if speed else f"- {unit}/s", style="cyan")


class Bar:
    """A progress handle; a no-op when progress display is off."""

    def __init__(self, progress: Progress | None, task_id=None, lines: ProgressLines | None = None):
        self._progress, self._task, self._lines = progress, task_id, lines
        self.count = 0
        self.started = time.perf_counter()

    def advance(self, n: int = 1, **fields) -> None:
        self.count += n
        if self._progress is not None:
            self._progress.update(self._task, advance=n, **fields)
        if self._lines is not None:
            self._lines.advance(self.count, fields.get("status"))

    def update(self, **fields) -> None:
        """Change the bar's `status`, `total` or `description` (e.g. a re-sized schedule)."""
        if self._progress is not None:
            self._progress.update(self._task, **fields)
        if self._lines is not None:
            for name in ("status", "total", "description"):
                if name in fields:
                    setattr(self._lines, name, fields[name])

    @property
    def seconds(self) -> float:
        return time.perf_counter() - self.started


class Output:
    """Per-command output policy: `--json` mode or human mode."""

    #: no progress at all (the non-zero ranks of a distributed run)
    quiet = False

    def __init__(self, json_mode: bool = False):
        self.json_mode = json_mode

    @property
    def show_progress(self) -> bool:
        """A live display on stderr (a terminal), with or without --json."""
        return not self.quiet and stderr.is_terminal

    def lines(self, description: str, total: int | None, unit: str) -> ProgressLines | None:
        """Plain progress lines for a loop off a terminal (None on one, or when quiet)."""
        if self.quiet or stderr.is_terminal:
            return None
        return ProgressLines(description, total, unit, period(), self.info)

    def info(self, message: str) -> None:
        stderr.print(escape(message), soft_wrap=True)

    def warn(self, message: str) -> None:
        stderr.print(f"[yellow]warning:[/yellow] {escape(message)}", soft_wrap=True)

    def show(self, renderable: Any) -> None:
        """A command's human-readable result (a table): stdout, or stderr under --json."""
        (stderr if self.json_mode else stdout).print(renderable)

    def result(self, obj: Any) -> None:
        """The command's one JSON document (only under --json)."""
        if self.json_mode:
            sys.stdout.write(json.dumps(obj, indent=2, default=_json_default) + "\n")
            sys.stdout.flush()

    @contextlib.contextmanager
    def progress(self, description: str, total: int | None, unit: str = "it") -> Iterator[Bar]:
        if not self.show_progress:
            lines = self.lines(description, total, unit)
            yield Bar(None, lines=lines)
            if lines is not None:
                lines.finish()
            return
        columns = [
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            RateColumn(),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            TextColumn("{task.fields[status]}"),
        ]
        with Progress(*columns, console=stderr, transient=False) as progress:
            task = progress.add_task(description, total=total, unit=unit, status="")
            yield Bar(progress, task)


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
