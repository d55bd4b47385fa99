"""`aydiv show`: BEV and camera pictures of one cached frame's ground truth, no model."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from aydiv_cli.cli.common import (
    DEFAULT_CACHE_DIR,
    CacheDirOpt,
    JsonOpt,
    PresetOpt,
    SetOpt,
    command,
)
from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader

EXAMPLE = (
    "Example: aydiv show --preset synth-tiny --split val --index 3 --out viz/show "
    "(with a predictions file: --pred runs/tiny/predictions/val.parquet)"
)


def _cached_splits(cache_dir: Path, dataset: str) -> list[str]:
    root = cache_dir / dataset
    return sorted(p.parent.name for p in root.glob("*/manifest.json")) if root.is_dir() else []


def open_cache(loaded, cache_dir: Path, split: str, out: Output, preset_ref: str, asked: bool):
    """The split's frame cache; a synthetic one is generated when missing, a real one not
    converted yet is a usage error naming the cached splits and the convert command
    (`asked`: the split came from --split, not from the preset's eval.split)."""
    from aydiv_cli.cache.reader import open_split
    from aydiv_cli.convert import ensure_split, make_source

    dataset = loaded.preset.dataset.name
    cache = open_split(cache_dir, dataset, split)
    if cache is not None:
        return cache
    if loaded.preset.source.stage_class("source").needs_source_dir:
        have = _cached_splits(cache_dir, dataset)
        there = f"cached: {', '.join(have)}" if have else "nothing is cached"
        what = f"--split {split}" if asked else f"split {split!r} (the preset's eval.split)"
        raise UsageError(
            f"{what}: no frame cache of split {split!r} for preset {preset_ref!r} in "
            f"{cache_dir / dataset} ({there}); convert it with: aydiv convert --preset "
            f"{preset_ref} --split {split} --source-dir DIR --cache-dir {cache_dir}"
        )
    source = make_source(loaded, None, "fail")
    if split not in source.splits():
        have = ", ".join(source.splits())
        raise UsageError(f"--split {split}: source {source.name!r} has no split (it has: {have})")
    return ensure_split(loaded, cache_dir, split, out, preset_ref)


@command
def show(
    preset: PresetOpt,
    out_dir: Annotated[
        Path, typer.Option("--out", metavar="DIR", help="folder the pictures are written into")
    ],
    split: Annotated[
        str | None,
        typer.Option(
            "--split", metavar="SPLIT", help="split or role (default: the preset's eval.split)"
        ),
    ] = None,
    frame: Annotated[
        str | None,
        typer.Option("--frame", metavar="ID", help="frame id as in the cache, e.g. seg/1700..."),
    ] = None,
    index: Annotated[
        int | None,
        typer.Option(
            "--index", metavar="N", help="frame position, 0-based (-1: the last); default 0"
        ),
    ] = None,
    pred: Annotated[
        Path | None,
        typer.Option(
            "--pred", metavar="FILE", help="predictions Parquet of this split: draw its boxes too"
        ),
    ] = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    overrides: SetOpt = None,
    json_mode: JsonOpt = False,
) -> None:
    """Draw a cached frame: LiDAR points by depth and ground-truth boxes in every camera, and
    the bird's-eye view with points, boxes, heading arrows and class names; with --pred also
    a predictions file's boxes and scores (from infer.viz.min_score, settable with --set).
    """
    from aydiv_cli.evaluate import resolve_split
    from aydiv_cli.show import show_frame

    if frame is not None and index is not None:
        raise UsageError("give --frame ID or --index N, not both")
    if pred is not None and not pred.is_file():
        raise UsageError(f"--pred {pred}: no such file")
    out = Output(json_mode)
    loaded = loader.load(preset, overrides or [])
    cache_split = resolve_split(loaded, split)
    cache = open_cache(loaded, cache_dir, cache_split, out, preset, split is not None)
    shown = show_frame(cache, cache_split, loaded.preset, out_dir, frame, index, pred)
    drawn = "" if shown.predictions is None else f", {shown.predictions} predicted"
    out.info(
        f"{cache_split} frame {shown.index} ({shown.frame_id}): {shown.ground_truth} "
        f"ground-truth boxes{drawn}"
    )
    for path in shown.files:
        out.info(f"wrote {path}")
    out.result(
        {
            "preset": loaded.preset.name,
            "split": cache_split,
            "frame_id": shown.frame_id,
            "index": shown.index,
            "ground_truth_boxes": shown.ground_truth,
            "predicted_boxes": shown.predictions,
            "files": [str(p) for p in shown.files],
        }
    )
