"""Arrow schema of the frame cache (schema version 1) and Frame <-> Arrow conversion.

One row per frame. `points` is a flat float32 list read as `reshape(-1, F)` with the feature
names stored as JSON under the schema metadata key `aydiv.point_features`. Images are the
dataset's own encoded bytes. Conversion is columnar: a batch of frames becomes one
RecordBatch through offsets, never a Python loop over points or boxes.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from aydiv_cli.cache.arrow_numpy import numeric, valid_mask
from aydiv_cli.frames import BOX_PARAMS, Boxes, CameraImage, Frame

SCHEMA_VERSION = 1
META_POINT_FEATURES = b"aydiv.point_features"
META_SCHEMA_VERSION = b"aydiv.schema_version"

CAMERA_TYPE = pa.struct(
    [
        ("name", pa.string()),
        ("image", pa.binary()),
        ("format", pa.string()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("K", pa.list_(pa.float64(), 9)),
        ("dist", pa.list_(pa.float64(), 5)),
        ("T_cam_from_ego", pa.list_(pa.float64(), 16)),
        ("depth_gt", pa.binary()),
    ]
)

BOX_TYPE = pa.struct(
    [(p, pa.float64()) for p in BOX_PARAMS]
    + [
        ("label", pa.string()),
        ("category", pa.string()),
        ("num_points", pa.int32()),
        ("difficulty", pa.int8()),
        ("track_id", pa.string()),
        ("truncation", pa.float32()),
        ("occlusion", pa.int8()),
        ("alpha", pa.float32()),
        ("bbox2d", pa.list_(pa.float32(), 4)),
    ]
)


def frame_schema(point_features: tuple[str, ...] | list[str]) -> pa.Schema:
    return pa.schema(
        [
            ("frame_id", pa.string()),
            ("segment", pa.string()),
            ("timestamp_us", pa.int64()),
            ("T_world_from_ego", pa.list_(pa.float64(), 16)),
            ("points", pa.list_(pa.float32())),
            ("cameras", pa.list_(CAMERA_TYPE)),
            ("boxes", pa.list_(BOX_TYPE)),
        ],
        metadata={
            META_POINT_FEATURES: json.dumps(list(point_features)).encode(),
            META_SCHEMA_VERSION: str(SCHEMA_VERSION).encode(),
        },
    )


def _offsets(lengths) -> pa.Array:
    return pa.array(np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int32))


def _fixed(values: np.ndarray, size: int, dtype=pa.float64()) -> pa.Array:
    flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=dtype)
    return pa.FixedSizeListArray.from_arrays(flat, size)


def frames_to_batch(frames: list[Frame], point_features) -> pa.RecordBatch:
    """Encode frames (all with the same point features) as one RecordBatch."""
    point_features = tuple(point_features)
    for f in frames:
        if f.point_features != point_features:
            raise ValueError(
                f"frame {f.frame_id}: point features {list(f.point_features)} differ from "
                f"the cache's {list(point_features)}"
            )
    schema = frame_schema(point_features)
    points = pa.ListArray.from_arrays(
        _offsets([f.points.size for f in frames]),
        pa.array(
            np.concatenate([f.points.reshape(-1) for f in frames] or [np.zeros(0)]).astype(
                np.float32
            )
        ),
    )
    cams = [c for f in frames for c in f.cameras]
    cam_struct = pa.StructArray.from_arrays(
        [
            pa.array([c.name for c in cams], pa.string()),
            pa.array([c.image for c in cams], pa.binary()),
            pa.array([c.format for c in cams], pa.string()),
            pa.array([c.width for c in cams], pa.int32()),
            pa.array([c.height for c in cams], pa.int32()),
            _fixed(np.stack([c.K for c in cams]) if cams else np.zeros((0, 9)), 9),
            _fixed(np.stack([c.dist for c in cams]) if cams else np.zeros((0, 5)), 5),
            _fixed(np.stack([c.T_cam_from_ego for c in cams]) if cams else np.zeros((0, 16)), 16),
            pa.array([c.depth_gt for c in cams], pa.binary()),
        ],
        fields=list(CAMERA_TYPE),
    )
    cameras = pa.ListArray.from_arrays(_offsets([len(f.cameras) for f in frames]), cam_struct)

    all_boxes = [f.boxes for f in frames]

    def cat(attr: str) -> np.ndarray:  # called only when there are boxes
        return np.concatenate([getattr(b, attr) for b in all_boxes])

    n_boxes = sum(len(b) for b in all_boxes)
    params = cat("params") if n_boxes else np.zeros((0, 7))
    box_struct = pa.StructArray.from_arrays(
        [pa.array(params[:, i], pa.float64()) for i in range(7)]
        + [
            pa.array(cat("label") if n_boxes else [], pa.string()),
            pa.array(cat("category") if n_boxes else [], pa.string()),
            pa.array(cat("num_points") if n_boxes else [], pa.int32()),
            pa.array(cat("difficulty") if n_boxes else [], pa.int8()),
            pa.array(cat("track_id") if n_boxes else [], pa.string()),
            pa.array(cat("truncation") if n_boxes else [], pa.float32()),
            pa.array(cat("occlusion") if n_boxes else [], pa.int8()),
            pa.array(cat("alpha") if n_boxes else [], pa.float32()),
            _fixed(cat("bbox2d") if n_boxes else np.zeros((0, 4)), 4, pa.float32()),
        ],
        fields=list(BOX_TYPE),
    )
    boxes = pa.ListArray.from_arrays(_offsets([len(b) for b in all_boxes]), box_struct)
    return pa.RecordBatch.from_arrays(
        [
            pa.array([f.frame_id for f in frames], pa.string()),
            pa.array([f.segment for f in frames], pa.string()),
            pa.array([f.timestamp_us for f in frames], pa.int64()),
            _fixed(
                np.stack([f.T_world_from_ego for f in frames]) if frames else np.zeros((0, 16)), 16
            ),
            points,
            cameras,
            boxes,
        ],
        schema=schema,
    )


def point_features_of(schema: pa.Schema) -> tuple[str, ...]:
    meta = schema.metadata or {}
    if META_POINT_FEATURES not in meta:
        raise ValueError("parquet schema has no aydiv.point_features metadata")
    return tuple(json.loads(meta[META_POINT_FEATURES]))


def _list_values(col: pa.ListArray | pa.ChunkedArray):
    """Flat values and offsets of a list column (handles chunked arrays and slices)."""
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    offsets = numeric(col.offsets)
    return col.values.slice(offsets[0], offsets[-1] - offsets[0]), offsets - offsets[0]


def _np(arr: pa.Array, dtype=None, fill: float | None = None) -> np.ndarray:
    out = numeric(arr, fill)
    return out.astype(dtype) if dtype is not None else out


def _fixed_np(arr: pa.Array, size: int) -> np.ndarray:
    if isinstance(arr, pa.FixedSizeListArray):
        # the child values in place (flatten() of a slice imports pyarrow.compute)
        whole = arr.null_count == 0
        arr = arr.values.slice(arr.offset * size, len(arr) * size) if whole else arr.flatten()
    values = _np(arr)
    return values.astype(np.float64 if values.dtype == object else values.dtype).reshape(-1, size)


def _bbox2d(arr: pa.FixedSizeListArray) -> np.ndarray:
    """(N, 4) float32 2D boxes, NaN for a box without one (a null entry)."""
    out = np.full((len(arr), 4), np.nan, np.float32)
    if arr.null_count == len(arr):
        return out
    values = numeric(arr.values.slice(arr.offset * 4, len(arr) * 4)).reshape(-1, 4)
    valid = valid_mask(arr)
    out[valid] = values[valid]
    return out


def table_to_frames(table: pa.Table, point_features: tuple[str, ...]) -> list[Frame]:
    """Decode rows of a cache table into Frames."""
    n = table.num_rows
    if n == 0:
        return []
    nf = len(point_features)
    frame_id = table.column("frame_id").to_pylist()
    segment = table.column("segment").to_pylist()
    ts = _np(table.column("timestamp_us").combine_chunks())
    poses = _fixed_np(table.column("T_world_from_ego").combine_chunks(), 16)
    pvals, poff = _list_values(table.column("points"))
    pvals = _np(pvals, np.float32)

    cvals, coff = _list_values(table.column("cameras"))
    cnames = cvals.field("name").to_pylist()
    cimages = cvals.field("image").to_pylist()
    cformats = cvals.field("format").to_pylist()
    cw = _np(cvals.field("width"))
    ch = _np(cvals.field("height"))
    cK = _fixed_np(cvals.field("K"), 9)
    cdist = _fixed_np(cvals.field("dist"), 5)
    cT = _fixed_np(cvals.field("T_cam_from_ego"), 16)
    cdepth = cvals.field("depth_gt").to_pylist()

    bvals, boff = _list_values(table.column("boxes"))
    bparams = np.stack([_np(bvals.field(p), np.float64) for p in BOX_PARAMS], axis=1)
    bl = np.array(bvals.field("label").to_pylist(), dtype=object)
    bc = np.array(bvals.field("category").to_pylist(), dtype=object)
    bn = _np(bvals.field("num_points"), np.int32, fill=0)
    bd = _np(bvals.field("difficulty"), np.int8, fill=0)
    bt = np.array(bvals.field("track_id").to_pylist(), dtype=object)
    btr = _np(bvals.field("truncation"), np.float32, fill=np.nan)
    boc = _np(bvals.field("occlusion"), np.int8, fill=-1)
    bal = _np(bvals.field("alpha"), np.float32, fill=np.nan)
    bbb = _bbox2d(bvals.field("bbox2d"))

    frames = []
    for i in range(n):
        c0, c1 = coff[i], coff[i + 1]
        cams = [
            CameraImage(
                cnames[j], cimages[j], cformats[j], cw[j], ch[j], cK[j], cdist[j], cT[j], cdepth[j]
            )
            for j in range(c0, c1)
        ]
        b = slice(boff[i], boff[i + 1])
        boxes = Boxes(bparams[b], bl[b], bc[b], bn[b], bd[b], bt[b], btr[b], boc[b], bal[b], bbb[b])
        frames.append(
            Frame(
                frame_id[i],
                segment[i],
                int(ts[i]),
                poses[i].reshape(4, 4),
                pvals[poff[i] : poff[i + 1]].reshape(-1, nf),
                point_features,
                cams,
                boxes,
            )
        )
    return frames
