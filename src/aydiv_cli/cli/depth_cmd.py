"""`aydiv depth`: write the depth cache; `aydiv depth train`; `aydiv depth eval`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli import procs
from aydiv_cli.cli.common import (
    DEFAULT_CACHE_DIR,
    CacheDirOpt,
    DeviceOpt,
    JsonOpt,
    PresetOpt,
    SetOpt,
    WorkersOpt,
    command,
)
from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader

EXAMPLE = (
    "Example: aydiv depth --preset synth-tiny --method ip_basic --viz aydiv-data/viz/depth "
    "--workers 2"
)
TRAIN_EXAMPLE = "Example: aydiv depth train --preset synth-tiny --out aydiv-data/runs/depth-tiny"
EVAL_EXAMPLE = "Example: aydiv depth eval --preset synth-tiny --method learned --json"

MethodOpt = Annotated[
    str | None,
    typer.Option(
        "--method",
        metavar="NAME",
        help="depth stage: ip_basic | learned | none | a plugin's (default: the preset's "
        "depth.method)",
    ),
]
VizOpt = Annotated[
    Path | None,
    typer.Option(
        "--viz", metavar="DIR", help="write coloured depth pictures beside the images into DIR"
    ),
]
VizFramesOpt = Annotated[
    int,
    typer.Option("--viz-frames", min=0, metavar="N", help="frames (per split) to draw with --viz"),
]

app = typer.Typer(
    help="Depth completion: LiDAR projected into the cameras and densified, cached per "
    "(frame, camera) for the image branch.",
    invoke_without_command=True,
    epilog=EXAMPLE,
)


def _load(preset: str, overrides: list[str] | None, method: str | None):
    # --method first, so that --set depth.method.config.* applies to the chosen method
    sets = [f"depth.method.name={method}"] if method is not None else []
    return loader.load(preset, [*sets, *(overrides or [])])


@app.callback()
@command
def depth(
    ctx: typer.Context,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            "-p",
            metavar="NAME|FILE",
            help="built-in preset name (see `aydiv presets list`) or path to a YAML file",
        ),
    ] = None,
    method: MethodOpt = None,
    split: Annotated[
        list[str] | None,
        typer.Option(
            "--split",
            metavar="SPLIT",
            help="split(s) (repeatable; default: the preset's train and val)",
        ),
    ] = None,
    overrides: SetOpt = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    workers: WorkersOpt = 1,
    device: DeviceOpt = "auto",
    viz: VizOpt = None,
    viz_frames: VizFramesOpt = 4,
    json_mode: JsonOpt = False,
) -> None:
    """Write the depth cache of a preset's splits (resumable, parallel, atomic).

    Sparse depth (every LiDAR point projected into every camera, nearest point per pixel)
    is completed by the preset's depth method and stored as 16-bit PNG (metres x 256,
    0 = none) in <cache-dir>/<dataset>/<split>/depth-<method>-<key>/.
    """
    if ctx.invoked_subcommand is not None:
        return
    if preset is None:
        raise UsageError("aydiv depth needs --preset (or a subcommand: train, eval; see --help)")
    from aydiv_cli.depth.build import build_depth_cache
    from aydiv_cli.depth.maps import make_stage

    out = Output(json_mode)
    loaded = _load(preset, overrides, method)
    stage = make_stage(loaded, device, preset)
    roles = loaded.preset.dataset.splits
    splits = split or list(dict.fromkeys([roles.train, roles.val]))
    summaries = []
    for s in splits:
        summary = build_depth_cache(loaded, cache_dir, s, out, stage, workers, device, preset)
        summaries.append(summary)
        if viz is not None and viz_frames > 0:
            _cache_pictures(loaded, cache_dir, s, stage, viz, viz_frames, out, preset)
    table = Table(title=f"aydiv depth: {loaded.preset.name} ({stage.name}) -> {cache_dir}")
    cols = ("split", "frames", "images", "sparse px", "dense px", "shards new/done", "frames/s")
    for col in (*cols, "seconds", "state"):
        table.add_column(col, justify="left" if col in ("split", "state") else "right")
    for s in summaries:
        table.add_row(
            s.split,
            f"{s.frames:,}",
            f"{s.images:,}",
            f"{100 * s.sparse_density:.1f}%",
            f"{100 * s.dense_density:.1f}%",
            f"{s.units_done}/{s.units_already_complete}",
            "-" if s.frames_per_s is None else f"{s.frames_per_s:.1f}",
            f"{s.seconds:.1f}",
            "complete" if s.complete else "incomplete",
        )
    out.show(table)
    for s in summaries:
        out.info(f"{s.split}: {s.path}")
        if s.frames_without_cameras or s.frames_without_points:
            out.warn(
                f"{s.split}: {s.frames_without_cameras} frames without cameras and "
                f"{s.frames_without_points} without points have empty depth entries"
            )
    out.result(
        {
            "preset": loaded.preset.name,
            "preset_hash": loaded.hash,
            "method": stage.name,
            "splits": [s.as_dict() for s in summaries],
        }
    )


def _cache_pictures(loaded, cache_dir, split, stage, viz_dir, n, out, preset_ref) -> None:
    """Pictures of the first n frames, the completed depth read back from the cache."""
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.depth.cache import DepthCache
    from aydiv_cli.depth.sparse import sparse_depth
    from aydiv_cli.depth.viz import depth_picture, picture_path
    from aydiv_cli.depthmap import decode_depth_png
    from aydiv_cli.png import write_png

    frames = ensure_split(loaded, cache_dir, split, out, preset_ref)
    cache = DepthCache.open(cache_dir, loaded.preset.dataset.name, split, stage)
    max_depth = loaded.preset.depth.eval.max_depth
    written = 0
    for i in range(min(n, len(frames))):
        frame = frames[i]
        for cam in frame.cameras:
            dense = cache.get(frame.frame_id, cam.name)
            if dense is None:
                continue
            gt = decode_depth_png(cam.depth_gt) if cam.depth_gt is not None else None
            pic = depth_picture(
                cam.decode(), sparse_depth(frame.points, cam), dense, gt, max_depth, stage.name
            )
            write_png(picture_path(viz_dir, frame.frame_id, cam.name, stage.name), pic)
            written += 1
    out.info(f"{split}: {written} depth pictures in {viz_dir}")


@app.command("train", epilog=TRAIN_EXAMPLE)
@command
def train(
    preset: PresetOpt,
    out_dir: Annotated[
        Path | None,
        typer.Option(
            "--out", metavar="DIR", help="run directory (default: aydiv-data/runs/depth-<preset>)"
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="continue from <out>/checkpoints/last.pt")
    ] = False,
    stop_at: Annotated[
        int | None,
        typer.Option(
            "--stop-at",
            min=1,
            metavar="STEP",
            help="stop (and checkpoint) after this step, e.g. to fit a time slot; "
            "--resume continues exactly",
        ),
    ] = None,
    overrides: SetOpt = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    device: DeviceOpt = "auto",
    json_mode: JsonOpt = False,
) -> None:
    """Train the `learned` depth completion network on the preset's train split."""
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.depth.train import check_run_dir, train_depth
    from aydiv_cli.depth.weights import default_run_dir

    out = Output(json_mode)
    loaded = loader.load(preset, overrides or [])
    run_dir = out_dir if out_dir is not None else default_run_dir(loaded.preset.name)
    check_run_dir(run_dir, resume)
    frames = ensure_split(loaded, cache_dir, loaded.preset.dataset.splits.train, out, preset)
    summary = train_depth(loaded, frames, run_dir, out, device, resume, stop_at)
    table = Table(title=f"aydiv depth train: {loaded.preset.name}")
    for col in ("steps", "images", "supervision", "device", "last loss", "steps/s", "seconds"):
        table.add_column(col, justify="right")
    table.add_row(
        f"{summary['start_step']} -> {summary['step']} / {summary['steps']}",
        str(summary["images"]),
        summary["supervision"],
        summary["device"],
        f"{summary['last_loss']:.4f}",
        f"{summary['steps_per_s']:.2f}" if summary["steps_per_s"] else "-",
        f"{summary['seconds']:.1f}",
    )
    out.show(table)
    out.info(f"checkpoint: {summary['checkpoint']}")
    if summary["interrupted"]:  # Ctrl-C / SIGTERM: checkpointed at the step boundary
        again = procs.rerun_command() + ("" if resume else " --resume")
        out.info(f"interrupted at step {summary['step']}; to continue, run: {again}")
        out.result({"preset": loaded.preset.name, "preset_hash": loaded.hash, **summary})
        raise typer.Exit(procs.exit_code())
    if not summary["complete"]:
        out.info(f"to continue: aydiv depth train --preset {preset} --out {run_dir} --resume")
    else:
        ckpt = summary["checkpoint"]
        hint = "" if out_dir is None else f" --set depth.method.config.checkpoint={ckpt}"
        out.info(f"to score it: aydiv depth eval --preset {preset} --method learned{hint}")
    out.result({"preset": loaded.preset.name, "preset_hash": loaded.hash, **summary})


