"""Write one shard of a cache split: stream frames into Parquet under a temporary name.

Frames are written a row group at a time (one frame each by default), so memory stays
bounded by one row group whatever the shard size, and a reader fetches one frame without
decoding any other. The file is renamed into place only after the last row group is
flushed; the caller then records the shard in the manifest (`manifest.locked_manifest`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from aydiv_cli.atomic import atomic_path
from aydiv_cli.cache.manifest import sha256_file, shard_file
from aydiv_cli.cache.schema import frame_schema, frames_to_batch
from aydiv_cli.frames import Frame
from aydiv_cli.safe_names import inside, path_component

ROW_GROUP_FRAMES = 1  # random access (training) reads exactly the frame it asks for


def write_shard(
    split_dir: Path,
    unit: str,
    frames: Iterable[Frame],
    point_features,
    row_group_frames: int = ROW_GROUP_FRAMES,
) -> dict[str, Any]:
    """Write `frames` as shard `unit`; return its manifest record (file, frames, bytes, sha256)."""
    final = inside(split_dir, Path(split_dir) / shard_file(path_component(unit, "work unit")))
    schema = frame_schema(point_features)
    count = 0
    # No dictionary encoding: float point clouds and image bytes never repeat, and the
    # dictionary attempt made writing 4x slower and files bigger (measured on synth).
    with (
        atomic_path(final) as tmp,
        pq.ParquetWriter(tmp, schema, compression="zstd", use_dictionary=False) as writer,
    ):
        pending: list[Frame] = []
        for frame in frames:
            pending.append(frame)
            if len(pending) == row_group_frames:
                writer.write_batch(frames_to_batch(pending, point_features))
                count += len(pending)
                pending = []
        if pending or count == 0:
            writer.write_batch(frames_to_batch(pending, point_features))
            count += len(pending)
    return {
        "file": final.name,
        "frames": count,
        "bytes": final.stat().st_size,
        "sha256": sha256_file(final),
    }
