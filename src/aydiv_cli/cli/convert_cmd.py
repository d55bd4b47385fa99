"""`aydiv convert`: a dataset (or the synthetic world) into the Parquet frame cache."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli.cli.common import (
    DEFAULT_CACHE_DIR,
    CacheDirOpt,
    JsonOpt,
    PresetOpt,
    SetOpt,
    WorkersOpt,
    command,
)
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split, make_source, parse_shard
from aydiv_cli.convert_outcome import cache_status, no_splits_error, outcome_problems
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.preset import loader
from aydiv_cli.validate import DEFAULT_MAX_POINT_RANGE

EXAMPLE = "Example: aydiv convert --preset kitti --source-dir /data/kitti --split train --workers 4"


@command
def convert(
    preset: PresetOpt,
    source_dir: Annotated[
        Path | None,
        typer.Option(
            "--source-dir", metavar="DIR", help="dataset root in its native layout (not for synth)"
        ),
    ] = None,
    split: Annotated[
        list[str] | None,
        typer.Option(
            "--split", metavar="SPLIT", help="split(s) to convert (repeatable; default: all)"
        ),
    ] = None,
    overrides: SetOpt = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    workers: WorkersOpt = 1,
    shard: Annotated[
        str | None,
        typer.Option(
            "--shard",
            metavar="I/N",
            help="i/n: convert every n-th work unit from i (multi-machine)",
        ),
    ] = None,
    limit: Annotated[
        int | None, typer.Option("--limit", min=1, metavar="N", help="at most N frames per split")
    ] = None,
    segments: Annotated[
        list[str] | None,
        typer.Option(
            "--segments",
            metavar="NAME",
            help="only these segments / logs / work units (repeatable)",
        ),
    ] = None,
    on_error: Annotated[
        str,
        typer.Option(
            "--on-error", metavar="fail|skip", help="fail: stop at the first bad file; skip: go on"
        ),
    ] = "fail",
    max_point_range: Annotated[
        float,
        typer.Option(
            "--max-point-range",
            min=0.0,
            metavar="M",
            help="a LiDAR point farther than M metres from the sensor fails its frame",
        ),
    ] = DEFAULT_MAX_POINT_RANGE,
    status: Annotated[
        bool,
        typer.Option("--status", help="only show what the cache holds (skipped units too)"),
    ] = False,
    json_mode: JsonOpt = False,
) -> None:
    """Convert a dataset into the frame cache (resumable, parallel, atomic)."""
    out = Output(json_mode)
    if on_error not in ("fail", "skip"):
        raise UsageError(f"--on-error {on_error!r}: expected fail or skip")
    loaded = loader.load(preset, overrides or [])
    if status:
        show_status(out, cache_status(cache_dir, loaded.preset.dataset.name))
        return
    source = make_source(loaded, source_dir, on_error)  # validates --source-dir early
    splits = split or source.splits()
    if not splits:
        raise no_splits_error(source)
    summaries = []
    for s in splits:
        summary = convert_split(
            loaded,
            cache_dir,
            s,
            out,
            source_dir=source_dir,
            workers=workers,
            shard=parse_shard(shard),
            limit=limit,
            segments=segments,
            on_error=on_error,
            max_point_range=max_point_range,
        )
        summaries.append(summary)
    problems = outcome_problems(summaries)
    show_summary(out, loaded, cache_dir, summaries)
    out.result(
        {
            "preset": loaded.preset.name,
            "preset_hash": loaded.hash,
            "splits": [s.as_dict() for s in summaries],
        }
    )
    if problems:
        raise DataError("\n".join(problems))


def show_summary(out: Output, loaded, cache_dir: Path, summaries) -> None:
    classes = sorted({c for s in summaries for c in s.boxes})
    table = Table(title=f"aydiv convert: {loaded.preset.name} -> {cache_dir}")
    for col in ("split", "frames", "points", *classes, "shards new/done", "seconds", "state"):
        table.add_column(col, justify="right" if col not in ("split", "state") else "left")
    for s in summaries:
        table.add_row(
            s.split,
            f"{s.frames:,}",
            f"{s.points:,}",
            *(f"{s.boxes.get(c, 0):,}" for c in classes),
            f"{s.units_done}/{s.units_already_complete}",
            f"{s.seconds:.1f}",
            ("complete" if s.complete else "incomplete")
            + (f" ({len(s.skipped_units)} units skipped)" if s.skipped_units else ""),
        )
    out.show(table)
    for s in summaries:
        if s.nonfinite_points:
            out.warn(f"{s.split}: dropped {s.nonfinite_points} non-finite points")
        for file, reason in s.skipped:
            out.warn(f"{s.split}: skipped {file}: {reason}")
        earlier = [u for u in s.skipped_units if u not in s.units_this_run]
        if earlier:
            out.warn(
                f"{s.split}: {len(earlier)} units skipped by an earlier run, e.g. "
                f"{earlier[0]}; `aydiv convert --status` lists them, the same convert "
                "command without --segments/--shard retries them"
            )


def show_status(out: Output, rows: list[dict]) -> None:
    """`convert --status`: per split, what the manifest records (skipped units with why)."""
    table = Table(title="aydiv convert --status")
    for col in ("split", "state", "frames", "units done/all", "missing", "skipped"):
        table.add_column(col, justify="right" if col in ("frames",) else "left")
    for r in rows:
        table.add_row(
            r["split"],
            r["state"],
            f"{r['frames']:,}",
            f"{r['units_done']}/{r['units']}",
            str(len(r["units_missing"])),
            str(len(r["skipped_units"])),
        )
    out.show(table)
    for r in rows:
        for unit, items in r["skipped_units"].items():
            for item in items:
                out.warn(f"{r['split']}: unit {unit} skipped {item['file']}: {item['reason']}")
    out.result({"splits": rows})
