"""Which frame cache a command on an existing run reads: `--cache-dir`, else the run's own.

`aydiv train` records its `--cache-dir` (absolute) in RUN/run.json; `infer --run`,
`eval --run` and `train --resume` read frames from there unless `--cache-dir` (or
AYDIV_CACHE_DIR) is given, which wins, with a note when it differs. A recorded directory
that is gone is an error: reading "the same" synthetic frames from a fresh default cache
would silently evaluate something else. A run that records none (trained before the
record existed) uses the default cache directory.
"""

from __future__ import annotations

from pathlib import Path

from aydiv_cli.cli.common import DEFAULT_CACHE_DIR
from aydiv_cli.console import Output
from aydiv_cli.errors import DataError
from aydiv_cli.rundir import RunDir


def run_cache_dir(run: RunDir, given: Path | None, out: Output) -> Path:
    """The cache directory for a command on `run` (`given`: --cache-dir or None)."""
    recorded = run.recorded_cache_dir()
    if given is not None:
        if recorded is not None and Path(given).resolve() != recorded:
            out.info(f"note: using --cache-dir {given}; {run.path} was trained on {recorded}")
        return Path(given)
    if recorded is None:
        return DEFAULT_CACHE_DIR
    if not recorded.is_dir():
        raise DataError(
            f"{run.record_file}: the run's cache directory {recorded} no longer exists; "
            "give --cache-dir DIR (or rebuild it there with aydiv convert)"
        )
    return recorded
