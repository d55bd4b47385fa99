"""`source: waymo` — Waymo Open Dataset v2 (parquet components): five LiDARs, five cameras.

Layout (`--source-dir` is the folder holding the split folders):

    <split>/<component>/<segment_context_name>.parquet
    components read: lidar, lidar_calibration, vehicle_pose (always); lidar_pose (for the TOP
    per-pixel pose); lidar_box (labelled splits); camera_image, camera_calibration (cameras)

Splits are the sub-folders with a `lidar/` folder (training, validation, testing); a split in
`unlabelled_splits` (default testing) has no boxes. Work unit = one segment
(`--segments <segment_context_name>`); its frames are the lidar file's timestamps in time
order; segment = the context name, timestamp_us = key.frame_timestamp_micros, pose =
vehicle_pose's world_from_vehicle.

Points: each laser of `lasers` and each return of `returns`, converted from range images by
`aydiv_cli.sources.waymo_range` (TOP with its per-pixel pose when `top_pixel_pose`), merged
in laser-code then return order, in the vehicle frame. Intensity: Waymo's raw intensity is
unbounded; `intensity: tanh` (default, as OpenPCDet) or `clip` maps it into [0, 1]. Extra
features (`extra_features`): elongation (raw), return_index (0 first, 1 second), laser_id
(1 TOP .. 5 REAR), in_nlz (1 in a no-label zone, else 0). No point is dropped.
Boxes: lidar_box rows of the frame: centre, size (l, w, h), heading; category = the type name
(TYPE_VEHICLE, ...), label by `labels`; num_points = num_lidar_points_in_box; difficulty =
difficulty_level.detection as given (0 unset, 1 LEVEL_1, 2 LEVEL_2); track_id =
laser_object_id. Cameras (`cameras`): JPEG bytes as they are, K and distortion (k1, k2, p1,
p2, k3) from camera_calibration, the Waymo camera frame turned into OpenCV
(`aydiv_cli.sources.waymo_format`); with `motion_compensate_cameras` the extrinsic also
carries the ego motion between the frame pose and the image's own pose.

Memory stays bounded whatever the segment size: component files are read by frame groups
that fit `buffer_mb` (see `aydiv_cli.sources.parquet_stream`).

Bad input: a missing or corrupt component file skips the segment under `--on-error skip`
(from the frame it was found at, when found mid-stream); a frame without a pose, a laser
without calibration or an inconsistent range image skips that frame.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import Field, field_validator

from aydiv_cli.contracts.source import SourceStage, WorkUnit
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import Boxes, CameraImage, Frame, wrap_angle
from aydiv_cli.registry import StageConfig
from aydiv_cli.sources.common import (
    BadFile,
    FolderSplits,
    count_points,
    image_size,
    map_labels,
    require_columns,
    require_numeric,
)
from aydiv_cli.sources.parquet_stream import (
    BATCH_BYTES,
    ComponentFile,
    GroupedReader,
    Rows,
    RowsByKey,
    plan_groups,
)
from aydiv_cli.sources.waymo_format import (
    BEAM_MAX,
    BEAM_MIN,
    BEAM_VALUES,
    BOX_CENTER,
    BOX_DIFFICULTY,
    BOX_HEADING,
    BOX_NUM_POINTS,
    BOX_SIZE,
    BOX_TYPE,
    BOX_TYPES,
    CALIB_EXTRINSIC,
    CAMERA_EXTRINSIC,
    CAMERA_HEIGHT,
    CAMERA_IMAGE,
    CAMERA_INTRINSIC,
    CAMERA_NAMES,
    CAMERA_POSE,
    CAMERA_WIDTH,
    KEY_CAMERA,
    KEY_LASER,
    KEY_OBJECT,
    KEY_TS,
    LASER_NAMES,
    TEXT_COLUMNS,
    TOP,
    VEHICLE_POSE,
    camera_to_opencv,
    decode_enum,
    enum_name,
    ri_shape,
    ri_values,
    transforms,
)
from aydiv_cli.sources.waymo_range import range_image_to_points, row_inclinations

LaserName = Literal["TOP", "FRONT", "SIDE_LEFT", "SIDE_RIGHT", "REAR"]
CameraName = Literal["FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT"]
ExtraFeature = Literal["elongation", "return_index", "laser_id", "in_nlz"]
DEFAULT_LABELS: dict[str, str | None] = {
    "TYPE_VEHICLE": "VEHICLE",
    "TYPE_PEDESTRIAN": "PEDESTRIAN",
    "TYPE_CYCLIST": "CYCLIST",
    "TYPE_SIGN": None,
    "TYPE_UNKNOWN": None,
}


class WaymoConfig(StageConfig):
    labels: dict[str, str | None] = Field(
        default_factory=lambda: dict(DEFAULT_LABELS),
        description="box type -> preset class (the whole table); unlisted or null = unlabelled",
    )
    lasers: list[LaserName] = Field(
        default_factory=lambda: ["TOP", "FRONT", "SIDE_LEFT", "SIDE_RIGHT", "REAR"],
        min_length=1,
        description="LiDARs whose points are kept (merged in the vehicle frame)",
    )
    returns: list[Literal[1, 2]] = Field(
        default_factory=lambda: [1, 2], min_length=1, description="range-image returns to keep"
    )
    cameras: list[CameraName] = Field(
        default_factory=lambda: ["FRONT", "FRONT_LEFT", "FRONT_RIGHT", "SIDE_LEFT", "SIDE_RIGHT"],
        description="cameras to store ([] converts without camera_image / camera_calibration)",
    )
    extra_features: list[ExtraFeature] = Field(
        default_factory=lambda: ["elongation"],
        description="per-point features kept after x, y, z, intensity",
    )
    intensity: Literal["tanh", "clip"] = Field(
        "tanh", description="raw intensity -> [0, 1]: tanh (OpenPCDet) or clip"
    )
    top_pixel_pose: bool = Field(
        True, description="apply the TOP LiDAR's per-pixel pose (needs the lidar_pose component)"
    )
    motion_compensate_cameras: bool = Field(
        True, description="fold the ego motion between frame pose and image pose into extrinsics"
    )
    unlabelled_splits: list[str] = Field(
        default_factory=lambda: ["testing"], description="splits without lidar_box"
    )
    buffer_mb: float = Field(
        1024.0, gt=0, description="decoded component rows held at once per segment (MB)"
    )
    spill_dir: str | None = Field(
        None,
        description="where an unsorted segment that exceeds buffer_mb is staged, LZ4-compressed "
        "Arrow, while it is converted (default: the system temp dir)",
    )

    @field_validator("labels")
    @classmethod
    def _types(cls, v: dict[str, str | None]) -> dict[str, str | None]:
        for name in v:
            if name not in BOX_TYPES:
                raise ValueError(f"unknown Waymo box type {name!r} (known: {', '.join(BOX_TYPES)})")
        return v


@dataclass
class _LaserCalib:
    extrinsic: np.ndarray
    lo: float
    hi: float
    values: np.ndarray | None


@dataclass
class _CameraCalib:
    K: np.ndarray
    dist: np.ndarray
    T_cam_from_vehicle: np.ndarray
    width: int
    height: int


@dataclass
class _Segment:
    """What a segment's frames share, loaded once per work unit."""

    name: str
    paths: dict[str, Path]
    frames: np.ndarray  # sorted frame timestamps (us)
    poses: dict[int, np.ndarray]
    lasers: dict[int, _LaserCalib]
    cameras: dict[int, _CameraCalib]
    streams: dict[str, ComponentFile] = field(default_factory=dict)


