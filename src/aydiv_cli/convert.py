"""Convert a source into the frame cache: plan work units, run them, record them.

The plan for a split is the source's work units, filtered by `segments`, then by
`--shard i/n` (every n-th unit from i), minus the units the manifest already records as
complete — so a rerun after a crash or kill -9 converts only what is missing, and since a
unit's frames are deterministic the result equals an uninterrupted run. Units run inline
or in `workers` spawned processes, each writing its own shard atomically; the parent
records finished shards in the manifest under its lock.

Every frame passes `sanitize_frame`: non-finite points are dropped and counted (one
warning naming the frame), non-finite boxes are a data error.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aydiv_cli import registry
from aydiv_cli.cache import FrameCache, open_split, split_dir, write_shard
from aydiv_cli.cache.manifest import Manifest
from aydiv_cli.cache.units import SplitFill, UnitResult, run_units
from aydiv_cli.console import Output
from aydiv_cli.contracts.source import OnError, SourceStage
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.frames import Frame
from aydiv_cli.preset.loader import LoadedPreset

UNLABELLED = "(unlabelled)"


@dataclass
class SplitSummary:
    split: str
    path: str
    frames: int = 0
    points: int = 0
    boxes: Counter = field(default_factory=Counter)
    units_done: int = 0
    units_already_complete: int = 0
    nonfinite_points: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)
    seconds: float = 0.0
    complete: bool = False

    def add(self, r: UnitResult) -> None:
        self.nonfinite_points += r.nonfinite_points
        self.skipped.extend(r.skipped)

    def totals_from(self, manifest: Manifest) -> None:
        """Frames, points and boxes of the whole split, this run's shards and earlier ones."""
        self.complete = manifest.complete
        self.frames = manifest.num_frames
        self.points = sum(s.get("points", 0) for s in manifest.shards.values())
        self.boxes = Counter()
        for s in manifest.shards.values():
            self.boxes.update(s.get("boxes", {}))

    def as_dict(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "path": self.path,
            "frames": self.frames,
            "points": self.points,
            "boxes": dict(sorted(self.boxes.items())),
            "units_converted": self.units_done,
            "units_already_complete": self.units_already_complete,
            "nonfinite_points_dropped": self.nonfinite_points,
            "skipped": [{"file": f, "reason": r} for f, r in self.skipped],
            "seconds": round(self.seconds, 3),
            "complete": self.complete,
        }


def parse_shard(text: str | None) -> tuple[int, int]:
    if not text:
        return 0, 1
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    if n < 1 or not 0 <= i < n:
        raise UsageError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def source_identity(loaded: LoadedPreset, limit: int | None) -> dict[str, Any]:
    """What makes two conversions interchangeable: the source, its config and --limit."""
    spec = loaded.resolved["source"]
    ident = {"name": spec["name"], "config": spec["config"], "limit": limit}
    blob = json.dumps(ident, sort_keys=True).encode()
    return {"source": ident, "source_hash": hashlib.sha256(blob).hexdigest()[:16]}


def sanitize_frame(frame: Frame) -> tuple[Frame, int]:
    """Drop non-finite points (returned count); reject non-finite or negative-size boxes."""
    finite = np.isfinite(frame.points).all(axis=1)
    dropped = int((~finite).sum())
    if dropped:
        frame.points = frame.points[finite]
    b = frame.boxes
    if len(b):
        if not np.isfinite(b.params).all():
            raise DataError(f"frame {frame.frame_id}: a box has a non-finite value")
        if (b.params[:, 3:6] < 0).any():
            raise DataError(f"frame {frame.frame_id}: a box has a negative size")
    return frame, dropped


def make_source(
    loaded: LoadedPreset, source_dir: str | Path | None, on_error: OnError
) -> SourceStage:
    return loaded.preset.source.create("source", source_dir=source_dir, on_error=on_error)


def _convert_unit(
    source: SourceStage, split: str, unit: str, limit: int | None, out_dir: Path, tick=None
) -> UnitResult:
    result = UnitResult(unit, {})
    points, boxes = 0, Counter()

    def frames():
        nonlocal points
        for frame in source.frames(split, unit, limit=limit):
            frame, dropped = sanitize_frame(frame)
            if dropped:
                result.nonfinite_points += dropped
                result.warnings.append(
                    f"frame {frame.frame_id}: dropped {dropped} non-finite points"
                )
            points += len(frame.points)
            boxes.update(UNLABELLED if lb is None else lb for lb in frame.boxes.label)
            if tick is not None:
                tick(1)
            yield frame

    try:
        result.record = write_shard(out_dir, unit, frames(), source.point_features())
    except OSError as e:
        raise DataError(f"{out_dir}: cannot write the cache shard ({e.strerror or e})") from None
    result.record.update(points=points, boxes=dict(sorted(boxes.items())))
    result.skipped = list(source.skipped)
    source.skipped.clear()
    return result


