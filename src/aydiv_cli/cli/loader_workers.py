"""`--loader-workers`: DataLoader processes of train, infer and ablate.

`--workers` means worker *processes of a pool* everywhere (convert, depth); the DataLoader's
reader processes are `--loader-workers`. `--workers` on train / infer / ablate, their old
name for it, still works with a deprecation line.
"""

from __future__ import annotations

from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError


def parse_workers(text: str, option: str = "--loader-workers") -> int:
    """A count >= 0, or auto (sized to the cores: `cpu.loader_workers`)."""
    from aydiv_cli.cpu import loader_workers

    if text == "auto":
        return loader_workers(None)
    if not text.isdigit():
        raise UsageError(f"{option} {text!r}: expected a number >= 0 or auto")
    return int(text)


def loader_workers(value: str | None, old: str | None, out: Output) -> int:
    """The DataLoader processes from `--loader-workers` or the deprecated `--workers`."""
    if old is not None:
        if value is not None:
            raise UsageError("give --loader-workers only (--workers is its old name)")
        out.warn("--workers is deprecated here: use --loader-workers (DataLoader processes)")
        return parse_workers(old, "--workers")
    return parse_workers("auto" if value is None else value)
