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
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader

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
    json_mode: JsonOpt = False,
) -> None:
    """Convert a dataset into the frame cache (resumable, parallel, atomic)."""
    out = Output(json_mode)
    if on_error not in ("fail", "skip"):
        raise UsageError(f"--on-error {on_error!r}: expected fail or skip")
    loaded = loader.load(preset, overrides or [])
    source = make_source(loaded, source_dir, on_error)  # validates --source-dir early
    splits = split or source.splits()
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
        )
        summaries.append(summary)
    if json_mode:
        out.result(
            {
                "preset": loaded.preset.name,
                "preset_hash": loaded.hash,
                "splits": [s.as_dict() for s in summaries],
            }
        )
        return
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
            "complete" if s.complete else "incomplete",
        )
    out.show(table)
    for s in summaries:
        if s.nonfinite_points:
            out.warn(f"{s.split}: dropped {s.nonfinite_points} non-finite points")
        for file, reason in s.skipped:
            out.warn(f"{s.split}: skipped {file}: {reason}")
