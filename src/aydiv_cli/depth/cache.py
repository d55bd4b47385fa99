"""The depth cache: completed depth per (frame_id, camera) beside the frame cache.

Layout, one directory per depth method *and* configuration, inside the frame cache split:

    <cache>/<dataset>/<split>/depth-<method>-<key>/
        manifest.json            identity (method, config / checkpoint hash, frame cache
                                 source hash), units = the frame cache's shards, per shard
                                 file, frames, rows, bytes, sha256; state complete/incomplete
        depth-<unit>.parquet     one per frame-cache shard `frames-<unit>.parquet`

`<key>` is the first 12 hex digits of the sha256 of the identity, so a cache written by
another method, config, checkpoint or frame cache is never read by mistake, and caches of
several configs live side by side. One row per (frame, camera): `frame_id`, `camera`,
`width`, `height`, `depth` (16-bit PNG, metres x 256, 0 = no depth), `sparse_points`
(pixels with a LiDAR point). A frame without camera images gets one row with a null camera
and null depth, so the reader knows the frame and returns an empty dict for it. Row groups
hold `ROW_GROUP_ROWS` rows, so `get()` reads one small row group, never a whole shard.
Shards are written under a temporary name and renamed, then recorded in the manifest under
its lock (the frame cache's helpers), so a killed run resumes with the missing shards.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aydiv_cli.atomic import atomic_path
from aydiv_cli.cache.manifest import Manifest, sha256_file
from aydiv_cli.cache.reader import ShardFiles, split_dir
from aydiv_cli.cache.verify import verify_shards
from aydiv_cli.depthmap import decode_depth_png
from aydiv_cli.errors import DataError

DEPTH_SCHEMA_VERSION = 1
ROW_GROUP_ROWS = 8
META_DEPTH_SCHEMA = b"aydiv.depth_schema_version"

DEPTH_SCHEMA = pa.schema(
    [
        ("frame_id", pa.string()),
        ("camera", pa.string()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("depth", pa.binary()),
        ("sparse_points", pa.int32()),
    ],
    metadata={META_DEPTH_SCHEMA: str(DEPTH_SCHEMA_VERSION).encode()},
)


def depth_shard_file(unit: str) -> str:
    return f"depth-{unit}.parquet"


def identity(stage_identity: dict[str, Any], frames_manifest: Manifest) -> dict[str, Any]:
    """What a depth cache's content depends on."""
    return {
        "depth_schema_version": DEPTH_SCHEMA_VERSION,
        "method": stage_identity,
        "frames_source_hash": frames_manifest.data.get("source_hash"),
    }


