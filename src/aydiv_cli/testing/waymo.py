"""Write frames as one Waymo Open Dataset v2 segment: the seven components the reader uses.

Choices (the inverse of `aydiv_cli.sources.waymo_range` / `waymo_format`):
- LiDARs (`default_lasers`): TOP at `top_origin` with a small yaw (so the azimuth correction
  matters), a 64 x 2650 image and explicit, non-uniform beam inclinations from -17.6 to
  +2.4 deg; FRONT, SIDE_LEFT, SIDE_RIGHT, REAR 200 x 600 with uniform inclinations from
  min/max, looking forward / left / right / back over +-60 deg of azimuth.
- Each point goes to TOP when its direction is inside TOP's rows, else to the first short
  LiDAR that covers it, else it is not written. In its pixel the nearest point is return 1,
  the next return 2, others are not written. Channels: range, intensity atanh(i) (so the
  reader's default tanh gives i back), elongation 0.1 + 0.2 i, no-label-zone flag 1 for
  points with ego x < `nlz_behind` else -1; empty pixels hold range -1.
- TOP's per-pixel pose (lidar_pose) is the frame pose moved along the frame's heading by
  `top_speed` m/s times the pixel column's time within a 100 ms spin; points are stored
  where that moving vehicle saw them, so the reader's pose step lands them back in the
  frame's vehicle frame.
- `write_waymo_segment` returns, per frame, the indices of the written points in the reader's
  order (laser code, return, row-major pixel) and the round-trip bound of each (range x the
  pixel's half height + half width in angle, + 2 mm for float32 poses).
- Rows can be shuffled (`shuffle_seed`; real files are unsorted) and cut into row groups of
  `row_group_rows` (None: one row group per file, as real files); enums are written as
  integers or names (`enums`), transforms as float64 or float32 (`transform_dtype`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from aydiv_cli.frames import Frame
from aydiv_cli.sources.common import count_points, map_labels
from aydiv_cli.sources.waymo_format import (
    BEAM_MAX,
    BEAM_MIN,
    BEAM_VALUES,
    BOX_ACCELERATION,
    BOX_CENTER,
    BOX_DIFFICULTY,
    BOX_HEADING,
    BOX_NUM_POINTS,
    BOX_NUM_TOP_POINTS,
    BOX_SIZE,
    BOX_SPEED,
    BOX_TRACKING_DIFFICULTY,
    BOX_TYPE,
    BOX_TYPES,
    CALIB_EXTRINSIC,
    CAMERA_EXTRINSIC,
    CAMERA_HEIGHT,
    CAMERA_IMAGE,
    CAMERA_INTRINSIC,
    CAMERA_NAMES,
    CAMERA_POSE,
    CAMERA_POSE_TIME,
    CAMERA_SHUTTER,
    CAMERA_WIDTH,
    COMPONENTS,
    KEY_CAMERA,
    KEY_LASER,
    KEY_OBJECT,
    KEY_SEGMENT,
    KEY_TS,
    LASER_NAMES,
    VEHICLE_POSE,
    opencv_to_camera,
    ri_shape,
    ri_values,
)
from aydiv_cli.sources.waymo_range import (
    azimuth_correction,
    bin_points,
    pixel_of,
    row_edges,
    row_inclinations,
    rpy_from_matrix,
)

SYNTH_TO_WAYMO = {
    "car": "TYPE_VEHICLE",
    "van": "TYPE_VEHICLE",
    "truck": "TYPE_VEHICLE",
    "pedestrian": "TYPE_PEDESTRIAN",
    "cyclist": "TYPE_CYCLIST",
    "post": "TYPE_SIGN",
    "mailbox": "TYPE_SIGN",
}
SPIN_S = 0.1


@dataclass
class WaymoLaser:
    name: str
    height: int
    width: int
    extrinsic: np.ndarray  # T_vehicle_from_lidar
    lo: float
    hi: float
    values: np.ndarray | None = None  # explicit ascending inclinations
    half_fov: float = np.pi  # azimuth coverage around the sensor's +x, for assignment

    @property
    def inclinations(self) -> np.ndarray:
        return row_inclinations(self.height, self.lo, self.hi, self.values)


def _pose(x, y, z, yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = x, y, z
    return T


def default_lasers(top_origin=(0.0, 0.0, 1.8), top_shape=(64, 2650), short_shape=(200, 600)):
    h, w = top_shape
    lo, hi = np.deg2rad(-17.6), np.deg2rad(2.4)
    u = np.linspace(0.0, 1.0, h)
    values = lo + (hi - lo) * (0.7 * u + 0.3 * u * u)  # denser at the bottom, like real TOPs
    sh, sw = short_shape
    short = [("FRONT", 4.0, 0.0, 0.0), ("SIDE_LEFT", 2.0, 1.0, np.pi / 2)]
    short += [("SIDE_RIGHT", 2.0, -1.0, -np.pi / 2), ("REAR", -1.0, 0.0, np.pi)]
    return [
        WaymoLaser("TOP", h, w, _pose(*top_origin, yaw=0.0148), lo, hi, values),
        *(
            WaymoLaser(n, sh, sw, _pose(x, y, 0.7, yaw), -1.2, 0.5, None, np.deg2rad(60))
            for n, x, y, yaw in short
        ),
    ]


def _motion(width: int, speed: float) -> np.ndarray:
    """(W, 4, 4) T_frame_vehicle_from_pixel_vehicle: forward motion over one spin."""
    dt = ((np.arange(width) + 0.5) / width - 0.5) * SPIN_S
    T = np.tile(np.eye(4), (width, 1, 1))
    T[:, 0, 3] = speed * dt
    return T


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def encode_lidar(points: np.ndarray, lasers: list[WaymoLaser], top_speed: float, nlz_behind: float):
    """Range images per laser (return 1, return 2) and the written points' order and bounds."""
    n = len(points)
    owner = np.full(n, -1)
    pix = np.zeros((n, 2), np.int64)
    sensor = np.zeros((n, 3))
    xyz = points[:, :3].astype(np.float64)
    for li, laser in enumerate(lasers):  # a loop over lasers
        todo = np.nonzero(owner < 0)[0]
        inv = np.linalg.inv(laser.extrinsic)
        p_v = xyz[todo]
        az_corr = azimuth_correction(laser.extrinsic)
        rows, cols, inside = pixel_of(_apply(inv, p_v), laser.inclinations, laser.width, az_corr)
        if laser.name == "TOP" and top_speed:  # where the moving vehicle saw the point
            motion_inv = np.linalg.inv(_motion(laser.width, top_speed))
            for _ in range(2):
                p_v = _apply_batch(motion_inv[cols], xyz[todo])
                rows, cols, inside = pixel_of(
                    _apply(inv, p_v), laser.inclinations, laser.width, az_corr
                )
            p_v = _apply_batch(motion_inv[cols], xyz[todo])
        p_s = _apply(inv, p_v)
        az = np.arctan2(p_s[:, 1], p_s[:, 0])
        covered = inside & (np.abs(az) <= laser.half_fov)
        sel = todo[covered]
        owner[sel] = li
        pix[sel] = np.c_[rows[covered], cols[covered]]
        sensor[sel] = p_s[covered]

    images, order, bound = [None] * len(lasers), [], []
    for li in sorted(range(len(lasers)), key=lambda i: LASER_NAMES[lasers[i].name]):
        laser = lasers[li]
        idx = np.nonzero(owner == li)[0]
        r = np.linalg.norm(sensor[idx], axis=1)
        rank, _ = bin_points(pix[idx, 0], pix[idx, 1], r, laser.height, laser.width)
        edges = row_edges(laser.inclinations)[::-1]  # descending: row i spans edges[i+1]..[i]
        half_h = np.maximum(edges[:-1] - laser.inclinations, laser.inclinations - edges[1:])
        half_w = np.pi / laser.width
        rets = []
        for ret in (0, 1):
            k = idx[rank == ret]
            rr = np.linalg.norm(sensor[k], axis=1)
            ri = np.zeros((laser.height, laser.width, 4), np.float32)
            ri[..., 0] = -1.0
            i = points[k, 3].astype(np.float64)
            rows, cols = pix[k, 0], pix[k, 1]
            ri[rows, cols, 0] = rr
            ri[rows, cols, 1] = np.arctanh(np.clip(i, 0.0, 1 - 1e-6))
            ri[rows, cols, 2] = 0.1 + 0.2 * i
            ri[rows, cols, 3] = np.where(points[k, 0] < nlz_behind, 1.0, -1.0)
            rets.append(ri)
            lin = np.argsort(rows * laser.width + cols)
            order.append(k[lin])
            bound.append((rr * (half_h[rows] + half_w) + 2e-3)[lin])
        images[li] = rets
    return images, np.concatenate(order), np.concatenate(bound)


