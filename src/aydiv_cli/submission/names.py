"""The class-name checks every submission writer makes before writing anything."""

from __future__ import annotations

from collections.abc import Collection

from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable


def refuse_unknown(fmt: str, classes: list[str], known: Collection[str], what: str) -> None:
    """UsageError naming the first class the format cannot name."""
    bad = [c for c in classes if c not in known]
    if bad:
        raise UsageError(f"--format {fmt}: class {bad[0]!r} is not {what}")


def check_labels(fmt: str, boxes: BoxTable, classes: list[str]) -> None:
    """Every box must carry one of the classes."""
    unknown = sorted({str(lb) for lb in boxes.label if lb not in set(classes)})
    if unknown:
        raise UsageError(f"--format {fmt}: label {unknown[0]!r} is not one of the classes")
