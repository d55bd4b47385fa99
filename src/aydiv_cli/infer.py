"""Batch inference over a cache split: predictions in the ego frame, AV2 submission table.

    result = predict_cache(model, cache, builder, classes, device, batch_size=4, workers=2)
    write_predictions(path, result.table, {...})          # aydiv_cli.predictions
    write_av2_feather(path2, result.table, result.frame_meta)
    done = infer_run(RunDir.open("runs/x"), cache_dir, Output())   # what `aydiv infer` does

Samples are not augmented, so predictions come out in the ego frame (DESIGN §3); boxes of an
augmented sample are mapped back with `inv(T_aug_from_ego)` all the same (test-time views,
`predict_cache(views=...)` and `aydiv_cli.tta`, rely on that). Frames are read and
decoded by DataLoader workers while the model runs. Throughput is reported for the whole
loop (frames/s, reading included) and for the model alone.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import DataLoader, Subset

from aydiv_cli.atomic import atomic_path
from aydiv_cli.cache import FrameCache
from aydiv_cli.config.loader import LoadedPreset
from aydiv_cli.console import Output
from aydiv_cli.data.dataset import InferDataset, collate_infer, worker_init
from aydiv_cli.model.batch import SampleBuilder, _transform_boxes
from aydiv_cli.predictions import BoxTable
from aydiv_cli.rundir import RunDir
from aydiv_cli.train.amp import amp_policy

AV2_COLUMNS = (
    "log_id", "timestamp_ns", "category", "tx_m", "ty_m", "tz_m", "length_m", "width_m",
    "height_m", "qw", "qx", "qy", "qz", "score",
)  # fmt: skip


@dataclass
class InferResult:
    table: BoxTable
    frame_meta: dict[str, tuple[str, int]]  # frame_id -> (segment, timestamp_us)
    frames: int
    seconds: float
    model_seconds: float
    per_frame: list[dict] = field(default_factory=list)  # only when keep_frames
    view: np.ndarray | None = None  # (N,) view index of each box, only with views

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def model_frames_per_s(self) -> float:
        return self.frames / self.model_seconds if self.model_seconds > 0 else 0.0


def make_loader(dataset, batch_size: int, workers: int, pin: bool = False) -> DataLoader:
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=False,
        num_workers=workers,
        collate_fn=collate_infer,
        worker_init_fn=worker_init if workers else None,
        pin_memory=pin,
        prefetch_factor=2 if workers else None,
    )


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def predict_batch(model, batch, device: torch.device, precision):
    """The model on one batch under `precision` (`train.amp.amp_policy`): per sample (boxes
    (K, 7) in the ego frame, class index (K,), score (K,)), and the seconds it took. Boxes of
    an augmented sample are mapped back with `inv(T_aug_from_ego)`."""
    t0 = time.perf_counter()
    batch = batch.to(device)
    with precision.autocast():
        outs = model.predict(batch)
    _sync(device)
    seconds = time.perf_counter() - t0
    T = batch.T_aug_from_ego.cpu().numpy()
    result = []
    for i, o in enumerate(outs):  # a loop over the samples of the batch
        bx = o["boxes"].detach().double().cpu().numpy().reshape(-1, 7)
        if not np.allclose(T[i], np.eye(4)):
            bx = _transform_boxes(bx, np.linalg.inv(T[i]))
        lab = o["labels"].cpu().numpy().astype(np.int64)
        result.append((bx, lab, o["scores"].detach().double().cpu().numpy().reshape(-1)))
    return result, seconds


@torch.no_grad()
def predict_cache(
    model: torch.nn.Module,
    cache: FrameCache,
    builder: SampleBuilder,
    classes: list[str],
    device: torch.device,
    batch_size: int = 4,
    workers: int = 0,
    indices=None,
    amp: bool | str = False,
    on_batch: Callable[[int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    views: list | None = None,
) -> InferResult:
    """Predict every frame of `cache` (or `indices`); `on_batch(n_frames)` after each batch.
    `should_stop()` true ends early (the result then covers the frames done). `amp`: the
    preset's `train.amp` (`train.amp.amp_policy`). `views` (`aydiv_cli.views.View`): every
    frame is seen in each, batched together (`batch_size` frames x len(views) samples a
    forward); `result.view` says which view found each box."""
    from aydiv_cli.views import ViewDataset

    model.eval()
    precision = amp_policy(amp, device)
    dataset = InferDataset(cache, builder)
    if indices is not None:
        dataset = Subset(dataset, list(indices))
    nv = 1 if views is None else len(views)
    if views is not None:
        dataset = ViewDataset(dataset, views)
        batch_size *= nv
    loader = make_loader(dataset, batch_size, workers, pin=device.type == "cuda")
    names = np.asarray(classes, dtype=object)
    fids, labels, params, scores, seen_in = [], [], [], [], []
    meta: dict[str, tuple[str, int]] = {}
    started = time.perf_counter()
    model_s = 0.0
    n = 0
    for batch, metas in loader:
        outs, dt = predict_batch(model, batch, device, precision)
        model_s += dt
        for i, (bx, lab, sc) in enumerate(outs):  # a loop over the frames of the batch
            fid = batch.frame_ids[i]
            meta[fid] = (str(metas[i][0]), int(metas[i][1]))
            fids.append(np.full(len(bx), fid, dtype=object))
            labels.append(names[lab])
            params.append(bx)
            scores.append(sc)
            seen_in.append(np.full(len(bx), i % nv))
        n += len(outs) // nv
        if on_batch is not None:
            on_batch(len(outs) // nv)
        if should_stop is not None and should_stop():
            break
    seconds = time.perf_counter() - started
    if fids:
        table = BoxTable(
            np.concatenate(fids), np.concatenate(labels), np.concatenate(params),
            score=np.concatenate(scores),
        )  # fmt: skip
    else:
        table = BoxTable.empty()
    table = table.with_frames(list(meta))
    view = None
    if views is not None:
        view = np.concatenate(seen_in) if seen_in else np.zeros(0, np.int64)
    return InferResult(table, meta, n, seconds, model_s, view=view)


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
    from aydiv_cli import metrics as M
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.errors import UsageError
    from aydiv_cli.model.detector import build_detector
    from aydiv_cli.predictions import write_predictions
    from aydiv_cli.train import checkpoints as C
    from aydiv_cli.train.distributed import resolve_device
    from aydiv_cli.tta import passes, predict_tta
    from aydiv_cli.views import parse_views

    loaded = rundir.load_preset(overrides)
    p = loaded.preset
    if p.model is None:
        raise UsageError(f"{rundir.preset_file}: the preset has no model section")
    role = split or p.eval.split
    cache_split = M.resolve_split(loaded, role)
    dev = resolve_device(device)
    if checkpoint is None:
        checkpoint = rundir.best_checkpoint
        if not checkpoint.is_file():
            checkpoint = rundir.last_checkpoint
    ckpt = C.read(checkpoint)
    cache = ensure_split(loaded, cache_dir, cache_split, out, str(rundir.preset_file))
    model = build_detector(loaded)
    C.load_model_state(model, ckpt, checkpoint, p, p.model)
    model.to(dev)
    builder = model.sample_builder_for(loaded, cache_dir, cache_split)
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


def merge_tables(tables: list[BoxTable]) -> BoxTable:
    """Predictions of several processes into one table (frames in the given order)."""
    frames = [f for t in tables for f in (t.frames or ())]
    nonempty = [t for t in tables if len(t)]
    if not nonempty:
        return BoxTable.empty().with_frames(frames)
    return BoxTable(
        np.concatenate([t.frame_id for t in nonempty]),
        np.concatenate([t.label for t in nonempty]),
        np.concatenate([t.params for t in nonempty]),
        score=np.concatenate([t.score for t in nonempty]),
        frames=frames,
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
