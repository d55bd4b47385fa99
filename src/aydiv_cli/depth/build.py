"""`aydiv depth`: write the depth cache of a split (see depth/cache.py for the layout).

Work units are the frame cache's shards: depth shard `u` holds the depth maps of frame shard
`u`. A rerun skips the shards the manifest records as complete (so a killed run resumes),
units run inline or in `workers` spawned processes (each with its own stage, one torch
thread), and the parent records finished shards under the manifest lock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from aydiv_cli.cache import FrameCache
from aydiv_cli.cache.manifest import Manifest
from aydiv_cli.cache.schema import table_to_frames
from aydiv_cli.cache.units import SplitFill, UnitResult, run_units
from aydiv_cli.console import Output
from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.convert import ensure_split
from aydiv_cli.depth.cache import depth_dir, identity, identity_key, write_depth_shard
from aydiv_cli.depth.maps import complete_frame
from aydiv_cli.depthmap import encode_depth_png
from aydiv_cli.errors import DataError
from aydiv_cli.frames import Frame
from aydiv_cli.preset.loader import LoadedPreset


@dataclass
class DepthSummary:
    split: str
    path: str
    method: str
    key: str
    frames: int = 0
    images: int = 0
    frames_without_cameras: int = 0
    frames_without_points: int = 0
    sparse_density: float = 0.0
    dense_density: float = 0.0
    units_done: int = 0
    units_already_complete: int = 0
    seconds: float = 0.0
    complete: bool = False
    frames_per_s: float | None = None

    def totals_from(self, manifest: Manifest) -> None:
        shards = manifest.shards.values()
        self.complete = manifest.complete
        self.frames = sum(s["frames"] for s in shards)
        self.images = sum(s.get("images", 0) for s in shards)
        self.frames_without_cameras = sum(s.get("frames_without_cameras", 0) for s in shards)
        self.frames_without_points = sum(s.get("frames_without_points", 0) for s in shards)
        pixels = sum(s.get("pixels", 0) for s in shards)
        if pixels:
            self.sparse_density = sum(s.get("sparse_pixels", 0) for s in shards) / pixels
            self.dense_density = sum(s.get("dense_pixels", 0) for s in shards) / pixels

    def as_dict(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "path": self.path,
            "method": self.method,
            "key": self.key,
            "frames": self.frames,
            "images": self.images,
            "frames_without_cameras": self.frames_without_cameras,
            "frames_without_points": self.frames_without_points,
            "sparse_density": round(self.sparse_density, 5),
            "dense_density": round(self.dense_density, 5),
            "units_written": self.units_done,
            "units_already_complete": self.units_already_complete,
            "seconds": round(self.seconds, 3),
            "frames_per_s": self.frames_per_s,
            "complete": self.complete,
        }


def shard_frames(frames: FrameCache, unit: str):
    """The frames of one frame-cache shard, one row group in memory at a time."""
    rec = frames.manifest.shards[unit]
    pf = pq.ParquetFile(frames.path / rec["file"])
    for rg in range(pf.metadata.num_row_groups):
        yield from table_to_frames(pf.read_row_group(rg), frames.point_features)


def frame_rows(frame: Frame, stage: DepthStage, stats: dict[str, int], problems: list[str]):
    """Depth-cache rows of one frame (one per camera, or one marker row without cameras)."""
    maps, counts, warn = complete_frame(frame, stage)
    problems.extend(warn)
    stats["frames"] += 1
    if not frame.cameras:
        stats["frames_without_cameras"] += 1
        yield {
            "frame_id": frame.frame_id,
            "camera": None,
            "width": 0,
            "height": 0,
            "depth": None,
            "sparse_points": 0,
        }
        return
    if len(frame.points) == 0:
        stats["frames_without_points"] += 1
    for cam in frame.cameras:
        d = maps[cam.name]
        stats["images"] += 1
        stats["pixels"] += d.size
        stats["sparse_pixels"] += counts[cam.name]
        stats["dense_pixels"] += int((d > 0).sum())
        yield {
            "frame_id": frame.frame_id,
            "camera": cam.name,
            "width": cam.width,
            "height": cam.height,
            "depth": encode_depth_png(d),
            "sparse_points": counts[cam.name],
        }


def _depth_unit(frames: FrameCache, unit: str, stage: DepthStage, out_dir: Path, tick=None):
    stats = dict.fromkeys(
        (
            "frames",
            "images",
            "frames_without_cameras",
            "frames_without_points",
            "pixels",
            "sparse_pixels",
            "dense_pixels",
        ),
        0,
    )
    problems: list[str] = []

    def rows():
        for frame in shard_frames(frames, unit):
            yield from frame_rows(frame, stage, stats, problems)
            if tick is not None:
                tick(1)

    try:
        record = write_depth_shard(out_dir, unit, rows())
    except OSError as e:
        raise DataError(f"{out_dir}: cannot write the depth shard ({e.strerror or e})") from None
    record.update({k: v for k, v in stats.items() if k != "frames"})
    return UnitResult(unit, record, problems)


def _unit_state(resolved, cache_path: str, device, out_dir: str):
    """Per process: the depth stage built from the resolved preset and the frame cache."""
    import torch

    from aydiv_cli.depth.maps import make_stage
    from aydiv_cli.preset.loader import load_resolved

    torch.set_num_threads(1)
    stage = make_stage(load_resolved(resolved, "preset"), device)
    return FrameCache(cache_path), stage, Path(out_dir)


def _unit_job(state, unit: str, tick) -> UnitResult:
    frames, stage, out_dir = state
    return _depth_unit(frames, unit, stage, out_dir, tick)


def build_depth_cache(
    loaded: LoadedPreset,
    cache_dir: Path,
    split: str,
    out: Output,
    stage: DepthStage,
    workers: int = 1,
    device: str | None = None,
    preset_ref: str | None = None,
) -> DepthSummary:
    t0 = time.perf_counter()
    frames = ensure_split(loaded, cache_dir, split, out, preset_ref)
    ident = identity(stage.identity(), frames.manifest)
    key = identity_key(ident)
    out_dir = depth_dir(frames.path, stage.name, key)
    summary = DepthSummary(split, str(out_dir), stage.name, key)
    units = list(frames.manifest.units)
    init = {
        "kind": "depth",
        "source_hash": key,
        "identity": ident,
        "dataset": loaded.preset.dataset.name,
        "split": split,
        "preset": loaded.preset.name,
        "preset_hash": loaded.hash,
        "units": units,
    }
    fill = SplitFill(out_dir, init, units)
    todo = fill.todo
    summary.units_already_complete = fill.units_already_complete

    def record(result: UnitResult) -> None:
        fill.record(result, out)
        summary.units_done = fill.units_done

    total = sum(frames.manifest.shards[u]["frames"] for u in todo)
    with out.progress(f"depth {split} ({stage.name})", total, unit="frames") as bar:
        if workers <= 1 or len(todo) <= 1:  # the caller's stage (no rebuild, no reload)
            for u in todo:
                record(_depth_unit(frames, u, stage, out_dir, bar.advance))
        else:
            state = (loaded.resolved, str(frames.path), device, str(out_dir))
            run_units(todo, _unit_job, _unit_state, state, workers, bar, record)
        work_seconds = bar.seconds
    summary.totals_from(fill.manifest())
    summary.seconds = time.perf_counter() - t0
    if total and work_seconds > 0:
        summary.frames_per_s = round(total / work_seconds, 2)
    return summary
