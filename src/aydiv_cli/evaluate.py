"""Evaluation: run the preset's metric stage on predictions (cores in `aydiv_cli.metrics`).

For code (training-time validation, notebooks):

    from aydiv_cli import evaluate
    result = evaluate.evaluate_cache(loaded_preset, cache, predictions)   # GT from a cache
    result = evaluate.evaluate(loaded_preset, gt, predictions)            # GT as a BoxTable
    name, value = result.headline        # e.g. ("mAPH_L2", 0.61)
    result.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["APH"]

The metric and its config come from the preset's `eval` section. `predictions` is a
`aydiv_cli.predictions.BoxTable` with scores (what `read_predictions` returns).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from aydiv_cli.cache import FrameCache
from aydiv_cli.contracts.metric import Curve, MetricResult, MetricStage
from aydiv_cli.errors import DataError
from aydiv_cli.metrics.groundtruth import FrameCameras, cameras_from_cache, gt_from_cache
from aydiv_cli.predictions import BoxTable, read_predictions, read_reference_gt
from aydiv_cli.preset.loader import LoadedPreset

__all__ = [
    "Curve",
    "FrameCameras",
    "MetricResult",
    "MetricStage",
    "cameras_from_cache",
    "check_frames",
    "evaluate",
    "evaluate_cache",
    "gt_from_cache",
    "metric_stage",
    "resolve_split",
    "score_file",
]


def metric_stage(loaded: LoadedPreset) -> MetricStage:
    """The preset's metric stage (`eval.metric`), configured."""
    return loaded.preset.eval.metric.create("metric")


def resolve_split(loaded: LoadedPreset, split: str | None = None) -> str:
    """A split role (train / val / test, see `dataset.splits`) or a cache split name."""
    split = split or loaded.preset.eval.split
    roles = loaded.preset.dataset.splits
    if split in type(roles).model_fields and getattr(roles, split) is not None:
        return getattr(roles, split)
    return split


def check_frames(gt: BoxTable, pred: BoxTable, gt_source: str, pred_source: str) -> None:
    """Predictions must be for frames of the ground truth (when its frames are known)."""
    if gt.frames is None or len(pred) == 0:
        return
    known = set(gt.frames)
    unknown = sorted({f for f in pred.frame_id.tolist() if f not in known})
    if unknown:
        raise DataError(
            f"{pred_source}: {len(unknown)} predicted frame(s) are not in {gt_source} "
            f"({len(known)} frames), e.g. {unknown[0]!r}"
        )


def evaluate(
    loaded: LoadedPreset | None,
    gt: BoxTable,
    pred: BoxTable,
    cameras: FrameCameras | None = None,
    stage: MetricStage | None = None,
) -> MetricResult:
    """Score `pred` against `gt` with the preset's metric (or `stage`: `loaded` may be None)."""
    stage = stage or metric_stage(loaded)
    check_frames(gt, pred, "the ground truth", "the predictions")
    return stage.evaluate(gt, pred, cameras)


def evaluate_cache(
    loaded: LoadedPreset,
    cache: FrameCache | str | os.PathLike,
    pred: BoxTable,
    stage: MetricStage | None = None,
    pred_source: str = "the predictions",
) -> MetricResult:
    """Score `pred` against the ground truth of a cache split (`FrameCache` or its path)."""
    cache = cache if isinstance(cache, FrameCache) else FrameCache(Path(cache))
    stage = stage or metric_stage(loaded)
    gt = gt_from_cache(cache)
    check_frames(gt, pred, f"the cache {cache.path}", pred_source)
    cameras = _cameras_for(stage, cache, pred)
    return stage.evaluate(gt, pred, cameras)


def _cameras_for(stage: MetricStage, cache: FrameCache, pred: BoxTable) -> FrameCameras | None:
    if not stage.needs_cameras:
        return None
    return cameras_from_cache(cache, getattr(stage.config, "camera", None))


class Scored(NamedTuple):
    result: MetricResult
    doc: dict[str, Any]  # what metrics.json holds
    predictions: int  # boxes scored


def score_file(
    loaded: LoadedPreset | None,
    stage: MetricStage,
    pred: Path,
    cache: FrameCache | Callable[[str], FrameCache] | None = None,
    gt: Path | None = None,
    split: str | None = None,
) -> Scored:
    """Score a predictions file: against `gt` (reference-format Parquet) or else the ground
    truth of the preset's cache split `split`: `cache`, or `cache(split name)` once the
    predictions are read (the caller opens it, e.g. with `convert.ensure_split`: evaluating
    never converts data). The document is what `aydiv eval` writes to metrics.json:
    `result.to_json()` plus its `inputs`."""
    classes = loaded.preset.dataset.classes if loaded is not None else stage.labels()
    predictions, pred_meta = read_predictions(pred, classes)
    if gt is not None:
        result = evaluate(loaded, read_reference_gt(gt), predictions, stage=stage)
        gt_source, cache_split = str(gt), None
    else:
        cache_split = resolve_split(loaded, split)
        if cache is None:
            raise ValueError("score_file needs the cache of the evaluated split or a gt file")
        if callable(cache):
            cache = cache(cache_split)
        result = evaluate_cache(loaded, cache, predictions, stage=stage, pred_source=str(pred))
        gt_source = str(cache.path)
    doc = result.to_json()
    doc["inputs"] = {
        "predictions": str(pred),
        "predictions_metadata": pred_meta,
        "ground_truth": gt_source,
        "preset": loaded.preset.name if loaded else None,
        "preset_hash": loaded.hash if loaded else None,
        "split": cache_split,
        "metric_config": stage.config.model_dump(mode="json"),
    }
    return Scored(result, doc, len(predictions))
