"""Options shared by `aydiv infer --tta` and `aydiv ensemble`: merge method, IoU, format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli.boxfusion import MergeConfig, parse_merge_iou

FormatOpt = Annotated[
    str,
    typer.Option(
        "--format",
        metavar="parquet|waymo|av2|kitti",
        help="also write a leaderboard submission beside the predictions Parquet: waymo .bin "
        "(Objects protobuf), av2 .feather, kitti folder of label_2-style .txt",
    ),
]
SourceDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--source-dir", metavar="DIR", help="--format kitti: the KITTI folder (calib files)"
    ),
]
MergeOpt = Annotated[
    str | None,
    typer.Option(
        "--merge",
        metavar="wbf|nms",
        help="how boxes of views/models merge: 3D weighted box fusion or NMS "
        "(default wbf; infer: the preset's infer.tta.merge)",
    ),
]
MergeIouOpt = Annotated[
    str | None,
    typer.Option(
        "--merge-iou",
        metavar="T|CLASS=T,..",
        help="BEV IoU that clusters boxes, for every class and/or per class "
        "(default 0.55; infer: the preset's infer.tta.merge)",
    ),
]


def merge_config(base: MergeConfig, method: str | None, iou: str | None) -> MergeConfig:
    """`base` with the command line's --merge / --merge-iou applied."""
    from aydiv_cli.errors import UsageError

    cfg = base
    if method is not None:
        if method not in ("wbf", "nms"):
            raise UsageError(f"--merge {method!r}: expected wbf or nms")
        cfg = cfg.model_copy(update={"method": method})
    return cfg if iou is None else parse_merge_iou(iou, cfg)


def tta_report(t) -> dict:
    """The JSON of a `tta.TTAResult`: per view its name, model seconds and boxes."""
    frames = max(t.result.frames, 1)
    return {
        "views": [
            {
                "view": v.name,
                "model_seconds": round(s, 3),
                "model_ms_per_frame": round(1000 * s / frames, 2),
                "boxes": n,
            }
            for v, s, n in zip(t.views, t.view_seconds, t.view_boxes, strict=True)
        ],
        "merge_seconds": round(t.merge_seconds, 3),
    }


def tta_table(report: dict) -> Table:
    t = Table(title="test-time views")
    for col in ("view", "model ms/frame", "boxes"):
        t.add_column(col, justify="left" if col == "view" else "right")
    for v in report["views"]:
        t.add_row(v["view"], f"{v['model_ms_per_frame']:.1f}", str(v["boxes"]))
    return t
