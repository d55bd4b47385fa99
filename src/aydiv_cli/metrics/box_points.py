"""LiDAR points inside given boxes, counted from a frame cache's own points.

Only the row groups holding the boxes' frames are read (`frame_id` first, then `points`),
one row group at a time; each frame's count is one vectorised points-in-rotated-box call
(`geometry.count_points_in_boxes`, boundary inclusive).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from aydiv_cli.cache import FrameCache
from aydiv_cli.errors import DataError
from aydiv_cli.geometry import count_points_in_boxes
from aydiv_cli.predictions import BoxTable


def cache_point_counts(cache: FrameCache, boxes: BoxTable) -> np.ndarray:
    """Points of the cache inside each box (N,) int64; DataError for a frame not cached."""
    counts = np.zeros(len(boxes), np.int64)
    if len(boxes) == 0:
        return counts
    frames, inverse = np.unique(boxes.frame_id.astype(str), return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    splits = np.split(order, np.cumsum(np.bincount(inverse, minlength=len(frames)))[:-1])
    rows_of: dict[str, np.ndarray] = dict(zip(frames.tolist(), splits, strict=True))
    width = len(cache.point_features)
    for unit in cache.manifest.units:
        path = cache.path / cache.manifest.shards[unit]["file"]
        try:
            pf = pq.ParquetFile(path)
            for rg in range(pf.metadata.num_row_groups):
                ids = pf.read_row_group(rg, columns=["frame_id"]).column("frame_id").to_pylist()
                wanted = [i for i, f in enumerate(ids) if f in rows_of]
                if not wanted:
                    continue
                points = pf.read_row_group(rg, columns=["points"]).column("points")
                for i in wanted:
                    rows = rows_of.pop(ids[i])
                    xyz = np.asarray(points[i].values, np.float32).reshape(-1, width)[:, :3]
                    n = count_points_in_boxes(
                        torch.from_numpy(xyz.astype(np.float64)),
                        torch.from_numpy(boxes.params[rows]),
                    )
                    counts[rows] = n.numpy()
        except (OSError, pa.ArrowException) as e:
            raise DataError(f"{path}: unreadable cache shard ({e})") from None
    if rows_of:
        raise DataError(f"{cache.path}: no frame {next(iter(rows_of))!r} in this cache")
    return counts
