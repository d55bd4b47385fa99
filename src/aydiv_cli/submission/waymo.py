"""Waymo Open Dataset prediction files: serialized `waymo.open_dataset.Objects` (`.bin`).

One `Object` per box: `context_name` = the frame's segment, `frame_timestamp_micros` = its
timestamp, `object.box` = centre / size / heading in the vehicle frame (the cache's ego
frame, so boxes go out as they are), `object.type` from the class name (VEHICLE,
PEDESTRIAN, SIGN, CYCLIST; `TYPE_` prefixes accepted), `score`. This is what the official
`create_submission` tool reads to make a leaderboard upload (it adds the account and method
metadata).

Large splits: more than `max_objects_per_file` objects are written to several files as
`create_submission` shards its output: object i goes to shard i % n, shards are named by
appending the shard number (`val.bin` -> `val0.bin`, `val1.bin`, ...). Messages are built
with the protobuf runtime, one per box (protobuf has no columnar encoder).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from aydiv_cli.atomic import write_bytes
from aydiv_cli.errors import DataError
from aydiv_cli.predictions import BoxTable
from aydiv_cli.submission.names import check_labels, refuse_unknown
from aydiv_cli.submission.waymo_proto import WAYMO_TYPES, objects_class

MAX_OBJECTS_PER_FILE = 1_000_000


def waymo_type(name: str) -> int | None:
    """The Label.Type number of a class name, or None when it is not a Waymo type."""
    key = name.upper().removeprefix("TYPE_")
    value = WAYMO_TYPES.get(key)
    return value if value else None


def check_classes(classes: list[str]) -> None:
    known = [c for c in classes if waymo_type(c) is not None]
    what = "a Waymo object type (VEHICLE, PEDESTRIAN, SIGN, CYCLIST)"
    refuse_unknown("waymo", classes, known, what)


def shard_paths(out: Path, shards: int) -> list[Path]:
    if shards == 1:
        return [out]
    return [out.with_name(f"{out.stem}{i}{out.suffix}") for i in range(shards)]


def write_waymo(
    boxes: BoxTable,
    out: str | Path,
    frame_meta: dict[str, tuple[str, int]],
    classes: list[str],
    max_objects_per_file: int = MAX_OBJECTS_PER_FILE,
) -> list[Path]:
    """Write `boxes` (scores required) as Objects file(s) at `out`; return the paths."""
    check_classes(classes)
    out = Path(out)
    if len(boxes) and not np.isfinite(boxes.params).all():
        raise DataError(f"{out}: a box has a non-finite parameter")
    types = {c: waymo_type(c) for c in classes}
    check_labels("waymo", boxes, classes)
    shards = max(1, math.ceil(len(boxes) / max_objects_per_file))
    Objects = objects_class()
    files = [Objects() for _ in range(shards)]
    score = boxes.score if boxes.score is not None else np.ones(len(boxes))
    rows = zip(boxes.frame_id, boxes.label, boxes.params.tolist(), score.tolist(), strict=True)
    for i, (fid, label, p, s) in enumerate(rows):  # one message per box (see module doc)
        segment, ts = frame_meta[fid]
        o = files[i % shards].objects.add()
        o.context_name = segment
        o.frame_timestamp_micros = ts
        o.score = s
        o.object.type = types[label]
        b = o.object.box
        b.center_x, b.center_y, b.center_z, b.length, b.width, b.height, b.heading = p
    paths = shard_paths(out, shards)
    for path, msg in zip(paths, files, strict=True):
        write_bytes(path, msg.SerializeToString())
    return paths


def read_waymo(paths: list[str | Path]) -> tuple[np.ndarray, np.ndarray, BoxTable]:
    """Decode Objects file(s): (context_name (N,), frame_timestamp_micros (N,), boxes) with
    `label` the Waymo type name (VEHICLE, ...) and `frame_id` `context/timestamp`."""
    Objects = objects_class()
    names = {v: k for k, v in WAYMO_TYPES.items()}
    ctx, ts, labels, params, scores = [], [], [], [], []
    for path in paths:
        msg = Objects()
        try:
            msg.ParseFromString(Path(path).read_bytes())
        except Exception as e:  # protobuf raises DecodeError (a Message error subclass)
            raise DataError(f"{path}: not a waymo.open_dataset.Objects file ({e})") from None
        for o in msg.objects:  # decoding is per message, like encoding
            b = o.object.box
            ctx.append(o.context_name)
            ts.append(o.frame_timestamp_micros)
            labels.append(names.get(o.object.type, "UNKNOWN"))
            params.append((b.center_x, b.center_y, b.center_z, b.length, b.width, b.height,
                           b.heading))  # fmt: skip
            scores.append(o.score)
    ctx_a = np.array(ctx, dtype=object)
    ts_a = np.array(ts, dtype=np.int64)
    fids = np.array([f"{c}/{t}" for c, t in zip(ctx, ts, strict=True)], dtype=object)
    table = BoxTable(fids, np.array(labels, dtype=object), np.array(params).reshape(-1, 7),
                     score=np.array(scores))  # fmt: skip
    return ctx_a, ts_a, table
