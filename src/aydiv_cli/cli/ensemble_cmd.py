"""`aydiv ensemble`: prediction files of several models fused into one."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli.cli.common import DEFAULT_CACHE_DIR, CacheDirOpt, JsonOpt, SetOpt, command
from aydiv_cli.cli.merge_opts import (
    FormatOpt,
    MergeIouOpt,
    MergeOpt,
    SourceDirOpt,
    merge_config,
)
from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError

EXAMPLE = (
    "Example: aydiv ensemble --pred runs/a/predictions/val.parquet "
    "--pred runs/b/predictions/val.parquet --weights 2,1 --merge wbf --out ens/val.parquet "
    "(then: aydiv eval --run runs/a --pred ens/val.parquet)"
)


@command
def ensemble(
    pred: Annotated[
        list[Path],
        typer.Option("--pred", metavar="FILE", help="predictions Parquet (repeat, 2 or more)"),
    ],
    out_file: Annotated[
        Path, typer.Option("--out", metavar="FILE", help="the fused predictions Parquet")
    ],
    weights: Annotated[
        str | None,
        typer.Option("--weights", metavar="W1,W2,..", help="one weight per --pred (default 1)"),
    ] = None,
    merge: MergeOpt = None,
    merge_iou: MergeIouOpt = None,
    fmt: FormatOpt = "parquet",
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            "-p",
            metavar="NAME|FILE",
            help="--format kitti: the preset of the runs (the KITTI source and eval camera)",
        ),
    ] = None,
    overrides: SetOpt = None,
    source_dir: SourceDirOpt = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    json_mode: JsonOpt = False,
) -> None:
    """Fuse the predictions of several models (3D weighted box fusion or NMS) into one file."""
    import time

    from aydiv_cli import ensemble as E
    from aydiv_cli.boxfusion import MergeConfig
    from aydiv_cli.outputs import check_format, write_format
    from aydiv_cli.predictions import write_predictions
    from aydiv_cli.submission import frame_info

    out = Output(json_mode)
    if fmt == "kitti" and preset is None:
        raise UsageError(
            "aydiv ensemble --format kitti needs --preset (and --source-dir): KITTI results are "
            "placed with the preset's camera and the KITTI calib files"
        )
    loaded = None
    if fmt == "kitti":
        from aydiv_cli.preset import loader

        loaded = loader.load(preset, overrides or [])  # preset errors before any work
    cfg = merge_config(MergeConfig(), merge, merge_iou)
    w = E.parse_weights(weights, len(pred))
    members = E.read_members(pred)
    classes = E.member_classes(members[0])
    check_format(fmt, classes, source_dir)
    import aydiv_cli.geometry  # noqa: F401  (imported before the merge is timed)
    import aydiv_cli.infer  # noqa: F401

    t0 = time.perf_counter()
    table, meta = E.ensemble(members, w, cfg)
    seconds = time.perf_counter() - t0
    frames = None
    if fmt != "parquet":
        cache = E.members_cache(cache_dir, meta)
        frame_meta = E.frame_meta_from_cache(cache, table)
        frames = frame_info(fmt, frame_meta, cache, loaded, meta["split"], source_dir)
    write_predictions(out_file, table, meta)
    written = {
        "predictions": str(out_file),
        **write_format(fmt, out_file, table, classes, frames),
    }
    doc = {
        "inputs": [{"file": str(m.path), "boxes": len(m.table)} for m in members],
        "weights": w.tolist(),
        "merge": cfg.model_dump(),
        "frames": len(table.frame_set()),
        "boxes": len(table),
        "seconds": round(seconds, 3),
        "files": written,
    }
    t = Table(title=f"aydiv ensemble ({cfg.method}, IoU {cfg.iou:g})")
    for col in ("input", "weight", "boxes"):
        t.add_column(col, justify="left" if col == "input" else "right")
    for m, wi in zip(members, w, strict=True):
        t.add_row(str(m.path), f"{wi:g}", str(len(m.table)))
    t.add_row(str(out_file), "", str(len(table)))
    out.show(t)
    for k, v in written.items():
        if k != "predictions":
            out.info(f"wrote {k}: {v}")
    out.result(doc)