class WaymoSource(FolderSplits, SourceStage):
    """Waymo Open Dataset v2 segments: range images of five LiDARs, five cameras, boxes."""

    name: ClassVar[str] = "waymo"
    Config: ClassVar[type[WaymoConfig]] = WaymoConfig

    def is_split_dir(self, d: Path) -> bool:
        return (d / "lidar").is_dir()

    def units(self, split: str) -> list[WorkUnit]:
        root = self._split(split)
        out = []
        for p in sorted((root / "lidar").glob("*.parquet")):
            try:  # the frame count, for the progress bar: vehicle_pose has one row a frame
                n = pq.ParquetFile(root / "vehicle_pose" / p.name).metadata.num_rows
            except (OSError, pa.ArrowException):
                n = None
            out.append(WorkUnit(p.stem, n))
        return out

    def frames(self, split: str, unit: str, limit: int | None = None) -> Iterator[Frame]:
        if not (self._split(split) / "lidar" / f"{unit}.parquet").exists():
            raise UsageError(f"waymo split {split!r} has no segment {unit!r}")
        try:
            seg = self._open(split, unit)
        except BadFile as e:
            self.problem(e.path, e.message)
            return
        frames = seg.frames if limit is None else seg.frames[: max(limit, 0)]
        budget = self.config.buffer_mb * 1e6
        batch = min(BATCH_BYTES, budget / 4)
        groups = plan_groups(frames, list(seg.streams.values()), budget)
        with tempfile.TemporaryDirectory(prefix="aydiv-waymo-", dir=self.config.spill_dir) as tmp:
            try:
                readers = {c: GroupedReader(f, groups, batch, tmp) for c, f in seg.streams.items()}
            except BadFile as e:
                self.problem(e.path, e.message)
                return
            for i, group in enumerate(groups):
                try:
                    rows = {c: r.read(i) for c, r in readers.items()}
                except BadFile as e:
                    self.problem(e.path, f"{e.message}; segment skipped from frame {group[0]} on")
                    return
                for ts in group:
                    try:
                        frame = self._frame(seg, rows, int(ts))
                    except BadFile as e:
                        self.problem(e.path, e.message)
                        continue
                    yield frame
                rows = None  # release this group before the next one is read

    # -- per segment --------------------------------------------------------------------
    def _open(self, split: str, unit: str) -> _Segment:
        cfg = self.config
        root = self._split(split)
        paths = {c: root / c / f"{unit}.parquet" for c in _components(cfg, split)}
        lidar_cols = [KEY_LASER] + [
            c for r in cfg.returns for c in (ri_values("lidar", r), ri_shape("lidar", r))
        ]
        streams = {"lidar": ComponentFile(paths["lidar"], lidar_cols, KEY_TS)}
        if "lidar_pose" in paths:
            if not paths["lidar_pose"].exists():
                raise BadFile(
                    paths["lidar_pose"],
                    "missing file (the TOP per-pixel pose; set source.config.top_pixel_pose=false "
                    "to convert without it)",
                )
            pose_cols = [KEY_LASER, ri_values("lidar_pose", 1), ri_shape("lidar_pose", 1)]
            streams["lidar_pose"] = ComponentFile(paths["lidar_pose"], pose_cols, KEY_TS)
        if "lidar_box" in paths:
            box_cols = [*BOX_CENTER, *BOX_SIZE, BOX_HEADING, BOX_TYPE]
            optional = [BOX_NUM_POINTS, BOX_DIFFICULTY, KEY_OBJECT]
            streams["lidar_box"] = ComponentFile(paths["lidar_box"], box_cols, KEY_TS, optional)
        cameras = {}
        if cfg.cameras:
            for c in ("camera_image", "camera_calibration"):
                if not paths[c].exists():
                    raise BadFile(
                        paths[c],
                        "missing file (set source.config.cameras=[] to convert without cameras)",
                    )
            streams["camera_image"] = ComponentFile(
                paths["camera_image"], [KEY_CAMERA, CAMERA_IMAGE], KEY_TS, [CAMERA_POSE]
            )
            cameras = _camera_calibration(paths["camera_calibration"])
        for f in streams.values():
            numbers = [c for c in f.columns if c not in TEXT_COLUMNS]
            require_numeric(f.pf.schema_arrow, numbers, f.path)
        frames = np.unique(streams["lidar"].keys())
        return _Segment(
            unit,
            paths,
            frames,
            _vehicle_poses(paths["vehicle_pose"]),
            _lidar_calibration(paths["lidar_calibration"]),
            cameras,
            streams,
        )

    # -- per frame ----------------------------------------------------------------------
    def _frame(self, seg: _Segment, rows: dict[str, RowsByKey], ts: int) -> Frame:
        pose = seg.poses.get(ts)
        if pose is None:
            raise BadFile(seg.paths["vehicle_pose"], f"no pose for frame {ts}")
        points = self._points(seg, rows, ts, pose)
        boxes = Boxes.empty()
        if "lidar_box" in rows:
            boxes = self._boxes(seg, rows["lidar_box"].rows(ts), points)
        cameras = []
        if "camera_image" in rows:
            cameras = self._cameras(seg, rows["camera_image"].rows(ts), pose)
        return Frame(
            f"{seg.name}/{ts}", seg.name, ts, pose, points, self.point_features(), cameras, boxes
        )

    def _points(self, seg: _Segment, rows, ts: int, pose: np.ndarray) -> np.ndarray:
        cfg = self.config
        path = seg.paths["lidar"]
        table = rows["lidar"].rows(ts)
        codes = decode_enum(table.column(KEY_LASER), LASER_NAMES, path, KEY_LASER)
        if len(np.unique(codes)) != len(codes):
            raise BadFile(path, f"frame {ts}: a laser has more than one row")
        wanted = {LASER_NAMES[n] for n in cfg.lasers}
        pixel_pose = None
        if "lidar_pose" in rows and TOP in wanted and TOP in codes:
            pixel_pose = self._pixel_pose(seg, rows["lidar_pose"].rows(ts), ts)
        parts = []
        for i in np.argsort(codes):
            code = int(codes[i])
            if code not in wanted:
                continue
            calib = seg.lasers.get(code)
            if calib is None:
                raise BadFile(
                    seg.paths["lidar_calibration"],
                    f"no calibration for laser {enum_name(code, LASER_NAMES)}",
                )
            for ret in cfg.returns:
                ri = _range_image(table, "lidar", ret, i, path, ts)
                H = ri.shape[0]
                if calib.values is not None and len(calib.values) != H:
                    raise BadFile(
                        seg.paths["lidar_calibration"],
                        f"{BEAM_VALUES}: {len(calib.values)} inclinations, the image has {H} rows",
                    )
                incl = row_inclinations(H, calib.lo, calib.hi, calib.values)
                pp = pixel_pose if code == TOP else None
                if pp is not None and pp.shape[:2] != ri.shape[:2]:
                    raise BadFile(
                        seg.paths["lidar_pose"],
                        f"frame {ts}: pixel pose {pp.shape[:2]} != range image {ri.shape[:2]}",
                    )
                xyz, ch, _ = range_image_to_points(
                    ri, calib.extrinsic, incl, pp, pose if pp is not None else None
                )
                parts.append(self._features(xyz, ch, ret, code))
        nf = len(self.point_features())
        return np.concatenate(parts, axis=0) if parts else np.zeros((0, nf), np.float32)

    def _features(self, xyz: np.ndarray, ch: np.ndarray, ret: int, code: int) -> np.ndarray:
        raw = ch[:, 0].astype(np.float64)
        intensity = np.tanh(raw) if self.config.intensity == "tanh" else np.clip(raw, 0.0, 1.0)
        cols = [xyz, intensity[:, None]]
        for name in self.config.extra_features:
            if name == "elongation":
                cols.append(ch[:, 1:2])
            elif name == "return_index":
                cols.append(np.full((len(xyz), 1), ret - 1.0))
            elif name == "laser_id":
                cols.append(np.full((len(xyz), 1), float(code)))
            else:  # in_nlz
                cols.append((ch[:, 2:3] > 0).astype(np.float32))
        return np.concatenate(cols, axis=1).astype(np.float32)

    def _pixel_pose(self, seg: _Segment, table: Rows, ts: int) -> np.ndarray | None:
        path = seg.paths["lidar_pose"]
        codes = decode_enum(table.column(KEY_LASER), LASER_NAMES, path, KEY_LASER)
        top = np.nonzero(codes == TOP)[0]
        if len(top) == 0:
            raise BadFile(path, f"frame {ts}: no TOP per-pixel pose")
        pp = _range_image(table, "lidar_pose", 1, int(top[0]), path, ts)
        if pp.shape[2] != 6:
            raise BadFile(path, f"frame {ts}: per-pixel pose has {pp.shape[2]} channels, not 6")
        return pp

    def _boxes(self, seg: _Segment, table: Rows, points: np.ndarray) -> Boxes:
        path = seg.paths["lidar_box"]
        n = len(table)
        num = lambda c: table.column(c).to_numpy().astype(np.float64)  # noqa: E731
        params = np.stack(
            [
                *(num(c) for c in BOX_CENTER),
                *(num(c) for c in BOX_SIZE),
                wrap_angle(num(BOX_HEADING)),
            ],
            axis=1,
        ).reshape(n, 7)
        types = decode_enum(table.column(BOX_TYPE), BOX_TYPES, path, BOX_TYPE)
        lookup = np.array(list(BOX_TYPES), dtype=object)  # codes 0..4 in order
        inside = (types >= 0) & (types < len(lookup))
        category = np.where(inside, lookup[types.clip(0, len(lookup) - 1)], "TYPE_UNKNOWN")
        f = seg.streams["lidar_box"]
        if f.has(BOX_NUM_POINTS):
            num_points = table.column(BOX_NUM_POINTS).fill_null(0).to_numpy()
        else:  # not in the file: count them in this frame's points
            num_points = count_points(points, params)
        difficulty = np.zeros(n, np.int8)
        if f.has(BOX_DIFFICULTY):
            difficulty = table.column(BOX_DIFFICULTY).fill_null(0).to_numpy()
        track = np.full(n, "", object)
        if f.has(KEY_OBJECT):
            track = np.array(table.column(KEY_OBJECT).to_pylist(), dtype=object)
        return Boxes(
            params,
            map_labels(category, self.config.labels),
            category,
            num_points,
            difficulty,
            track,
        )

    def _cameras(self, seg: _Segment, table: Rows, pose: np.ndarray) -> list[CameraImage]:
        path = seg.paths["camera_image"]
        codes = decode_enum(table.column(KEY_CAMERA), CAMERA_NAMES, path, KEY_CAMERA)
        wanted = {CAMERA_NAMES[n] for n in self.config.cameras}
        has_pose = (
            seg.streams["camera_image"].has(CAMERA_POSE) and self.config.motion_compensate_cameras
        )
        image_poses = transforms(table.column(CAMERA_POSE), path, CAMERA_POSE) if has_pose else None
        out = []
        for i in np.argsort(codes, kind="stable"):
            code = int(codes[i])
            if code not in wanted:
                continue
            name = enum_name(code, CAMERA_NAMES)
            cal = seg.cameras.get(code)
            if cal is None:
                raise BadFile(seg.paths["camera_calibration"], f"no calibration for camera {name}")
            jpg = table.scalar(CAMERA_IMAGE, int(i))
            size = image_size(jpg, "jpeg", f"{path} [{name}]")
            if size != (cal.width, cal.height):
                want = f"{cal.width}x{cal.height}"
                raise BadFile(
                    path, f"{name}: image is {size[0]}x{size[1]}, calibration says {want}"
                )
            T = cal.T_cam_from_vehicle
            if image_poses is not None:
                T = T @ np.linalg.inv(image_poses[i]) @ pose
            out.append(CameraImage(name, jpg, "jpeg", cal.width, cal.height, cal.K, cal.dist, T))
        return out


