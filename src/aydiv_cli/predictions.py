"""Box tables: the in-memory type every metric reads, and the Parquet files they live in.

`BoxTable` holds the boxes of many frames as parallel numpy arrays (one row per box):
`frame_id`, `label`, `params` (x, y, z, length, width, height, yaw: the ego-frame box), and
per role `score` (predictions) or `num_points` / `difficulty` / `category` and the KITTI
label fields (ground truth). `frames` lists every frame the table covers, including frames
without boxes, when that is known (a cache split knows it; a reference `gt.parquet` does not).

Files (both Parquet, one row per box, readable with any Parquet tool):

- predictions (`write_predictions` / `read_predictions`): `frame_id` string, `label` string
  (a preset class name), `x, y, z, length, width, height, yaw, score` float64; schema
  metadata `aydiv.preset`, `aydiv.preset_hash` and optionally `aydiv.checkpoint`.
  `aydiv infer` writes them; any other detector can too.
- reference ground truth (`read_reference_gt`): `frame_id`, `label`, the seven box columns,
  `num_points` int, optional `difficulty` int (0 unset, 1 LEVEL_1, 2 LEVEL_2), optional
  `category`, `truncation`, `occlusion` and `bbox_left/top/right/bottom` (KITTI fields).

Both readers accept `heading` as an alias of `yaw` (the format of shared/reference) and
reject bad input with one line naming the file, the column and an example frame.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aydiv_cli.atomic import atomic_path
from aydiv_cli.errors import DataError

BOX_COLUMNS = ("x", "y", "z", "length", "width", "height", "yaw")
SIZE_COLUMNS = ("length", "width", "height")
BBOX_COLUMNS = ("bbox_left", "bbox_top", "bbox_right", "bbox_bottom")
META_PRESET = "aydiv.preset"
META_PRESET_HASH = "aydiv.preset_hash"
META_CHECKPOINT = "aydiv.checkpoint"
ALIASES = {"heading": "yaw"}


@dataclass
class BoxTable:
    """Boxes of many frames as parallel arrays (struct of arrays), one row per box.

    Predictions set `score`; ground truth sets `num_points` and `difficulty` (and, from a
    cache, `category` and the KITTI fields). Optional arrays are None when absent.
    `label` is a class name, or None for a category the preset does not train on.
    """

    frame_id: np.ndarray  # (N,) object str
    label: np.ndarray  # (N,) object str | None
    params: np.ndarray  # (N, 7) float64
    score: np.ndarray | None = None  # (N,) float64
    num_points: np.ndarray | None = None  # (N,) int64
    difficulty: np.ndarray | None = None  # (N,) int8
    category: np.ndarray | None = None  # (N,) object str
    truncation: np.ndarray | None = None  # (N,) float32, NaN unknown
    occlusion: np.ndarray | None = None  # (N,) int8, -1 unknown
    bbox2d: np.ndarray | None = None  # (N, 4) float64 left, top, right, bottom; NaN unknown
    frames: tuple[str, ...] | None = None  # every frame covered, or None when unknown

    def __post_init__(self):
        n = len(self.frame_id)
        self.frame_id = np.asarray(self.frame_id, dtype=object).reshape(n)
        self.label = np.asarray(self.label, dtype=object).reshape(n)
        self.params = np.asarray(self.params, dtype=np.float64).reshape(n, 7)
        for name, dtype, shape in (
            ("score", np.float64, (n,)),
            ("num_points", np.int64, (n,)),
            ("difficulty", np.int8, (n,)),
            ("category", object, (n,)),
            ("truncation", np.float32, (n,)),
            ("occlusion", np.int8, (n,)),
            ("bbox2d", np.float64, (n, 4)),
        ):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, np.asarray(value, dtype=dtype).reshape(shape))
        if self.frames is not None:
            self.frames = tuple(self.frames)

    def __len__(self) -> int:
        return len(self.frame_id)

    @classmethod
    def empty(cls, predictions: bool = True) -> BoxTable:
        extra = {"score": np.zeros(0)} if predictions else {"num_points": np.zeros(0)}
        return cls(np.zeros(0, object), np.zeros(0, object), np.zeros((0, 7)), **extra)

    def select(self, index) -> BoxTable:
        """Rows by boolean mask or integer index (`frames` is kept)."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value if f.name == "frames" or value is None else value[index]
        return BoxTable(**out)

    def with_frames(self, frames) -> BoxTable:
        return replace(self, frames=tuple(frames))

    def frame_set(self) -> list[str]:
        """The covered frames: `frames` when known, else the frames that have boxes."""
        if self.frames is not None:
            return list(self.frames)
        return sorted(set(self.frame_id.tolist()))


