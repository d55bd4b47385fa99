"""`aydiv infer`: a trained run's predictions on a split, and the AV2 submission table.

    done = infer_run(RunDir.open("runs/x"), cache_dir, Output())   # what `aydiv infer` does
    write_av2_feather(path, done.result.table, done.result.frame_meta)

The batch inference itself is `predict.predict_cache` (shared with training's validation).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from aydiv_cli.atomic import atomic_path
from aydiv_cli.cache import FrameCache
from aydiv_cli.console import Output
from aydiv_cli.model.batch import SampleBuilder
from aydiv_cli.predict import InferResult, predict_cache
from aydiv_cli.predictions import BoxTable
from aydiv_cli.preset import loader
from aydiv_cli.preset.loader import LoadedPreset
from aydiv_cli.rundir import RunDir

AV2_COLUMNS = (
    "log_id", "timestamp_ns", "category", "tx_m", "ty_m", "tz_m", "length_m", "width_m",
    "height_m", "qw", "qx", "qy", "qz", "score",
)  # fmt: skip


@dataclass
class RunInference:
    """What `infer_run` did: one run's predictions of one split, written to `predictions`."""

    result: InferResult
    loaded: LoadedPreset
    cache: FrameCache
    role: str  # the split as asked (a role such as val, or a cache split name)
    split: str  # the cache split
    checkpoint: Path
    checkpoint_state: dict
    predictions: Path
    device: torch.device
    tta: object | None = None  # tta.TTAResult when views beside the original ran


def infer_run(
    rundir: RunDir,
    cache_dir: Path,
    out: Output,
    split: str | None = None,
    checkpoint: Path | None = None,
    target: Path | None = None,
    device: str = "auto",
    workers: int = 2,
    batch_size: int | None = None,
    tta: str | None = None,
    merge=None,
    overrides: list[str] | tuple[str, ...] = (),
) -> RunInference:
    """Predict a split (default: the preset's eval split) with a trained run's weights (default:
    best.pt, else last.pt) and write the predictions Parquet (default: RUN/predictions/SPLIT).
    `tta`: a views spec (default: the preset's `infer.tta.views`), `merge`: a
    `boxfusion.MergeConfig` (default: `infer.tta.merge`). `overrides` (`--set`) change the
    run's preset for this inference only, e.g. `model.roi_head.post.score_thresh=0.3`; an
    override that changes the model's shape makes the checkpoint not fit (one line naming the
    modules)."""
    from aydiv_cli import evaluate as M
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.device import resolve_device
    from aydiv_cli.errors import UsageError
    from aydiv_cli.model import checkpoints as C
    from aydiv_cli.model.build import build_detector
    from aydiv_cli.predictions import write_predictions
    from aydiv_cli.tta import passes, predict_tta
    from aydiv_cli.views import parse_views

    loaded = loader.load_run(rundir, overrides)
    p = loaded.preset
    if p.model is None:
        raise UsageError(f"{rundir.preset_file}: the preset has no model section")
    role = split or p.eval.split
    cache_split = M.resolve_split(loaded, role)
    dev = resolve_device(device)
    chosen = checkpoint is None
    if chosen:
        checkpoint = rundir.best_checkpoint
        if not checkpoint.is_file():
            checkpoint = rundir.last_checkpoint
    ckpt = C.read(checkpoint)
    if chosen and checkpoint == rundir.best_checkpoint:
        note_later_last(rundir, ckpt, out)
    cache = ensure_split(loaded, cache_dir, cache_split, out, str(rundir.preset_file))
    model = build_detector(loaded)
    C.load_model_state(model, ckpt, checkpoint, p, p.model)
    model.to(dev)
    builder = SampleBuilder.for_split(loaded, cache_dir, cache_split)
    bs = batch_size or p.infer.batch_size
    tcfg = p.infer.tta
    views = parse_views(tcfg.views if tta is None else tta)
    merge = merge or tcfg.merge
    n_pass = passes(len(views), tcfg.views_per_batch) if len(views) > 1 else 1
    with out.progress(f"infer {cache_split}", len(cache) * n_pass, "frames") as bar:
        done_tta = None
        if len(views) > 1:
            done_tta = predict_tta(
                model, cache, builder, list(p.dataset.classes), dev, views, merge, bs, workers,
                tcfg.views_per_batch, p.train.amp, bar.advance,
            )  # fmt: skip
            res = done_tta.result
        else:
            res = predict_cache(
                model, cache, builder, list(p.dataset.classes), dev, bs, workers,
                amp=p.train.amp, on_batch=bar.advance,
            )  # fmt: skip
    target = target or rundir.predictions(role)
    meta = {
        "preset": p.name,
        "preset_hash": loaded.hash,
        "checkpoint": str(checkpoint),
        "checkpoint_epoch": ckpt.get("epoch"),
        "checkpoint_step": ckpt.get("global_step"),
        "split": cache_split,
        "dataset": p.dataset.name,
        "classes": ",".join(p.dataset.classes),
    }
    if done_tta is not None:
        meta["tta"] = ",".join(v.name for v in views)
        meta["merge"] = merge.model_dump_json()
    write_predictions(target, res.table, meta)
    return RunInference(
        res, loaded, cache, role, cache_split, checkpoint, ckpt, target, dev, done_tta
    )


def note_later_last(rundir: RunDir, best: dict, out: Output) -> None:
    """Say so when the run's last.pt is further trained than the best.pt that inference
    takes by default: a later validation scored lower, or the run stopped (budget, Ctrl-C)
    after its last validation, so those steps were never scored."""
    from aydiv_cli.model import checkpoints as C

    step, last = best.get("global_step"), C.peek_step(rundir.last_checkpoint)
    if not isinstance(step, int) or last is None or last <= step:
        return
    val = best.get("best") or {}
    scored = (
        f", {val['name']} {val['value']:.4f} at validation"
        if isinstance(val.get("value"), int | float) and val.get("name")
        else ""
    )
    out.info(
        f"  using {rundir.best_checkpoint.name} (step {step}{scored}); "
        f"{rundir.last_checkpoint.name} is {last - step} steps further: "
        f"--checkpoint {rundir.last_checkpoint} predicts with those weights"
    )


def av2_table(table: BoxTable, frame_meta: dict[str, tuple[str, int]]) -> pa.Table:
    """The Argoverse 2 3D detection submission columns (ego frame; yaw as a z quaternion)."""
    seg = np.array([frame_meta[f][0] for f in table.frame_id], dtype=object)
    ts = np.array([frame_meta[f][1] for f in table.frame_id], dtype=np.int64) * 1000
    p = table.params
    half = p[:, 6] / 2
    zeros = np.zeros(len(p))
    cols = [
        pa.array(seg.tolist(), pa.string()),
        pa.array(ts, pa.int64()),
        pa.array(table.label.tolist(), pa.string()),
        *(pa.array(p[:, i], pa.float64()) for i in range(6)),
        pa.array(np.cos(half), pa.float64()),
        pa.array(zeros, pa.float64()),
        pa.array(zeros, pa.float64()),
        pa.array(np.sin(half), pa.float64()),
        pa.array(table.score, pa.float64()),
    ]
    return pa.table(cols, names=list(AV2_COLUMNS))


def write_av2_feather(
    path: str | os.PathLike, table: BoxTable, frame_meta: dict[str, tuple[str, int]]
) -> None:
    import pyarrow.feather as feather

    arrow = av2_table(table, frame_meta)
    with atomic_path(path) as tmp:
        feather.write_feather(arrow, tmp)
