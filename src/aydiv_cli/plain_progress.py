"""Progress off a terminal: one plain line every N seconds instead of a live bar.

CI logs and `nohup` files get, for a long loop, lines such as

    epoch 1/4: 120/400 frames (30%), 37 s, 3.2 frames/s, ETA 87 s, loss 0.532 lr 1.00e-03

every `AYDIV_PROGRESS_SECONDS` seconds (default 30; `aydiv --progress-seconds S`; 0: none),
and a closing line when the loop ends, but only for loops that logged at least one line, so
that short commands print exactly what they print on a terminal.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

from aydiv_cli.errors import UsageError

PERIOD_ENV = "AYDIV_PROGRESS_SECONDS"
DEFAULT_PERIOD = 30.0


def period() -> float:
    """Seconds between progress lines (env AYDIV_PROGRESS_SECONDS; 0 turns them off)."""
    text = os.environ.get(PERIOD_ENV, "").strip()
    if not text:
        return DEFAULT_PERIOD
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"{PERIOD_ENV}={text!r}: expected a number of seconds >= 0")
    return value


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class ProgressLines:
    """Writes a progress line through `emit` when `every` seconds passed since the last."""

    def __init__(
        self,
        description: str,
        total: int | None,
        unit: str,
        every: float,
        emit: Callable[[str], None],
        clock: Callable[[], float] = time.monotonic,
    ):
        self.description, self.total, self.unit = description, total, unit
        self.every, self.emit, self.clock = every, emit, clock
        self.started = self.last = clock()
        self.count, self.status, self.lines = 0, "", 0

    def line(self, final: bool = False) -> str:
        elapsed = self.clock() - self.started
        rate = self.count / elapsed if elapsed > 0 else 0.0
        done = f"{self.count:,}"
        if self.total:
            done += f"/{self.total:,} {self.unit} ({100 * self.count / self.total:.0f}%)"
        else:
            done += f" {self.unit}"
        speed = f"{rate:,.1f}" if rate >= 1 else f"{rate:.3f}"  # slow steps: 0.040 steps/s
        parts = [f"{self.description}: {done}", _duration(elapsed), f"{speed} {self.unit}/s"]
        if final:
            parts[0] += " done"
        elif self.total and rate > 0 and self.count < self.total:
            parts.append(f"ETA {_duration((self.total - self.count) / rate)}")
        if self.status:
            parts.append(self.status)
        return ", ".join(parts)

    def advance(self, count: int, status: str | None = None) -> None:
        self.count = count
        if status is not None:
            self.status = status
        if self.every <= 0:
            return
        now = self.clock()
        if now - self.last >= self.every:
            self.last = now
            self.lines += 1
            self.emit(self.line())

    def finish(self) -> None:
        if self.lines:
            self.emit(self.line(final=True))
