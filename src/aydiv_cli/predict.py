"""Batch inference over a cache split: a model's predictions, in the ego frame, per frame.

    result = predict_cache(model, cache, builder, classes, device, batch_size=4, workers=2)
    write_predictions(path, result.table, {...})          # aydiv_cli.predictions

Below both training (validation predicts the val split) and `aydiv infer` (`infer.infer_run`).
Samples are not augmented, so predictions come out in the ego frame; boxes of an augmented
sample are mapped back with `inv(T_aug_from_ego)` all the same. Frames are read and decoded by
DataLoader workers while the model runs. Throughput is reported for the whole loop (frames/s,
reading included) and for the model alone.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from aydiv_cli.cache import FrameCache
from aydiv_cli.data.dataset import InferDataset, collate_infer, worker_init
from aydiv_cli.model.amp import amp_policy
from aydiv_cli.model.batch import SampleBuilder, transform_boxes
from aydiv_cli.predictions import BoxTable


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
    """The model on one batch under `precision` (`model.amp.amp_policy`): per sample (boxes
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
            bx = transform_boxes(bx, np.linalg.inv(T[i]))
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
    preset's `train.amp` (`model.amp.amp_policy`). `views` (`aydiv_cli.views.View`): every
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