def _components(cfg: WaymoConfig, split: str) -> list[str]:
    comps = ["lidar", "lidar_calibration", "vehicle_pose"]
    if cfg.top_pixel_pose and "TOP" in cfg.lasers:
        comps.append("lidar_pose")
    if split not in cfg.unlabelled_splits:
        comps.append("lidar_box")
    if cfg.cameras:
        comps += ["camera_image", "camera_calibration"]
    return comps


def _read_small(path: Path, columns: list[str], optional=()) -> pa.Table:
    """A small component (calibrations, poses) read whole."""
    if not path.exists():
        raise BadFile(path, "missing file")
    try:
        schema = pq.read_schema(path)
        require_columns(schema, columns, path)
        names = [*columns, *(c for c in optional if c in schema.names)]
        require_numeric(schema, [c for c in names if c not in TEXT_COLUMNS], path)
        return pq.read_table(path, columns=names)
    except (OSError, pa.ArrowException) as e:
        raise BadFile(path, f"corrupt parquet file ({type(e).__name__}: {e})") from None


def _vehicle_poses(path: Path) -> dict[int, np.ndarray]:
    table = _read_small(path, [KEY_TS, VEHICLE_POSE])
    ts = table.column(KEY_TS).to_numpy()
    T = transforms(table.column(VEHICLE_POSE), path, VEHICLE_POSE)
    return dict(zip(ts.tolist(), T, strict=True))


