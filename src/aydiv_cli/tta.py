"""Test-time augmentation: a split predicted in several views, the views' boxes fused.

    res = predict_tta(model, cache, builder, classes, device, parse_views("flip_y"), cfg.merge)

Views run `views_per_batch` at a time (0: all) in one forward pass of `batch_size` frames x
views samples (`infer.predict_cache(views=...)`); a frame is read and decoded once per pass.
Each view's time is its pass's model time shared equally among the pass's views (exact
with `views_per_batch: 1`). Boxes are mapped back to the ego frame per sample and merged
with `boxfusion.fuse` (each view one source of weight 1).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from aydiv_cli.boxfusion import MergeConfig, fuse
from aydiv_cli.predict import InferResult, predict_cache
from aydiv_cli.predictions import merge_tables
from aydiv_cli.views import View

__all__ = ["TTAResult", "passes", "predict_tta"]


def passes(n_views: int, views_per_batch: int) -> int:
    per = views_per_batch or n_views
    return -(-n_views // per)


@dataclass
class TTAResult:
    result: InferResult  # the fused predictions; seconds and model_seconds of all passes
    views: list[View]
    view_seconds: list[float]  # model seconds per view
    view_boxes: list[int]  # boxes each view found before merging
    merge_seconds: float


def predict_tta(
    model, cache, builder, classes, device, views: list[View], merge: MergeConfig,
    batch_size: int = 4, workers: int = 0, views_per_batch: int = 0, amp: bool | str = False,
    on_batch=None,
) -> TTAResult:  # fmt: skip
    """Predict every frame of `cache` in each view and fuse the views' boxes; `on_batch(k)`
    after each batch of k frames of a pass (there are `passes(len(views), views_per_batch)`)."""
    import time

    per = views_per_batch or len(views)
    chunks = [views[i : i + per] for i in range(0, len(views), per)]
    tables, sources, view_seconds = [], [], []
    seconds = model_seconds = 0.0
    res = None
    for c, chunk in enumerate(chunks):  # a loop over passes (groups of views)
        res = predict_cache(
            model, cache, builder, classes, device, batch_size, workers, amp=amp,
            on_batch=on_batch, views=chunk,
        )  # fmt: skip
        tables.append(res.table)
        sources.append(res.view + c * per)
        view_seconds += [res.model_seconds / len(chunk)] * len(chunk)
        seconds += res.seconds
        model_seconds += res.model_seconds
    source = np.concatenate(sources)
    t0 = time.perf_counter()
    joined = merge_tables(tables).with_frames(res.table.frames)
    fused = fuse(joined, source, np.ones(len(views)), merge)
    merge_s = time.perf_counter() - t0
    out = replace(
        res, table=fused, seconds=seconds + merge_s, model_seconds=model_seconds, view=None
    )
    counts = np.bincount(source, minlength=len(views)).tolist()
    return TTAResult(out, views, view_seconds, counts, merge_s)