@app.command("eval", epilog=EVAL_EXAMPLE)
@command
def evaluate(
    preset: PresetOpt,
    method: MethodOpt = None,
    split: Annotated[
        str | None,
        typer.Option("--split", metavar="SPLIT", help="split to score (default: the preset's val)"),
    ] = None,
    gt: Annotated[
        str | None,
        typer.Option(
            "--gt",
            metavar="auto|dense|lidar",
            help="auto | dense (source's dense GT) | lidar (held-out points); "
            "default: the preset's depth.eval.gt",
        ),
    ] = None,
    overrides: SetOpt = None,
    cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR,
    device: DeviceOpt = "auto",
    viz: VizOpt = None,
    viz_frames: VizFramesOpt = 4,
    json_mode: JsonOpt = False,
) -> None:
    """Score a depth method: MAE, RMSE (mm), iMAE, iRMSE (1/km), overall and by distance."""
    from aydiv_cli.depth.evaluate import evaluate_depth
    from aydiv_cli.depth.maps import make_stage

    out = Output(json_mode)
    loaded = _load(preset, overrides, method)
    stage = make_stage(loaded, device, preset)
    split = split or loaded.preset.dataset.splits.val
    res = evaluate_depth(
        loaded, cache_dir, split, out, stage, gt, viz, viz_frames if viz else 0, preset
    )
    table = Table(
        title=f"aydiv depth eval: {res['preset']} {res['split']} ({res['method']}, GT "
        f"{res['gt']} <= {res['max_depth']:g} m, {res['images']} images)"
    )
    for col in ("range (m)", "MAE mm", "RMSE mm", "iMAE 1/km", "iRMSE 1/km", "pixels", "coverage"):
        table.add_column(col, justify="left" if col == "range (m)" else "right")

    def row(name, r):
        def f(v, fmt):
            return "-" if v is None else format(v, fmt)

        table.add_row(
            name,
            f(r["mae_mm"], ".1f"),
            f(r["rmse_mm"], ".1f"),
            f(r["imae_1km"], ".2f"),
            f(r["irmse_1km"], ".2f"),
            f"{r['pixels']:,}",
            f(r["coverage"], ".1%"),
        )

    row("all", res["overall"])
    for name, r in res["bands"].items():
        row(name, r)
    out.show(table)
    if res["ms_per_image"] is not None:
        out.info(f"{res['ms_per_image']:.1f} ms per image for {res['method']}")
    if res["pictures"]:
        out.info(f"{res['pictures']} depth pictures in {viz}")
    out.result({"preset_hash": loaded.hash, **res})
