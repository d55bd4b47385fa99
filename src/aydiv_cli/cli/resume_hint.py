"""The command that continues a stopped `aydiv train`, complete enough to paste as is."""

from __future__ import annotations

import shlex
from pathlib import Path


def resume_command(preset: str | None, out: Path, cache_dir: Path, overrides: list[str]) -> str:
    """`aydiv train [--preset P] --out R --cache-dir C [--set K=V ...] --resume`: the preset
    and overrides as given (the run's own preset when none was), the cache actually used."""
    argv = ["aydiv", "train"]
    if preset is not None:
        argv += ["--preset", preset]
    argv += ["--out", str(out), "--cache-dir", str(cache_dir)]
    for item in overrides:
        argv += ["--set", item]
    return shlex.join([*argv, "--resume"])
