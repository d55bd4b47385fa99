"""The ground-truth database: every labelled object of a training split with its points.

Built once from the frame cache by `aydiv train` on first use (`ensure_database`) into
`<cache>/<dataset>/gt_database/<split>/`, beside the split it comes from:

    meta.json        version, identity of the source split (its shard checksums), features
    objects.parquet  one row per object: frame_id, label, category, x..yaw, num_points,
                     difficulty, offset, count (rows of points.f32)
    points.f32       float32 (P, F) raw: each object's points, in its source frame's ego
                     coordinates, the split's point features (`point_features` in meta.json)

Memory stays bounded: the object table is small and the points file is memory-mapped, so a
DataLoader worker touches only the objects it pastes. The folder is written under a
temporary name (`stale_temps.temp_path`, so that the next build cleans the folder of one that
was killed) and renamed into place; a database whose identity no longer matches its split
(the split was converted again) is rebuilt.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from aydiv_cli.cache import FrameCache
from aydiv_cli.errors import DataError
from aydiv_cli.frames import BOX_PARAMS
from aydiv_cli.geometry.boxes import points_in_boxes_index
from aydiv_cli.stale_temps import clean_once, temp_path

DB_VERSION = 1


def database_dir(cache: FrameCache) -> Path:
    return cache.path.parent / "gt_database" / cache.path.name


def cache_identity(cache: FrameCache) -> str:
    """A hash of the split's content (its shards' checksums) and point features."""
    shards = sorted((u, rec.get("sha256", "")) for u, rec in cache.manifest.shards.items())
    blob = json.dumps([DB_VERSION, shards, list(cache.point_features)]).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class GTDatabase:
    path: Path
    point_features: tuple[str, ...]
    frame_id: np.ndarray  # (N,) object
    label: np.ndarray  # (N,) object
    category: np.ndarray  # (N,) object
    params: np.ndarray  # (N, 7) float64
    difficulty: np.ndarray  # (N,) int8
    offset: np.ndarray  # (N,) int64
    count: np.ndarray  # (N,) int64
    num_points_total: int

    def __post_init__(self):
        self._points = None
        self._pid = None

    def __len__(self) -> int:
        return len(self.label)

    @classmethod
    def open(cls, path: str | os.PathLike) -> GTDatabase:
        path = Path(path)
        try:
            meta = json.loads((path / "meta.json").read_text())
            t = pq.ParquetFile(path / "objects.parquet").read()  # (read_table: +pandas import)
        except (OSError, ValueError, pa.ArrowException) as e:
            raise DataError(f"{path}: unreadable ground-truth database ({e})") from None
        col = {n: _to_numpy(t.column(n)) for n in t.column_names}
        return cls(
            path=path,
            point_features=tuple(meta["point_features"]),
            frame_id=np.asarray(col["frame_id"], dtype=object),
            label=np.asarray(col["label"], dtype=object),
            category=np.asarray(col["category"], dtype=object),
            params=np.stack([col[c] for c in BOX_PARAMS], 1).astype(np.float64).reshape(-1, 7),
            difficulty=col["difficulty"].astype(np.int8),
            offset=col["offset"].astype(np.int64),
            count=col["count"].astype(np.int64),
            num_points_total=int(meta["num_points"]),
        )

    def points_of(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points of objects `index` concatenated (P, F) and each point's position in index."""
        if self._pid != os.getpid():  # memory-map lazily, once per process (DataLoader workers)
            f = len(self.point_features)
            n = self.num_points_total
            file = self.path / "points.f32"
            self._points = (
                np.memmap(file, dtype=np.float32, mode="r", shape=(n, f))
                if n
                else np.zeros((0, f), np.float32)
            )
            self._pid = os.getpid()
        index = np.asarray(index, dtype=np.int64)
        counts = self.count[index]
        owner = np.repeat(np.arange(len(index)), counts)
        starts = np.repeat(self.offset[index], counts)
        within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
        return np.asarray(self._points[starts + within]), owner


def _to_numpy(column: pa.ChunkedArray) -> np.ndarray:
    """A column as numpy without pyarrow's `to_numpy` (which imports pandas: ~1 s of
    start-up): strings as an object array, fixed-width numbers from their data buffer."""
    a = column.combine_chunks()
    if pa.types.is_string(a.type) or pa.types.is_large_string(a.type) or a.null_count:
        return np.asarray(a.to_pylist(), dtype=object)
    dtype = np.dtype(a.type.to_pandas_dtype())
    return np.frombuffer(a.buffers()[1], dtype, len(a), a.offset * dtype.itemsize).copy()


