"""Convert a source into the frame cache: plan work units, run them, record them.

The plan for a split is the source's work units, filtered by `segments`, then by
`--shard i/n` (every n-th unit from i), minus the units the manifest already records as
complete — so a rerun after a crash or kill -9 converts only what is missing, and since a
unit's frames are deterministic the result equals an uninterrupted run. Units run inline
or in `workers` spawned processes, each writing its own shard atomically; the parent
records finished shards in the manifest under its lock.

Every frame passes `sanitize_frame` (`aydiv_cli.validate.check_frame`): non-finite points
are dropped and counted (one warning naming the frame); a value that cannot be right (a
non-rigid pose, a singular intrinsic, a box size <= 0, a point beyond `max_point_range`)
fails the frame, or under `--on-error skip` drops it. A unit with anything skipped keeps
the frames that converted but is recorded with `skipped` (file, reason) in the manifest, so
a rerun converts it again (the file may have been repaired) instead of calling it done.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aydiv_cli.cache import FrameCache, open_split, split_dir, write_shard
from aydiv_cli.cache.manifest import Manifest
from aydiv_cli.cache.units import SplitFill, UnitResult, run_units
from aydiv_cli.cache.verify import damaged_units, stamp_written
from aydiv_cli.console import Output
from aydiv_cli.contracts.source import OnError, SourceStage
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.frames import Frame
from aydiv_cli.preset.loader import LoadedPreset, differing_keys
from aydiv_cli.safe_names import path_component
from aydiv_cli.validate import DEFAULT_MAX_POINT_RANGE, ValueProblem, check_frame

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
    skipped_units: dict[str, list[dict[str, str]]] = field(default_factory=dict)
    units_planned: int = 0
    units_this_run: list[str] = field(default_factory=list)
    frames_new: int = 0
    seconds: float = 0.0
    complete: bool = False

    def add(self, r: UnitResult) -> None:
        self.units_done += 1
        self.units_this_run.append(r.unit)
        self.frames_new += r.record.get("frames", 0)
        self.nonfinite_points += r.nonfinite_points
        self.skipped.extend(r.skipped)

    def totals_from(self, manifest: Manifest) -> None:
        """Frames, points and boxes of the whole split, this run's shards and earlier ones."""
        self.complete = manifest.complete
        self.skipped_units = manifest.skipped_units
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
            "skipped_units": self.skipped_units,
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


def sanitize_frame(frame: Frame, max_point_range: float = DEFAULT_MAX_POINT_RANGE):
    """(frame, non-finite points dropped); ValueProblem for a value that cannot be right."""
    return frame, check_frame(frame, max_point_range)


def make_source(
    loaded: LoadedPreset, source_dir: str | Path | None, on_error: OnError
) -> SourceStage:
    return loaded.preset.source.create("source", source_dir=source_dir, on_error=on_error)


def _convert_unit(
    source: SourceStage,
    split: str,
    unit: str,
    limit: int | None,
    out_dir: Path,
    tick=None,
    max_point_range: float = DEFAULT_MAX_POINT_RANGE,
) -> UnitResult:
    result = UnitResult(unit, {})
    points, boxes = 0, Counter()

    def frames():
        nonlocal points
        for frame in source.frames(split, unit, limit=limit):
            try:
                frame, dropped = sanitize_frame(frame, max_point_range)
            except ValueProblem as e:
                where = f"{source.name} {split} unit {unit} frame {frame.frame_id}"
                source.problem(where, str(e))
                continue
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
    if result.skipped:  # not done: a rerun retries the unit (see Manifest.shard_ok)
        result.record["skipped"] = [{"file": f, "reason": r} for f, r in result.skipped]
    return result


def _unit_state(
    resolved: dict, source_dir, on_error, split: str, out_dir: str, max_point_range: float
):
    """Per process: a source stage built from the resolved preset, with where it writes."""
    from aydiv_cli.preset.loader import load_resolved

    source = make_source(load_resolved(resolved, "preset"), source_dir, on_error)
    return source, split, Path(out_dir), max_point_range


def _unit_job(state, unit: str, tick) -> UnitResult:
    source, split, out_dir, max_point_range = state
    return _convert_unit(source, split, unit, None, out_dir, tick, max_point_range)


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
    max_point_range: float = DEFAULT_MAX_POINT_RANGE,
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
    for u in units:  # unit names become shard file names
        path_component(u.name, f"{source.name} work unit of split {split!r}", source.source_dir)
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
    summary.units_planned = len(planned)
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
    names = [u.name for u in units]
    fill = SplitFill(out_dir, init, names, recheck=damaged_units, stamp=stamp_written)
    pending = set(fill.todo)
    todo = [u for u in units if u.name in pending]
    summary.units_already_complete = fill.units_already_complete

    def record(result: UnitResult) -> None:
        fill.record(result, out)
        summary.add(result)

    known = all(u.frames is not None for u in todo)
    total = sum(u.frames for u in todo) if known else None
    if limit is not None and known:
        total = min(total, limit)
    with out.progress(f"convert {split}", total, unit="frames") as bar:
        if limit is not None:  # the cap runs through the units in order, one at a time
            left = limit
            for u in todo:
                result = _convert_unit(
                    source, split, u.name, left, out_dir, bar.advance, max_point_range
                )
                record(result)
                left -= result.record["frames"]
        else:
            state = (loaded.resolved, source_dir, on_error, split, str(out_dir), max_point_range)
            names = [u.name for u in todo]
            run_units(names, _unit_job, _unit_state, state, workers, bar, record)
    summary.totals_from(fill.manifest())
    summary.seconds = time.perf_counter() - t0
    return summary


def _check_generated_from(cache: FrameCache, loaded: LoadedPreset, path: Path) -> None:
    """A generated split is only reused for the source config that generated it: another
    config (e.g. --set source.config.frames.train=1024) would otherwise train silently on the
    old frames. One line naming the differing keys and the ways out."""
    want = source_identity(loaded, None)
    have = cache.manifest.data.get("source_hash")
    if have is None or have == want["source_hash"]:
        return
    theirs = cache.manifest.data.get("source", {})
    keys = differing_keys(theirs.get("config", {}), want["source"]["config"])
    if theirs.get("limit") != want["source"]["limit"]:
        keys.append("limit")
    shown = ", ".join(f"source.config.{k}" if k != "limit" else "--limit" for k in keys[:4])
    more = f" (+{len(keys) - 4} more)" if len(keys) > 4 else ""
    raise DataError(
        f"{path}: generated with another source config ({shown or 'source'}{more} "
        f"{'differs' if len(keys) == 1 else 'differ'}); "
        f"use --set dataset.name=NEW_NAME or another --cache-dir, or delete {path} to "
        f"generate it again"
    )


def ensure_split(
    loaded: LoadedPreset, cache_dir: Path, split: str, out: Output, preset_ref: str | None = None
) -> FrameCache:
    """The cache of `split` (`cache.open_split`). The one explicit path that converts on the way
    to training, inference, evaluation or depth: a generative source (synth, no source
    directory) is generated when missing; for real data the error names the `aydiv convert`
    command to run, and nothing is converted. A damaged cache is not a missing one: its
    checksum error (with its rebuild command) propagates."""
    path = split_dir(cache_dir, loaded.preset.dataset.name, split)
    cache = open_split(cache_dir, loaded.preset.dataset.name, split)
    generative = not loaded.preset.source.stage_class("source").needs_source_dir
    if cache is not None:
        if generative:
            _check_generated_from(cache, loaded, path)
        return cache
    if not generative:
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