# -- writing ---------------------------------------------------------------------------


def merge_tables(tables: list[BoxTable]) -> BoxTable:
    """Predictions of several processes into one table (frames in the given order)."""
    frames = [f for t in tables for f in (t.frames or ())]
    nonempty = [t for t in tables if len(t)]
    if not nonempty:
        return BoxTable.empty().with_frames(frames)
    return BoxTable(
        np.concatenate([t.frame_id for t in nonempty]),
        np.concatenate([t.label for t in nonempty]),
        np.concatenate([t.params for t in nonempty]),
        score=np.concatenate([t.score for t in nonempty]),
        frames=frames,
    )


def predictions_table(table: BoxTable, metadata: dict[str, Any] | None = None) -> pa.Table:
    """The Arrow table of the predictions file format (see module docstring)."""
    if table.score is None:
        raise ValueError("predictions need scores")
    cols = {
        "frame_id": pa.array(table.frame_id.tolist(), pa.string()),
        "label": pa.array(table.label.tolist(), pa.string()),
    }
    for i, name in enumerate(BOX_COLUMNS):
        cols[name] = pa.array(table.params[:, i], pa.float64())
    cols["score"] = pa.array(table.score, pa.float64())
    meta = {}
    for key, value in (metadata or {}).items():
        if value is not None:
            meta[key if key.startswith("aydiv.") else f"aydiv.{key}"] = str(value)
    return pa.table(cols).replace_schema_metadata(meta)


def write_predictions(
    path: str | os.PathLike, table: BoxTable, metadata: dict[str, Any] | None = None
) -> None:
    """Write predictions atomically. `metadata`: preset, preset_hash, checkpoint (strings)."""
    arrow = predictions_table(table, metadata)
    with atomic_path(path) as tmp:
        pq.write_table(arrow, tmp)


# -- reading ---------------------------------------------------------------------------


def _read(path: Path) -> pa.Table:
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (OSError, pa.ArrowException) as e:
        raise DataError(f"{path}: not a readable Parquet file ({e})") from None
    # `heading` is read as `yaw` unless the file has both (then `yaw` wins).
    names = [
        ALIASES[n] if n in ALIASES and ALIASES[n] not in table.column_names else n
        for n in table.column_names
    ]
    return table.rename_columns(names).replace_schema_metadata(table.schema.metadata)


def _require(path: Path, table: pa.Table, columns) -> None:
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        alias = " (or 'heading')" if missing[0] == "yaw" else ""
        raise DataError(
            f"{path}: missing column {missing[0]!r}{alias} (has {', '.join(table.column_names)})"
        )


def _strings(path: Path, table: pa.Table, name: str, frame_ids=None) -> np.ndarray:
    col = table.column(name)
    if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type)):
        raise DataError(f"{path}: column {name!r} has type {col.type}, expected string")
    values = np.array(col.to_pylist(), dtype=object)
    if name in ("frame_id", "label"):
        bad = np.flatnonzero([v is None or v == "" for v in values])
        if len(bad):
            where = f"frame {frame_ids[bad[0]]!r}: " if frame_ids is not None else ""
            raise DataError(f"{path}: {where}column {name!r} is empty in row {bad[0]}")
    return values


def _numbers(path: Path, table: pa.Table, name: str, frame_ids, dtype=np.float64) -> np.ndarray:
    col = table.column(name)
    if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
        raise DataError(f"{path}: column {name!r} has type {col.type}, expected a number")
    if col.null_count:
        row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise DataError(f"{path}: frame {frame_ids[row]!r}: column {name!r} is null")
    values = col.to_numpy().astype(np.float64)
    finite = np.isfinite(values)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise DataError(f"{path}: frame {frame_ids[row]!r}: column {name!r} is {values[row]}")
    return values.astype(dtype)


