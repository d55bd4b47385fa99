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
    "Inputs",
    "MetricResult",
    "MetricStage",
    "cameras_from_cache",
    "check_frames",
    "evaluate",
    "evaluate_cache",
    "gt_from_cache",
    "load_inputs",
    "metric_stage",
    "resolve_split",
    "score_file",
    "score_inputs",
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


class Inputs(NamedTuple):
    """What `load_inputs` reads: the predictions and their ground truth."""

    predictions: BoxTable
    predictions_metadata: dict[str, str]
    predictions_path: str
    gt: BoxTable
    gt_source: str
    cache: FrameCache | None  # the cache split the ground truth comes from, if any
    split: str | None  # its split name


def load_inputs(
    loaded: LoadedPreset | None,
    stage: MetricStage,
    pred: Path,
    cache: FrameCache | Callable[[str], FrameCache] | None = None,
    gt: Path | None = None,
    split: str | None = None,
) -> Inputs:
    """Read a predictions file and its ground truth: `gt` (reference-format Parquet) or else
    that of the preset's cache split `split`: `cache`, or `cache(split name)` once the
    predictions are read (the caller opens it, e.g. with `convert.ensure_split`: evaluating
    never converts data)."""
    classes = loaded.preset.dataset.classes if loaded is not None else stage.labels()
    predictions, meta = read_predictions(pred, classes)
    if gt is not None:
        return Inputs(predictions, meta, str(pred), read_reference_gt(gt), str(gt), None, None)
    if cache is None:
        raise ValueError("load_inputs needs the cache of the evaluated split or a gt file")
    cache_split = resolve_split(loaded, split)
    if callable(cache):
        cache = cache(cache_split)
    gt_table = gt_from_cache(cache)
    return Inputs(predictions, meta, str(pred), gt_table, str(cache.path), cache, cache_split)


def score_file(loaded: LoadedPreset | None, stage: MetricStage, *where, **kw) -> Scored:
    """Score a predictions file: `score_inputs` of `load_inputs(loaded, stage, *where, **kw)`."""
    return score_inputs(loaded, stage, load_inputs(loaded, stage, *where, **kw))


def score_inputs(loaded: LoadedPreset | None, stage: MetricStage, inputs: Inputs) -> Scored:
    """Score what `load_inputs` read. The document is what `aydiv eval` writes to
    metrics.json: `result.to_json()` plus its `inputs`."""
    predictions, cache = inputs.predictions, inputs.cache
    if cache is None:
        result = evaluate(loaded, inputs.gt, predictions, stage=stage)
    else:
        check_frames(inputs.gt, predictions, f"the cache {cache.path}", inputs.predictions_path)
        result = stage.evaluate(inputs.gt, predictions, _cameras_for(stage, cache, predictions))
    doc = result.to_json()
    doc["inputs"] = {
        "predictions": inputs.predictions_path,
        "predictions_metadata": inputs.predictions_metadata,
        "ground_truth": inputs.gt_source,
        "preset": loaded.preset.name if loaded else None,
        "preset_hash": loaded.hash if loaded else None,
        "split": inputs.split,
        "metric_config": stage.config.model_dump(mode="json"),
    }
    return Scored(result, doc, len(predictions))