def _unit_state(name: str, config, source_dir, on_error, split: str, out_dir: str):
    """Per process: the preset's source stage (from its resolved config), with where it writes."""
    source = registry.create("source", name, config, source_dir=source_dir, on_error=on_error)
    return source, split, Path(out_dir)


def _unit_job(state, unit: str, tick) -> UnitResult:
    source, split, out_dir = state
    return _convert_unit(source, split, unit, None, out_dir, tick)


def convert_split(
    loaded: LoadedPreset,
    cache_dir: Path,
    split: str,
    out: Output,
    source_dir: str | Path | None = None,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    limit: int | None = None,
    segments: list[str] | None = None,
    on_error: OnError = "fail",
) -> SplitSummary:
    t0 = time.perf_counter()
    source = make_source(loaded, source_dir, on_error)
    if split not in source.splits():
        raise UsageError(
            f"source {source.name!r} has no split {split!r} (it has: {', '.join(source.splits())})"
        )
    out_dir = split_dir(cache_dir, loaded.preset.dataset.name, split)
    summary = SplitSummary(split, str(out_dir))
    units = source.units(split)
    source_order = [u.name for u in units]
    if segments:
        wanted = set(segments)
        unknown = wanted - {u.name for u in units}
        if unknown:
            raise UsageError(f"--segments: {split} has no segment {sorted(unknown)[0]!r}")
        units = [u for u in units if u.name in wanted]
    if limit is not None:
        capped, left = [], limit
        for u in units:
            if left <= 0:
                break
            capped.append(u)
            left -= u.frames if u.frames is not None else left
        units = capped
    planned = [u.name for u in units]  # the whole split, whichever machine converts it
    i, n = shard
    units = units[i::n]

    init = {
        **source_identity(loaded, limit),
        "dataset": loaded.preset.dataset.name,
        "split": split,
        "preset": loaded.preset.name,
        "preset_hash": loaded.hash,
        "point_features": list(source.point_features()),
        "units": planned,
        "unit_order": source_order,
    }
    fill = SplitFill(out_dir, init, [u.name for u in units])
    pending = set(fill.todo)
    todo = [u for u in units if u.name in pending]
    summary.units_already_complete = fill.units_already_complete

    def record(result: UnitResult) -> None:
        fill.record(result, out)
        summary.units_done = fill.units_done
        summary.add(result)

    known = all(u.frames is not None for u in todo)
    total = sum(u.frames for u in todo) if known else None
    if limit is not None and known:
        total = min(total, limit)
    with out.progress(f"convert {split}", total, unit="frames") as bar:
        if limit is not None:  # the cap runs through the units in order, one at a time
            left = limit
            for u in todo:
                result = _convert_unit(source, split, u.name, left, out_dir, bar.advance)
                record(result)
                left -= result.record["frames"]
        else:
            spec = loaded.resolved["source"]
            state = (spec["name"], spec["config"], source_dir, on_error, split, str(out_dir))
            names = [u.name for u in todo]
            run_units(names, _unit_job, _unit_state, state, workers, bar, record)
    summary.totals_from(fill.manifest())
    summary.seconds = time.perf_counter() - t0
    return summary


def ensure_split(
    loaded: LoadedPreset, cache_dir: Path, split: str, out: Output, preset_ref: str | None = None
) -> FrameCache:
    """The cache of `split` (`cache.open_split`). The one explicit path that converts on the way
    to training, inference, evaluation or depth: a generative source (synth, no source
    directory) is generated when missing; for real data the error names the `aydiv convert`
    command to run, and nothing is converted."""
    path = split_dir(cache_dir, loaded.preset.dataset.name, split)
    cache = open_split(cache_dir, loaded.preset.dataset.name, split)
    if cache is not None:
        return cache
    if loaded.preset.source.stage_class("source").needs_source_dir:
        ref = preset_ref or loaded.preset.name
        raise DataError(
            f"{path}: no complete frame cache for preset {loaded.preset.name!r} split "
            f"{split!r}; create it with: aydiv convert --preset {ref} --split {split} "
            f"--source-dir DIR --cache-dir {cache_dir}"
        )
    out.info(
        f"no cache for {loaded.preset.dataset.name}/{split} yet: generating it from the "
        f"{loaded.preset.source.name} source into {path}"
    )
    summary = convert_split(loaded, cache_dir, split, out)
    out.info(f"  {summary.frames} frames in {summary.seconds:.1f} s")
    return FrameCache(path)
