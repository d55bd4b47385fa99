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
    amp: bool = False,
    on_batch: Callable[[int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> InferResult:
    """Predict every frame of `cache` (or `indices`); `on_batch(n_frames)` after each batch.
    `should_stop()` true ends early (the result then covers the frames done)."""
    model.eval()
    dataset = InferDataset(cache, builder)
    if indices is not None:
        dataset = Subset(dataset, list(indices))
    loader = make_loader(dataset, batch_size, workers, pin=device.type == "cuda")
    names = np.asarray(classes, dtype=object)
    fids, labels, params, scores = [], [], [], []
    meta: dict[str, tuple[str, int]] = {}
    started = time.perf_counter()
    model_s = 0.0
    n = 0
    for batch, metas in loader:
        t0 = time.perf_counter()
        batch = batch.to(device)
        use_amp = amp and device.type == "cuda"
        with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
            outs = model.predict(batch)
        _sync(device)
        model_s += time.perf_counter() - t0
        T = batch.T_aug_from_ego.cpu().numpy()
        for i, o in enumerate(outs):  # a loop over the frames of the batch
            fid = batch.frame_ids[i]
            meta[fid] = (str(metas[i][0]), int(metas[i][1]))
            bx = o["boxes"].detach().double().cpu().numpy().reshape(-1, 7)
            if not np.allclose(T[i], np.eye(4)):
                bx = transform_boxes(bx, np.linalg.inv(T[i]))
            k = len(bx)
            fids.append(np.full(k, fid, dtype=object))
            labels.append(names[o["labels"].cpu().numpy().astype(np.int64)])
            params.append(bx)
            scores.append(o["scores"].detach().double().cpu().numpy().reshape(-1))
        n += len(outs)
        if on_batch is not None:
            on_batch(len(outs))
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
    return InferResult(table, meta, n, seconds, model_s)