def _apply_batch(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", T[:, :3, :3], p) + T[:, :3, 3]


def _enum(codes, names: dict[str, int], enums: str) -> pa.Array:
    codes = np.asarray(codes, dtype=np.int64)
    if enums == "str":
        lookup = np.array(list(names), dtype=object)[np.argsort(list(names.values()))]
        return pa.array(lookup[codes].tolist(), pa.string())
    return pa.array(codes.astype(np.int8), pa.int8())


def _fixed(values: np.ndarray, size: int, dtype) -> pa.Array:
    flat = pa.array(np.ascontiguousarray(values, dtype=dtype).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, size)


def _lists(arrays: list[np.ndarray], dtype) -> pa.Array:
    offsets = np.concatenate([[0], np.cumsum([a.size for a in arrays])]).astype(np.int32)
    values = np.concatenate([a.reshape(-1) for a in arrays]) if arrays else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values.astype(dtype)))


def _write(path: Path, columns: dict, rng, row_group_rows: int | None) -> None:
    table = pa.table(columns)
    if rng is not None:
        table = table.take(pa.array(rng.permutation(table.num_rows)))
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(
        table, path, row_group_size=row_group_rows or max(table.num_rows, 1), compression="zstd"
    )


def write_waymo_segment(
    split_dir: str | Path,
    segment: str,
    frames: list[Frame],
    lasers: list[WaymoLaser] | None = None,
    categories: dict[str, str] = SYNTH_TO_WAYMO,
    start_us: int = 1_552_440_195_362_591,
    top_speed: float = 5.0,
    nlz_behind: float = -20.0,
    enums: str = "int",
    transform_dtype=np.float64,
    row_group_rows: int | None = None,
    shuffle_seed: int | None = 0,
    labels: bool = True,
    lidar_pose: bool = True,
) -> list[dict]:
    """Write `frames` as segment `<split_dir>/<component>/<segment>.parquet`.

    Returns per frame {"order": written point indices in reader order, "bound": their
    round-trip bounds (m), "boxes": mask of the frame's boxes written to lidar_box}."""
    split_dir = Path(split_dir)
    lasers = lasers or default_lasers()
    rng = None if shuffle_seed is None else np.random.default_rng(shuffle_seed)
    path = {c: split_dir / c / f"{segment}.parquet" for c in COMPONENTS}
    lidar: dict[str, list] = {k: [] for k in ("ts", "laser", "r1", "r2")}
    pose_rows: list[np.ndarray] = []
    boxes: dict[str, list] = {k: [] for k in ("ts", "id", "params", "type", "n", "ntop")}
    cams: dict[str, list] = {k: [] for k in ("ts", "name", "image", "pose")}
    out = []
    tss = [start_us + k * 100_000 for k in range(len(frames))]
    top = next(i for i, las in enumerate(lasers) if las.name == "TOP")
    for ts, frame in zip(tss, frames, strict=True):  # a loop over frames
        images, order, bound = encode_lidar(frame.points, lasers, top_speed, nlz_behind)
        for laser, (r1, r2) in zip(lasers, images, strict=True):
            lidar["ts"].append(ts)
            lidar["laser"].append(LASER_NAMES[laser.name])
            lidar["r1"].append(r1)
            lidar["r2"].append(r2)
        T_wv = frame.T_world_from_ego
        moved = T_wv @ _motion(lasers[top].width, top_speed)  # (W, 4, 4) per column
        rpy_xyz = np.c_[rpy_from_matrix(moved[:, :3, :3]), moved[:, :3, 3]]
        pose_rows.append(
            np.broadcast_to(rpy_xyz, (lasers[top].height, lasers[top].width, 6)).astype(np.float32)
        )
        b = frame.boxes
        keep = np.isin(b.category.astype(str), list(categories))
        written = frame.points[order]
        n_top = sum(len(images[top][r][images[top][r][..., 0] > 0]) for r in (0, 1))
        boxes["ts"].append(np.full(keep.sum(), ts, np.int64))
        boxes["id"].append(b.track_id[keep])
        boxes["params"].append(b.params[keep])
        boxes["type"].append([BOX_TYPES[t] for t in map_labels(b.category[keep], categories)])
        boxes["n"].append(count_points(written, b.params[keep]))
        boxes["ntop"].append(count_points(written[:n_top], b.params[keep]))
        for cam in frame.cameras:
            cams["ts"].append(ts)
            cams["name"].append(CAMERA_NAMES[cam.name])
            cams["image"].append(cam.image)
            cams["pose"].append(T_wv)
        out.append({"order": order, "bound": bound, "boxes": keep})

    seg = lambda n: pa.array([segment] * n, pa.string())  # noqa: E731
    nl = len(lidar["ts"])
    lidar_cols = {KEY_SEGMENT: seg(nl), KEY_TS: pa.array(lidar["ts"], pa.int64())}
    lidar_cols[KEY_LASER] = _enum(lidar["laser"], LASER_NAMES, enums)
    for r, key in ((1, "r1"), (2, "r2")):
        lidar_cols[ri_values("lidar", r)] = _lists(lidar[key], np.float32)
        lidar_cols[ri_shape("lidar", r)] = _fixed([a.shape for a in lidar[key]], 3, np.int32)
    _write(path["lidar"], lidar_cols, rng, row_group_rows)

    _write(
        path["lidar_calibration"],
        {
            KEY_SEGMENT: seg(len(lasers)),
            KEY_LASER: _enum([LASER_NAMES[las.name] for las in lasers], LASER_NAMES, enums),
            CALIB_EXTRINSIC: _fixed([las.extrinsic for las in lasers], 16, transform_dtype),
            BEAM_MIN: pa.array([las.lo for las in lasers], pa.float64()),
            BEAM_MAX: pa.array([las.hi for las in lasers], pa.float64()),
            BEAM_VALUES: pa.array(
                [None if las.values is None else list(las.values) for las in lasers],
                pa.list_(pa.float64()),
            ),
        },
        None,
        None,
    )
    if lidar_pose:
        n = len(frames)
        _write(
            path["lidar_pose"],
            {
                KEY_SEGMENT: seg(n),
                KEY_TS: pa.array(tss, pa.int64()),
                KEY_LASER: _enum([LASER_NAMES["TOP"]] * n, LASER_NAMES, enums),
                ri_values("lidar_pose", 1): _lists(pose_rows, np.float32),
                ri_shape("lidar_pose", 1): _fixed([p.shape for p in pose_rows], 3, np.int32),
            },
            rng,
            row_group_rows,
        )
    _write(
        path["vehicle_pose"],
        {
            KEY_SEGMENT: seg(len(frames)),
            KEY_TS: pa.array(tss, pa.int64()),
            VEHICLE_POSE: _fixed([f.T_world_from_ego for f in frames], 16, transform_dtype),
        },
        rng,
        None,
    )
    if labels:
        params = np.concatenate(boxes["params"]) if frames else np.zeros((0, 7))
        nb = len(params)
        n_pts = np.concatenate(boxes["n"]).astype(np.int64)
        diff = np.where(n_pts <= 5, 2, 1).astype(np.int8)
        box_cols = {
            KEY_SEGMENT: seg(nb),
            KEY_TS: pa.array(np.concatenate(boxes["ts"])),
            KEY_OBJECT: pa.array(np.concatenate(boxes["id"]).tolist(), pa.string()),
        }
        for k, name in enumerate(BOX_CENTER + BOX_SIZE + (BOX_HEADING,)):
            box_cols[name] = pa.array(params[:, k], pa.float64())
        box_cols[BOX_TYPE] = _enum(np.concatenate(boxes["type"]), BOX_TYPES, enums)
        box_cols[BOX_NUM_POINTS] = pa.array(n_pts)
        box_cols[BOX_NUM_TOP_POINTS] = pa.array(np.concatenate(boxes["ntop"]).astype(np.int64))
        for name in BOX_SPEED + BOX_ACCELERATION:
            box_cols[name] = pa.array(np.zeros(nb))
        box_cols[BOX_DIFFICULTY] = pa.array(diff, pa.int8())
        box_cols[BOX_TRACKING_DIFFICULTY] = pa.array(diff, pa.int8())
        _write(path["lidar_box"], box_cols, rng, row_group_rows)
    if frames and frames[0].cameras:
        nc = len(cams["ts"])
        _write(
            path["camera_image"],
            {
                KEY_SEGMENT: seg(nc),
                KEY_TS: pa.array(cams["ts"], pa.int64()),
                KEY_CAMERA: _enum(cams["name"], CAMERA_NAMES, enums),
                CAMERA_IMAGE: pa.array(cams["image"], pa.binary()),
                CAMERA_POSE: _fixed(cams["pose"], 16, transform_dtype),
                CAMERA_POSE_TIME: pa.array(np.asarray(cams["ts"]) / 1e6 + 0.05),
            },
            rng,
            row_group_rows,
        )
        first = frames[0].cameras
        calib = [opencv_to_camera(c.K, c.dist, c.T_cam_from_ego) for c in first]
        cal_cols = {
            KEY_SEGMENT: seg(len(first)),
            KEY_CAMERA: _enum([CAMERA_NAMES[c.name] for c in first], CAMERA_NAMES, enums),
        }
        for k, name in enumerate(CAMERA_INTRINSIC):
            cal_cols[name] = pa.array([intr[k] for intr, _ in calib], pa.float64())
        cal_cols[CAMERA_EXTRINSIC] = _fixed([E for _, E in calib], 16, transform_dtype)
        cal_cols[CAMERA_WIDTH] = pa.array([c.width for c in first], pa.int32())
        cal_cols[CAMERA_HEIGHT] = pa.array([c.height for c in first], pa.int32())
        cal_cols[CAMERA_SHUTTER] = _enum([2] * len(first), {"LEFT_TO_RIGHT": 2}, "int")
        _write(path["camera_calibration"], cal_cols, None, None)
    return out