def _read_meta(path: Path) -> dict | None:
    try:
        return json.loads((path / "meta.json").read_text())
    except (OSError, ValueError):
        return None


def ensure_database(cache: FrameCache, out=None) -> GTDatabase:
    """The database of `cache`'s split, built first when missing or stale."""
    path = database_dir(cache)
    ident = cache_identity(cache)
    meta = _read_meta(path)
    if meta is None or meta.get("identity") != ident or meta.get("version") != DB_VERSION:
        build_database(cache, path, ident, out)
    return GTDatabase.open(path)


def build_database(cache: FrameCache, path: Path, identity: str, out=None) -> None:
    """Extract every labelled object's points (vectorised per frame) into `path`, atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_once(path.parent)  # the folders of builds killed before they were renamed
    tmp = temp_path(path.parent, path.name)
    tmp.mkdir()
    rows: dict[str, list] = {k: [] for k in ("frame_id", "label", "category", "difficulty")}
    params, counts = [], []
    total = 0
    started = time.perf_counter()
    if out is not None:
        out.info(f"building the ground-truth database of {cache.path} into {path}")
    bar_ctx = out.progress("gt database", len(cache), "frames") if out else contextlib.nullcontext()
    try:
        with open(tmp / "points.f32", "wb") as fh, bar_ctx as bar:
            for frame in cache:  # a loop over frames, one row group in memory at a time
                b = frame.boxes
                keep = np.array([lb is not None for lb in b.label], dtype=bool)
                if keep.any() and len(frame.points):
                    boxes = b.params[keep]
                    bi, pi = points_in_boxes_index(
                        torch.from_numpy(frame.points[:, :3].astype(np.float64)),
                        torch.from_numpy(boxes),
                    )
                    n = np.bincount(bi.numpy(), minlength=len(boxes))
                    has = n > 0
                    fh.write(np.ascontiguousarray(frame.points[pi.numpy()]).tobytes())
                    total += int(n.sum())
                    sel = np.flatnonzero(keep)[has]
                    rows["frame_id"] += [frame.frame_id] * int(has.sum())
                    rows["label"] += b.label[sel].tolist()
                    rows["category"] += b.category[sel].tolist()
                    rows["difficulty"] += b.difficulty[sel].tolist()
                    params.append(b.params[sel])
                    counts.append(n[has])
                if bar is not None:
                    bar.advance(1)
            fh.flush()
            os.fsync(fh.fileno())
        count = np.concatenate(counts) if counts else np.zeros(0, np.int64)
        prm = np.concatenate(params) if params else np.zeros((0, 7))
        offset = np.cumsum(count) - count
        cols = {
            "frame_id": pa.array(rows["frame_id"], pa.string()),
            "label": pa.array(rows["label"], pa.string()),
            "category": pa.array(rows["category"], pa.string()),
            **{c: pa.array(prm[:, i], pa.float64()) for i, c in enumerate(BOX_PARAMS)},
            "num_points": pa.array(count.astype(np.int32)),
            "difficulty": pa.array(np.asarray(rows["difficulty"], np.int8)),
            "offset": pa.array(offset.astype(np.int64)),
            "count": pa.array(count.astype(np.int64)),
        }
        pq.write_table(pa.table(cols), tmp / "objects.parquet")
        meta = {
            "version": DB_VERSION,
            "identity": identity,
            "source": str(cache.path),
            "point_features": list(cache.point_features),
            "num_objects": len(count),
            "num_points": total,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        _swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out is not None:
        out.info(
            f"  {len(count)} objects, {total:,} points in {time.perf_counter() - started:.1f} s"
        )


def _swap_in(tmp: Path, path: Path) -> None:
    """Rename the finished folder into place (a stale one is moved aside and removed)."""
    old = None
    if path.exists():
        old = temp_path(path.parent, path.name)
        os.replace(path, old)
    try:
        os.replace(tmp, path)
    except OSError:
        # another process finished the same database first: keep theirs
        if _read_meta(path) is None:
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
