"""Whether a conversion did what it was asked, and `aydiv convert --status`.

No silent success: a conversion that found no splits, whose split has no work units, or
whose units wrote no frame at all (every one skipped, or empty) fails with one line per
split saying why. A split some of whose units were skipped under `--on-error skip` is not a
failure (the rest converted), but its skipped units are listed with their reasons in the
summary, in `--status` and in the manifest, and the next conversion retries them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from aydiv_cli.cache import Manifest
from aydiv_cli.errors import DataError


def no_splits_error(source) -> DataError:
    root = source.source_dir
    subs = sorted(p.name for p in root.iterdir() if p.is_dir()) if root is not None else []
    found = f"its sub-folders: {', '.join(subs[:8])}" if subs else "it has no sub-folders"
    return DataError(
        f"{root}: no {source.name} splits found here ({found}); point --source-dir at the "
        "dataset root in its native layout (see the table in `aydiv convert --help`/README)"
    )


def first_skip(skipped_units: dict[str, list[dict[str, str]]]) -> str:
    for items in skipped_units.values():
        for item in items:
            return f"{item['file']}: {item['reason']}"
    return ""


def outcome_problems(summaries) -> list[str]:
    """One line per split that converted nothing although it was asked to."""
    problems = []
    for s in summaries:
        if s.units_planned == 0:
            problems.append(f"split {s.split!r}: the source lists no frames for it, nothing done")
        elif s.units_done and s.frames_new == 0:
            skipped = [u for u in s.units_this_run if u in s.skipped_units]
            if skipped and len(skipped) == s.units_done:
                why = f"every unit was skipped ({len(skipped)}), e.g. {first_skip(s.skipped_units)}"
            else:
                why = "the units converted hold no frames"
            problems.append(f"split {s.split!r}: zero frames written: {why}")
    return problems


def split_status(split_path: Path) -> dict[str, Any]:
    """What a split's manifest says: state, frames, units done / missing / skipped."""
    m = Manifest.read(split_path)
    return {
        "split": split_path.name,
        "path": str(split_path),
        "state": m.data.get("state", "incomplete"),
        "frames": m.num_frames,
        "units": len(m.units),
        "units_done": len(m.shards) - len(m.skipped_units),
        "units_missing": m.missing_units(),
        "skipped_units": m.skipped_units,
    }


def cache_status(cache_dir: Path, dataset: str) -> list[dict[str, Any]]:
    root = Path(cache_dir) / dataset
    if not root.is_dir():
        raise DataError(f"{root}: no frame cache for dataset {dataset!r} here")
    found = sorted(p for p in root.iterdir() if (p / "manifest.json").is_file())
    return [split_status(p) for p in found]