def _boxes(path: Path, table: pa.Table, frame_ids) -> np.ndarray:
    params = np.stack([_numbers(path, table, c, frame_ids) for c in BOX_COLUMNS], axis=1)
    neg = params[:, 3:6] < 0
    if neg.any():
        row, col = (int(v[0]) for v in np.nonzero(neg))
        raise DataError(
            f"{path}: frame {frame_ids[row]!r}: negative {SIZE_COLUMNS[col]} "
            f"({params[row, 3 + col]:g})"
        )
    return params.reshape(-1, 7)


def _check_labels(path: Path, labels, frame_ids, known) -> None:
    if known is None:
        return
    known = set(known)
    bad = np.flatnonzero([lb not in known for lb in labels])
    if len(bad):
        i = int(bad[0])
        raise DataError(
            f"{path}: frame {frame_ids[i]!r}: unknown label {labels[i]!r} "
            f"(known: {', '.join(sorted(known))})"
        )


def read_predictions(path: str | os.PathLike, classes=None) -> tuple[BoxTable, dict[str, str]]:
    """Read and validate a predictions file; `classes`: the allowed labels (None: any).

    Returns the table and its `aydiv.*` schema metadata (without the prefix).
    """
    path = Path(path)
    table = _read(path)
    _require(path, table, ("frame_id", "label", *BOX_COLUMNS, "score"))
    frame_ids = _strings(path, table, "frame_id")
    labels = _strings(path, table, "label", frame_ids)
    _check_labels(path, labels, frame_ids, classes)
    params = _boxes(path, table, frame_ids)
    score = _numbers(path, table, "score", frame_ids)
    out = BoxTable(frame_ids, labels, params, score=score)
    bbox = _optional_bbox(path, table, frame_ids)
    if bbox is not None:
        out.bbox2d = bbox
    meta = {
        k.decode()[len("aydiv.") :]: v.decode()
        for k, v in (table.schema.metadata or {}).items()
        if k.startswith(b"aydiv.")
    }
    return out, meta


def _optional_bbox(path: Path, table: pa.Table, frame_ids) -> np.ndarray | None:
    present = [c in table.column_names for c in BBOX_COLUMNS]
    if not any(present):
        return None
    _require(path, table, BBOX_COLUMNS)
    return np.stack([_numbers(path, table, c, frame_ids) for c in BBOX_COLUMNS], axis=1)


def read_reference_gt(path: str | os.PathLike) -> BoxTable:
    """Read ground truth in the reference format (module docstring, shared/reference).

    Any label is accepted (labels a metric does not evaluate are ignored by it). The file
    cannot list frames without boxes, so `frames` is None: predictions for frames absent
    from it are taken as frames without ground truth, as the official evaluators do.
    """
    path = Path(path)
    table = _read(path)
    _require(path, table, ("frame_id", "label", *BOX_COLUMNS, "num_points"))
    frame_ids = _strings(path, table, "frame_id")
    labels = _strings(path, table, "label", frame_ids)
    params = _boxes(path, table, frame_ids)
    num_points = _numbers(path, table, "num_points", frame_ids).astype(np.int64)
    n = len(frame_ids)
    difficulty = (
        _numbers(path, table, "difficulty", frame_ids).astype(np.int8)
        if "difficulty" in table.column_names
        else np.zeros(n, np.int8)
    )
    out = BoxTable(frame_ids, labels, params, num_points=num_points, difficulty=difficulty)
    if "category" in table.column_names:
        cat = _strings(path, table, "category")
        out.category = np.where(pd_isnull(cat), labels, cat)
    if "truncation" in table.column_names:
        out.truncation = _numbers(path, table, "truncation", frame_ids).astype(np.float32)
    if "occlusion" in table.column_names:
        out.occlusion = _numbers(path, table, "occlusion", frame_ids).astype(np.int8)
    out.bbox2d = _optional_bbox(path, table, frame_ids)
    return out


def pd_isnull(values: np.ndarray) -> np.ndarray:
    return np.array([v is None for v in values], dtype=bool)
