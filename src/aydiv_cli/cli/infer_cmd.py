"""`aydiv infer`: predictions of a trained run on a split, optionally with pictures."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.table import Table

from aydiv_cli.cli.common import (
    DeviceOpt,
    JsonOpt,
    LoaderWorkersOpt,
    OldLoaderWorkersOpt,
    RunCacheDirOpt,
    SetOpt,
    command,
)
from aydiv_cli.cli.loader_workers import loader_workers
from aydiv_cli.cli.merge_opts import (
    FormatOpt,
    MergeIouOpt,
    MergeOpt,
    SourceDirOpt,
    merge_config,
    tta_report,
    tta_table,
)
from aydiv_cli.cli.run_cache import run_cache_dir
from aydiv_cli.cli.train_cmd import ThreadsOpt, set_threads
from aydiv_cli.console import Output
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir

EXAMPLE = (
    "Example: aydiv infer --run runs/tiny --split val --viz runs/tiny/viz --loader-workers 2 "
    "(then: aydiv eval --run runs/tiny); TTA: aydiv infer --run runs/tiny "
    "--tta flip_y,rot:-0.3927,rot:0.3927 --merge wbf --out runs/tiny/predictions/val-tta.parquet"
)


@command
def infer(
    run: Annotated[
        Path, typer.Option("--run", metavar="DIR", help="run directory written by aydiv train")
    ],
    checkpoint: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint",
            metavar="FILE",
            help="weights to use (default: the run's best.pt, else last.pt)",
        ),
    ] = None,
    split: Annotated[
        str | None,
        typer.Option("--split", metavar="SPLIT", help="val, test or a cache split name"),
    ] = None,
    out_file: Annotated[
        Path | None,
        typer.Option(
            "--out", metavar="FILE", help="predictions Parquet (default: RUN/predictions/SPLIT)"
        ),
    ] = None,
    viz: Annotated[
        Path | None,
        typer.Option("--viz", metavar="DIR", help="write a BEV and a camera PNG per frame here"),
    ] = None,
    viz_limit: Annotated[
        int | None,
        typer.Option("--viz-limit", min=1, metavar="N", help="pictures of the first N frames"),
    ] = None,
    fmt: FormatOpt = "parquet",
    tta: Annotated[
        str | None,
        typer.Option(
            "--tta",
            metavar="SPEC",
            help="test-time views beside the original, e.g. flip_y,rot:-0.3927,rot:0.3927 "
            "(flip_x, flip_y, rot:RAD, scale:S, joined by +); default: the preset's infer.tta",
        ),
    ] = None,
    merge: MergeOpt = None,
    merge_iou: MergeIouOpt = None,
    source_dir: SourceDirOpt = None,
    cache_dir: RunCacheDirOpt = None,
    device: DeviceOpt = "auto",
    workers: LoaderWorkersOpt = None,
    old_workers: OldLoaderWorkersOpt = None,
    threads: ThreadsOpt = 1,
    batch_size: Annotated[
        int | None,
        typer.Option("--batch-size", min=1, metavar="N", help="default: the preset's infer"),
    ] = None,
    overrides: SetOpt = None,
    json_mode: JsonOpt = False,
) -> None:
    """Predict every frame of a split with a trained run; boxes in the ego frame."""
    from aydiv_cli.infer import infer_run
    from aydiv_cli.outputs import check_format, write_format
    from aydiv_cli.submission import frame_info
    from aydiv_cli.train import quiet_library_warnings

    quiet_library_warnings()
    set_threads(threads)
    out = Output(json_mode)
    workers = loader_workers(workers, old_workers, out)
    rundir = RunDir.open(run)
    cache_dir = run_cache_dir(rundir, cache_dir, out)
    run_preset = loader.load_run(rundir, overrides or []).preset
    check_format(fmt, run_preset.dataset.classes, source_dir)
    cfg = merge_config(run_preset.infer.tta.merge, merge, merge_iou)
    done = infer_run(
        rundir, cache_dir, out, split, checkpoint, out_file, device, workers, batch_size, tta, cfg,
        overrides or [],
    )  # fmt: skip
    rundir, res, p, target = RunDir(run), done.result, done.loaded.preset, done.predictions
    checkpoint, cache, cache_split, dev = done.checkpoint, done.cache, done.split, done.device
    frames = None
    if fmt != "parquet":
        frames = frame_info(fmt, res.frame_meta, cache, done.loaded, cache_split, source_dir)
    written = {
        "predictions": str(target),
        **write_format(fmt, target, res.table, p.dataset.classes, frames),
    }
    pictures = 0
    if viz is not None:
        pictures = _pictures(viz, viz_limit, cache, res, p, out)
        written["viz"] = str(viz)
    doc = {
        "run": str(rundir.path),
        "checkpoint": str(checkpoint),
        "split": cache_split,
        "frames": res.frames,
        "boxes": len(res.table),
        "seconds": round(res.seconds, 3),
        "frames_per_s": round(res.frames_per_s, 3),
        "model_frames_per_s": round(res.model_frames_per_s, 3),
        "device": str(dev),
        "pictures": pictures,
        "files": written,
    }
    if done.tta is not None:
        doc["tta"] = tta_report(done.tta)
    t = Table(title=f"aydiv infer: {p.name} {cache_split} ({checkpoint.name})")
    for col in ("frames", "boxes", "frames/s", "model frames/s", "device", "predictions"):
        t.add_column(col, justify="left" if col in ("device", "predictions") else "right")
    t.add_row(
        str(res.frames), str(len(res.table)), f"{res.frames_per_s:.2f}",
        f"{res.model_frames_per_s:.2f}", str(dev), str(target),
    )  # fmt: skip
    out.show(t)
    if done.tta is not None:
        out.show(tta_table(doc["tta"]))
    for k, v in written.items():
        if k != "predictions":
            out.info(f"wrote {k}: {v}")
    out.result(doc)


def _pictures(directory: Path, limit, cache, res, preset, out: Output) -> int:
    from aydiv_cli.viz import write_frame_pictures

    classes = list(preset.dataset.classes)
    index = {c: i for i, c in enumerate(classes)}
    table = res.table
    frames = list(table.frames or [])[: limit or None]
    n = 0
    with out.progress("pictures", len(frames), "frames") as bar:
        for fid in frames:  # a loop over frames
            sel = table.frame_id == fid
            labels = np.array([index[lb] for lb in table.label[sel]], dtype=np.int64)
            paths = write_frame_pictures(
                directory, cache.frame(fid), preset.model.voxel.point_range,
                table.params[sel], labels, table.score[sel], classes, preset.infer.viz,
            )  # fmt: skip
            n += len(paths)
            bar.advance(1)
    return n
