"""Pictures of one cached frame, without a model (`aydiv show`): the calibration check.

After converting a dataset, a user looks at one frame: the LiDAR points projected into each
camera coloured by depth, the ground-truth boxes' corners projected into the images, and the
bird's-eye view with points, boxes and heading arrows (`viz.write_frame_pictures`, the same
drawing as `aydiv infer --viz`). Every ground-truth box is drawn, with its class name;
boxes of a category the preset does not train on are grey and named by their category, so
a wrong label mapping shows too. With a predictions Parquet file (`aydiv infer`'s format,
or any detector's) its boxes of that frame are drawn in a colour per class with their
scores, from `infer.viz.min_score`.

The frame is `frame_id` (exactly as in the cache) or `index` (0-based, negative counts from
the end); neither means the first frame. A predictions file is checked against the split:
a frame it holds that the split does not is a usage error (a file of another split).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aydiv_cli.cache.reader import FrameCache
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.predictions import read_predictions
from aydiv_cli.viz import write_frame_pictures


@dataclass(frozen=True)
class Shown:
    """What `show_frame` drew."""

    frame_id: str
    index: int
    ground_truth: int  # boxes drawn (every category)
    predictions: int | None  # the frame's boxes in the predictions file; None without one
    files: list[Path]


def pick_frame(cache: FrameCache, split: str, frame_id: str | None, index: int | None) -> int:
    """The position in `cache` of the frame asked for; UsageError naming what is there."""
    n = len(cache)
    if n == 0:
        raise UsageError(f"{cache.path}: split {split!r} holds no frames")
    if frame_id is not None:
        if frame_id in cache.frame_ids:
            return cache.index_of(frame_id)
        raise UsageError(
            f"--frame {frame_id!r}: no such frame in split {split!r} ({cache.path}, {n} frames, "
            f"e.g. {cache.frame_ids[0]!r}); or pick one with --index 0..{n - 1}"
        )
    i = 0 if index is None else index
    if not -n <= i < n:
        raise UsageError(f"--index {i}: split {split!r} has {n} frames (--index 0..{n - 1})")
    return i % n


def frame_predictions(
    path: Path, classes: list[str], cache: FrameCache, split: str, frame_id: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The boxes (M, 7), class indices and scores of `frame_id` in a predictions file whose
    frames must all belong to the split."""
    table, _ = read_predictions(path, classes)
    known = set(cache.frame_ids)
    frames = sorted(set(table.frame_id.tolist()))
    unknown = [f for f in frames if f not in known]
    if unknown:
        raise UsageError(
            f"{path}: {len(unknown)} of its {len(frames)} frames are not in split {split!r} "
            f"({cache.path}), e.g. {unknown[0]!r}: predictions of another split? "
            "give the --split they were made on"
        )
    sel = table.frame_id == frame_id
    index = {c: i for i, c in enumerate(classes)}
    labels = np.array([index[lb] for lb in table.label[sel]], dtype=np.int64)
    return table.params[sel], labels, table.score[sel]


def show_frame(
    cache: FrameCache,
    split: str,
    preset,
    out_dir: Path,
    frame_id: str | None = None,
    index: int | None = None,
    pred: Path | None = None,
) -> Shown:
    """Write `<frame>_bev.png` and `<frame>_<camera>.png` of one frame into `out_dir`."""
    i = pick_frame(cache, split, frame_id, index)
    frame = cache[i]
    classes = list(preset.dataset.classes)
    boxes = labels = scores = None
    if pred is not None:
        boxes, labels, scores = frame_predictions(pred, classes, cache, split, frame.frame_id)
    for cam in frame.cameras:  # a bad image is named before anything is written
        try:
            cam.decode()
        except ValueError as e:
            raise DataError(f"{cache.path}: frame {frame.frame_id!r}: {e}") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    files = write_frame_pictures(
        out_dir, frame, preset.model.voxel.point_range, boxes, labels, scores, classes,
        preset.infer.viz, ground_truth="all", lidar_on_camera=True,
        max_depth=preset.depth.eval.max_depth,
    )  # fmt: skip
    n_pred = None if boxes is None else len(boxes)
    return Shown(frame.frame_id, i, len(frame.boxes), n_pred, files)
