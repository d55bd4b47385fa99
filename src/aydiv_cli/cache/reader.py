"""Read a cache split: random access by index or frame_id, and bounded-memory iteration.

Opening a split reads the manifest and, per shard, only the `frame_id` column and the row
group sizes; fetching a frame reads the one row group that holds it. File handles are
opened lazily per process, so a reader can be handed to DataLoader workers.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aydiv_cli.cache.manifest import Manifest
from aydiv_cli.cache.schema import point_features_of, table_to_frames
from aydiv_cli.cache.verify import ShardChecksumError, frame_rebuild_command, verify_shards
from aydiv_cli.errors import DataError
from aydiv_cli.frames import Frame
from aydiv_cli.safe_names import path_component


def split_dir(cache_dir: str | os.PathLike, dataset: str, split: str) -> Path:
    dataset, split = path_component(dataset, "dataset name"), path_component(split, "split")
    return Path(cache_dir) / dataset / split


def open_split(cache_dir: str | os.PathLike, dataset: str, split: str) -> FrameCache | None:
    """The complete frame cache of one split, or None when there is none (yet): cache access
    never converts anything (`convert.ensure_split` generates synthetic splits, explicitly)."""
    try:
        return FrameCache(split_dir(cache_dir, dataset, split))
    except ShardChecksumError:
        raise  # a damaged cache is not a missing one: say so, with its rebuild command
    except DataError:
        return None


class ShardFiles:
    """Parquet files opened lazily, one handle per file and process.

    A handle opened before a fork (DataLoader workers) is never reused in the child: each
    process opens its own on first use.
    """

    def __init__(self, paths: list[Path] | None = None):
        self.paths: list[Path] = list(paths or [])
        self._open: dict[int, pq.ParquetFile] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> pq.ParquetFile:
        if self._pid != os.getpid():
            self._open, self._pid = {}, os.getpid()
        pf = self._open.get(i)
        if pf is None:
            pf = self._open[i] = pq.ParquetFile(self.paths[i])
        return pf


class FrameCache:
    """A complete cache split, `<cache>/<dataset>/<split>/`."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        try:
            self.manifest = Manifest.read(self.path)
        except FileNotFoundError:
            raise DataError(f"{self.path}: no frame cache here (no manifest.json)") from None
        if not self.manifest.complete:
            missing = self.manifest.missing_units()
            raise DataError(
                f"{self.path}: cache is incomplete ({len(self.manifest.shards)} of "
                f"{len(self.manifest.units)} shards done, e.g. {missing[:3]} missing); "
                "run the same `aydiv convert` again to finish it"
            )
        verify_shards(self.manifest, lambda: frame_rebuild_command(self.manifest))
        self._files = ShardFiles()
        locs: list[tuple[int, int, int]] = []  # (file index, row group, row within group)
        ids: list[str] = []
        for unit in self.manifest.units:
            rec = self.manifest.shards[unit]
            file = self.path / rec["file"]
            try:
                pf = pq.ParquetFile(file)
                shard_ids = pf.read(columns=["frame_id"]).column("frame_id").to_pylist()
            except (OSError, pa.ArrowException) as e:
                raise DataError(f"{file}: unreadable cache shard ({e})") from None
            if len(shard_ids) != rec["frames"]:
                raise DataError(
                    f"{file}: holds {len(shard_ids)} frames, the manifest says {rec['frames']}"
                )
            fi = len(self._files)
            self._files.paths.append(file)
            if fi == 0:
                self.point_features = point_features_of(pf.schema_arrow)
            for rg in range(pf.metadata.num_row_groups):
                n = pf.metadata.row_group(rg).num_rows
                locs.extend((fi, rg, r) for r in range(n))
            ids.extend(shard_ids)
        if not self._files:
            self.point_features = tuple(self.manifest.data.get("point_features", ()))
        self._locs = np.asarray(locs, dtype=np.int64).reshape(-1, 3)
        self.frame_ids = ids
        self._index = {fid: i for i, fid in enumerate(ids)}
        if len(self._index) != len(ids):
            raise DataError(f"{self.path}: duplicate frame_id in the cache")

    def __len__(self) -> int:
        return len(self.frame_ids)

    def index_of(self, frame_id: str) -> int:
        try:
            return self._index[frame_id]
        except KeyError:
            raise DataError(f"{self.path}: no frame {frame_id!r} in this cache") from None

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        fi, rg, row = self._locs[i]
        table = self._files[int(fi)].read_row_group(int(rg))
        return table_to_frames(table.slice(int(row), 1), self.point_features)[0]

    def frame(self, frame_id: str) -> Frame:
        return self[self.index_of(frame_id)]

    def __iter__(self) -> Iterator[Frame]:
        """All frames in order, one row group in memory at a time."""
        for fi in range(len(self._files)):
            pf = self._files[fi]
            for rg in range(pf.metadata.num_row_groups):
                yield from table_to_frames(pf.read_row_group(rg), self.point_features)

    def read_table(self, columns: list[str]) -> pa.Table:
        """Some columns of every frame as one Arrow table (e.g. boxes for evaluation)."""
        return pa.concat_tables(pq.read_table(f, columns=columns) for f in self._files.paths)
