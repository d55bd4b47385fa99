"""Ensembles of prediction files: read, check they describe the same thing, fuse.

    members = read_members([Path("a.parquet"), Path("b.parquet")])
    table, meta = ensemble(members, weights=[2, 1], cfg=MergeConfig())

Inputs are predictions Parquet files (`predictions.read_predictions`: aydiv's or any tool's
with the documented columns). Checks (a mismatch is a usage error naming both files): the
weights count equals the files count and every weight is > 0; where both files record them
(aydiv writes `aydiv.dataset`, `aydiv.split`, `aydiv.classes`), dataset, split and classes
agree; the files' frames (those with boxes) have at least one frame in common.
Frames covered by the result: every frame of any member.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aydiv_cli.boxfusion import MergeConfig, fuse_tables
from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable, read_predictions

__all__ = [
    "Member",
    "check_members",
    "member_classes",
    "ensemble",
    "frame_meta_from_cache",
    "members_cache",
    "read_members",
]

_SAME = ("dataset", "split", "classes")


@dataclass
class Member:
    path: Path
    table: BoxTable
    meta: dict[str, str]


def read_members(paths: list[Path]) -> list[Member]:
    return [Member(Path(p), *read_predictions(p)) for p in paths]


def parse_weights(text: str | None, n: int) -> np.ndarray:
    """`--weights 2,1` -> one positive weight per file (default: all 1)."""
    if text is None:
        return np.ones(n)
    try:
        w = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise UsageError(f"--weights {text!r}: expected numbers separated by commas") from None
    if len(w) != n:
        raise UsageError(f"--weights {text!r}: {len(w)} weights for {n} --pred files")
    if not (np.isfinite(w).all() and (w > 0).all()):
        raise UsageError(f"--weights {text!r}: every weight must be a finite number > 0")
    return w


def member_classes(member: Member) -> list[str]:
    """The classes a predictions file names (`aydiv.classes`), else the labels it holds."""
    named = member.meta.get("classes")
    if named:
        return named.split(",")
    return sorted({str(lb) for lb in member.table.label.tolist() if lb is not None})


def check_members(members: list[Member]) -> None:
    if len(members) < 2:
        raise UsageError("ensemble: give at least two --pred files")
    first = members[0]
    for m in members[1:]:
        for key in _SAME:
            a, b = first.meta.get(key), m.meta.get(key)
            if a is not None and b is not None and a != b:
                raise UsageError(f"{m.path}: {key} {b!r} differs from {first.path}'s {a!r}")
        fa, fb = set(first.table.frame_id.tolist()), set(m.table.frame_id.tolist())
        if fa and fb and not fa & fb:
            raise UsageError(
                f"{m.path}: no frame in common with {first.path} (e.g. {sorted(fb)[0]!r} "
                f"vs {sorted(fa)[0]!r}): predictions of different splits?"
            )


def ensemble(members: list[Member], weights, cfg: MergeConfig) -> tuple[BoxTable, dict]:
    """The fused table and the metadata of the output file."""
    check_members(members)
    table = fuse_tables([m.table for m in members], weights, cfg)
    meta = {k: members[0].meta[k] for k in _SAME if k in members[0].meta}
    if len({m.meta.get("preset") for m in members}) == 1 and "preset" in members[0].meta:
        meta["preset"] = members[0].meta["preset"]
    meta["ensemble"] = ",".join(str(m.path) for m in members)
    meta["weights"] = ",".join(f"{w:g}" for w in weights)
    meta["merge"] = cfg.model_dump_json()
    return table, meta


def members_cache(cache_dir: Path, meta: dict):
    """The frame cache of the dataset and split the predictions name (`aydiv.dataset/split`)."""
    from aydiv_cli.cache import FrameCache, split_dir

    if "dataset" not in meta or "split" not in meta:
        raise UsageError(
            "this --format needs each frame's segment and time: the --pred files do not name "
            "their dataset and split (aydiv.dataset / aydiv.split metadata)"
        )
    return FrameCache(split_dir(cache_dir, meta["dataset"], meta["split"]))


def frame_meta_from_cache(cache, table: BoxTable) -> dict:
    """frame_id -> (segment, timestamp_us) of the predictions' frames, from their `cache`."""
    cols = cache.read_table(["frame_id", "segment", "timestamp_us"]).to_pydict()
    pairs = zip(cols["segment"], cols["timestamp_us"], strict=True)
    known = dict(zip(cols["frame_id"], pairs, strict=True))
    missing = [f for f in table.frame_set() if f not in known]
    if missing:
        raise UsageError(f"{cache.path}: no frame {missing[0]!r} of the predictions")
    return {f: known[f] for f in table.frame_set()}
