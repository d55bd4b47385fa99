"""Depth maps of a frame: what the detector's data pipeline calls, cached or on the fly.

    stage = make_stage(loaded)                       # the preset's depth.method
    cache = DepthCache.find(cache_dir, dataset, split, stage)   # None when not written
    maps = depth_for_frame(frame, cache, stage)      # {camera name: (H, W) float32 metres}

A frame without camera images gives `{}`; a frame without LiDAR points gives all-zero maps
(0 = no depth) for its cameras; both with a warning, never an exception.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.depth.sparse import sparse_depth
from aydiv_cli.depth.weights import default_checkpoint
from aydiv_cli.errors import DataError
from aydiv_cli.frames import Frame
from aydiv_cli.preset.loader import LoadedPreset


class DepthWarning(UserWarning):
    """A frame whose depth maps are empty (no cameras, no points)."""


def make_stage(
    loaded: LoadedPreset, device: str | None = None, preset_ref: str | None = None
) -> DepthStage:
    """The preset's `depth.method` stage, ready to run.

    For `learned` without a configured checkpoint, the preset's default training output
    (`aydiv-data/runs/depth-<preset>/checkpoints/last.pt`) is used; a missing checkpoint is
    a DataError naming the command that trains it. `device` overrides the stage's device.
    """
    spec = loaded.preset.depth.method
    cls = spec.stage_class("depth")
    config = spec.config
    updates = {}
    if "checkpoint" in type(config).model_fields and config.checkpoint is None:
        updates["checkpoint"] = str(default_checkpoint(loaded.preset.name))
    if device is not None and "device" in type(config).model_fields:
        updates["device"] = device
    if updates:
        config = config.model_copy(update=updates)
    ckpt = getattr(config, "checkpoint", None)
    if ckpt is not None and not Path(ckpt).is_file():
        ref = preset_ref or loaded.preset.name
        out = "" if "checkpoint" in updates else f" --out {Path(ckpt).parent.parent}"
        raise DataError(
            f"{ckpt}: no such checkpoint; train it: aydiv depth train --preset {ref}{out}"
        )
    return cls(config)


def complete_frame(
    frame: Frame, stage: DepthStage | None
) -> tuple[dict[str, np.ndarray], dict[str, int], list[str]]:
    """Depth maps of every camera of a frame, sparse points per camera, and warnings.

    `stage` None returns the sparse depth itself.
    """
    if not frame.cameras:
        return {}, {}, [f"frame {frame.frame_id}: no camera images, so no depth maps"]
    if len(frame.points) == 0:
        maps = {c.name: np.zeros((c.height, c.width), np.float32) for c in frame.cameras}
        return (
            maps,
            dict.fromkeys(maps, 0),
            [f"frame {frame.frame_id}: no LiDAR points, so its depth maps are empty"],
        )
    sparse = [sparse_depth(frame.points, c) for c in frame.cameras]
    counts = {c.name: int((s > 0).sum()) for c, s in zip(frame.cameras, sparse, strict=True)}
    if stage is None:
        dense = sparse
    else:
        images = None
        if stage.needs_image:
            try:
                images = [c.decode() for c in frame.cameras]
            except ValueError as e:
                raise DataError(f"frame {frame.frame_id}: {e}") from None
        dense = stage.complete_batch(sparse, images)
    maps = {c.name: np.asarray(d, np.float32) for c, d in zip(frame.cameras, dense, strict=True)}
    return maps, counts, []


def depth_for_frame(frame: Frame, depth_cache=None, stage: DepthStage | None = None):
    """{camera name: (H, W) float32 depth in metres, 0 = none} for one frame.

    From `depth_cache` (a DepthCache) when it holds the frame; otherwise computed on the
    fly: completed by `stage`, or the plain sparse LiDAR depth when `stage` is None.
    Empty frames warn (DepthWarning) and give {} (no cameras) or zero maps (no points).
    """
    if depth_cache is not None and frame.frame_id in depth_cache:
        maps = depth_cache.frame(frame.frame_id)
        missing = [c for c in frame.cameras if c.name not in maps]
        if not missing:
            if not frame.cameras:
                warnings.warn(
                    f"frame {frame.frame_id}: no camera images, so no depth maps",
                    DepthWarning,
                    stacklevel=2,
                )
            return maps
    elif depth_cache is not None:
        warnings.warn(
            f"{depth_cache.path}: has no frame {frame.frame_id}; computing its depth on the fly",
            DepthWarning,
            stacklevel=2,
        )
    maps, _, problems = complete_frame(frame, stage)
    for p in problems:
        warnings.warn(p, DepthWarning, stacklevel=2)
    return maps


def depth_inputs(loaded: LoadedPreset, cache_dir, split: str, uses_depth: bool):
    """(depth cache or None, depth stage or None) for a detector reading `split`.

    A model whose image branch takes depth (GCFAT) gets the preset's `depth.method`: read
    from the depth cache when `aydiv depth` has written one for this split and method, else
    completed on the fly per frame. Other models get neither.
    """
    if not uses_depth:
        return None, None
    from aydiv_cli.depth.cache import DepthCache

    stage = make_stage(loaded)
    cache = DepthCache.find(cache_dir, loaded.preset.dataset.name, split, stage)
    return cache, stage