def _lidar_calibration(path: Path) -> dict[int, _LaserCalib]:
    table = _read_small(path, [KEY_LASER, CALIB_EXTRINSIC, BEAM_MIN, BEAM_MAX], [BEAM_VALUES])
    codes = decode_enum(table.column(KEY_LASER), LASER_NAMES, path, KEY_LASER)
    E = transforms(table.column(CALIB_EXTRINSIC), path, CALIB_EXTRINSIC)
    lo = table.column(BEAM_MIN).to_numpy().astype(np.float64)
    hi = table.column(BEAM_MAX).to_numpy().astype(np.float64)
    values = (
        table.column(BEAM_VALUES).to_pylist()
        if BEAM_VALUES in table.column_names
        else [None] * len(codes)
    )
    return {
        int(c): _LaserCalib(
            E[i],
            float(lo[i]),
            float(hi[i]),
            None if not values[i] else np.asarray(values[i], np.float64),
        )
        for i, c in enumerate(codes)
    }


def _camera_calibration(path: Path) -> dict[int, _CameraCalib]:
    table = _read_small(
        path, [KEY_CAMERA, *CAMERA_INTRINSIC, CAMERA_EXTRINSIC, CAMERA_WIDTH, CAMERA_HEIGHT]
    )
    codes = decode_enum(table.column(KEY_CAMERA), CAMERA_NAMES, path, KEY_CAMERA)
    intr = np.stack(
        [table.column(c).to_numpy().astype(np.float64) for c in CAMERA_INTRINSIC], axis=1
    )
    E = transforms(table.column(CAMERA_EXTRINSIC), path, CAMERA_EXTRINSIC)
    w = table.column(CAMERA_WIDTH).to_numpy()
    h = table.column(CAMERA_HEIGHT).to_numpy()
    out = {}
    for i, c in enumerate(codes):  # five cameras
        K, dist, T = camera_to_opencv(intr[i], E[i])
        out[int(c)] = _CameraCalib(K, dist, T, int(w[i]), int(h[i]))
    return out


def _range_image(table: Rows, component: str, ret: int, i: int, path: Path, ts: int) -> np.ndarray:
    """Row i's range image (H, W, C) float32 of `component`'s return `ret`."""
    shape = tuple(int(s) for s in table.values(ri_shape(component, ret), i))
    flat = table.values(ri_values(component, ret), i)
    if len(shape) != 3 or int(np.prod(shape)) != len(flat):
        raise BadFile(
            path, f"frame {ts}: {ri_values(component, ret)} holds {len(flat)} values, shape {shape}"
        )
    return np.asarray(flat, dtype=np.float32).reshape(shape)