def identity_key(ident: dict[str, Any]) -> str:
    blob = json.dumps(ident, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def depth_dir(frames_dir: Path, method: str, key: str) -> Path:
    return Path(frames_dir) / f"depth-{method}-{key}"


def write_depth_shard(
    out_dir: Path, unit: str, rows: Iterable[dict[str, Any]], row_group_rows: int = ROW_GROUP_ROWS
) -> dict[str, Any]:
    """Write rows (dicts of the schema's columns) as shard `unit`, atomically; its record."""
    final = Path(out_dir) / depth_shard_file(unit)
    frames: set[str] = set()
    count = 0
    # PNG bytes are already compressed: store them as they are
    with (
        atomic_path(final) as tmp,
        pq.ParquetWriter(tmp, DEPTH_SCHEMA, compression="none") as writer,
    ):
        pending: list[dict[str, Any]] = []

        def flush():
            writer.write_table(pa.Table.from_pylist(pending, schema=DEPTH_SCHEMA))
            pending.clear()

        for row in rows:
            pending.append(row)
            frames.add(row["frame_id"])
            count += 1
            if len(pending) == row_group_rows:
                flush()
        if pending or count == 0:
            flush()
    return {
        "file": final.name,
        "frames": len(frames),
        "rows": count,
        "bytes": final.stat().st_size,
        "sha256": sha256_file(final),
    }


class DepthCache:
    """A complete depth cache directory: random access by (frame_id, camera).

    Opening reads the manifest and, per shard, the `frame_id` and `camera` columns only;
    `get` reads one row group (ROW_GROUP_ROWS rows). File handles are per process, so a
    DepthCache can be handed to DataLoader workers.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        try:
            self.manifest = Manifest.read(self.path)
        except FileNotFoundError:
            raise DataError(f"{self.path}: no depth cache here (no manifest.json)") from None
        data = self.manifest.data
        if data.get("kind") != "depth":
            raise DataError(f"{self.path}: not a depth cache manifest")
        if not self.manifest.complete:
            raise DataError(
                f"{self.path}: depth cache is incomplete ({len(self.manifest.shards)} of "
                f"{len(self.manifest.units)} shards); run the same `aydiv depth` again"
            )
        verify_shards(self.manifest, "delete {file} and rerun the `aydiv depth` that built it")
        self.identity: dict[str, Any] = data["identity"]
        self.method: str = self.identity["method"]["name"]
        self._files = ShardFiles()
        self._index: dict[tuple[str, str | None], tuple[int, int, int]] = {}
        self._frames: dict[str, list[str]] = {}
        for unit in self.manifest.units:
            rec = self.manifest.shards[unit]
            file = self.path / rec["file"]
            try:
                pf = pq.ParquetFile(file)
                cols = pf.read(columns=["frame_id", "camera"])
            except (OSError, pa.ArrowException) as e:
                raise DataError(f"{file}: unreadable depth shard ({e})") from None
            if cols.num_rows != rec["rows"]:
                raise DataError(
                    f"{file}: holds {cols.num_rows} rows, the manifest says {rec['rows']}"
                )
            fi = len(self._files)
            self._files.paths.append(file)
            fids = cols.column("frame_id").to_pylist()
            cams = cols.column("camera").to_pylist()
            sizes = [pf.metadata.row_group(g).num_rows for g in range(pf.metadata.num_row_groups)]
            rg = np.repeat(np.arange(len(sizes)), sizes)
            starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            within = np.arange(len(fids)) - starts[rg]
            for fid, cam, g, r in zip(fids, cams, rg.tolist(), within.tolist(), strict=True):
                self._index[(fid, cam)] = (fi, g, r)
                names = self._frames.setdefault(fid, [])
                if cam is not None:
                    names.append(cam)

    @classmethod
    def open(cls, cache_dir: str | os.PathLike, dataset: str, split: str, stage) -> DepthCache:
        """The complete cache of `stage` (a DepthStage) for a split; DataError when absent."""
        found = cls.find(cache_dir, dataset, split, stage)
        if found is None:
            raise DataError(
                f"{split_dir(cache_dir, dataset, split)}: no complete depth cache for method "
                f"{stage.name!r} with this config; create it with `aydiv depth --split {split}`"
            )
        return found

    @classmethod
    def find(
        cls, cache_dir: str | os.PathLike, dataset: str, split: str, stage
    ) -> DepthCache | None:
        """Like `open`, but None when there is no complete cache of this stage and config."""
        frames = split_dir(cache_dir, dataset, split)
        try:
            frames_manifest = Manifest.read(frames)
        except FileNotFoundError:
            return None
        ident = identity(stage.identity(), frames_manifest)
        path = depth_dir(frames, stage.name, identity_key(ident))
        try:
            manifest = Manifest.read(path)
        except FileNotFoundError:
            return None
        if not manifest.complete:
            return None
        cache = cls(path)
        if cache.identity != ident:
            raise DataError(f"{path}: depth cache identity does not match its directory name")
        return cache

    # -- access ------------------------------------------------------------------------
    def __len__(self) -> int:
        """Number of frames."""
        return len(self._frames)

    def __contains__(self, frame_id: str) -> bool:
        return frame_id in self._frames

    @property
    def frame_ids(self) -> list[str]:
        return list(self._frames)

    def cameras(self, frame_id: str) -> list[str]:
        """Camera names with a depth map for a frame ([] for a frame without cameras)."""
        return list(self._frames.get(frame_id, []))

    def _decode(self, fi: int, frame_id: str, camera: str, data: bytes | None):
        if data is None:
            return None
        try:
            return decode_depth_png(data)
        except ValueError as e:
            raise DataError(
                f"{self._files.paths[fi]}: frame {frame_id} camera {camera}: {e}"
            ) from None

    def get(self, frame_id: str, camera: str) -> np.ndarray | None:
        """Depth (H, W) float32 metres (0 = none) of one camera image; None if absent."""
        loc = self._index.get((frame_id, camera))
        if loc is None or camera is None:
            return None
        fi, rg, row = loc
        table = self._files[fi].read_row_group(rg, columns=["depth"])
        return self._decode(fi, frame_id, camera, table.column("depth")[row].as_py())

    def frame(self, frame_id: str) -> dict[str, np.ndarray]:
        """All cameras' depth maps of a frame ({} for a frame without cameras or unknown).

        Each row group holding the frame is read once, whatever the number of cameras.
        """
        out = {}
        groups: dict[tuple[int, int], list[tuple[str, int]]] = {}
        for cam in self._frames.get(frame_id, []):
            fi, rg, row = self._index[(frame_id, cam)]
            groups.setdefault((fi, rg), []).append((cam, row))
        for (fi, rg), rows in groups.items():
            col = self._files[fi].read_row_group(rg, columns=["depth"]).column("depth")
            for cam, row in rows:
                d = self._decode(fi, frame_id, cam, col[row].as_py())
                if d is not None:
                    out[cam] = d
        return out

    def __iter__(self) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
        """(frame_id, {camera: depth}) in cache order, one row group in memory at a time."""
        for fi in range(len(self._files)):
            pf = self._files[fi]
            current, maps = None, {}
            for rg in range(pf.metadata.num_row_groups):
                t = pf.read_row_group(rg, columns=["frame_id", "camera", "depth"])
                for fid, cam, data in zip(
                    t.column("frame_id").to_pylist(),
                    t.column("camera").to_pylist(),
                    t.column("depth").to_pylist(),
                    strict=True,
                ):
                    if fid != current:
                        if current is not None:
                            yield current, maps
                        current, maps = fid, {}
                    if cam is not None and data is not None:
                        maps[cam] = decode_depth_png(data)
            if current is not None:
                yield current, maps
