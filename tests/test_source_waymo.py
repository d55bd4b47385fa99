"""`source: waymo`: the real v2 pose table, synthetic v2 segments round-tripped, bounded memory,
faults."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from aydiv_stages.sources.waymo import _vehicle_poses
from test_source_common import convert, corners, fixture

from aydiv_cli.cache import Manifest
from aydiv_cli.errors import DataError
from aydiv_cli.geometry.camera import pixel_index, project_points
from aydiv_cli.sources.parquet_stream import ComponentFile, GroupedReader, plan_groups
from aydiv_cli.sources.waymo_format import CAMERA_NAMES, KEY_CAMERA, KEY_TS, decode_enum, ri_values
from aydiv_cli.testing import default_lasers, write_waymo_segment
from aydiv_cli.testing.scenes import synth_frames, waymo_cameras

SEGMENT = "10023947602400723454_1120_000_1140_000"
KEY_LASER_COL = "key.laser_name"
ALL_FEATURES = "source.config.extra_features=[elongation,return_index,laser_id,in_nlz]"
_POOLS: list = []
SMALL = default_lasers(top_shape=(64, 1024), short_shape=(50, 150))
DIST = np.array([-0.12, 0.03, 4e-4, -3e-4, 0.002])


@pytest.fixture(scope="module")
def scene():
    frames = synth_frames(3, waymo_cameras(), seed=7)
    for f in frames:
        for cam in f.cameras:
            cam.dist = DIST.copy()  # Waymo images are distorted: the writer stores dist
    return frames


def test_real_vehicle_pose_is_a_pose_table():
    path = fixture("waymo_v2", "training", "vehicle_pose", f"{SEGMENT}.parquet")
    schema = pq.read_schema(path)
    assert schema.field("[VehiclePoseComponent].world_from_vehicle.transform").type.value_type == (
        pa.float32()
    )
    poses = _vehicle_poses(path)
    assert len(poses) == 199
    ts = np.array(sorted(poses))
    assert (
        ts[0] == 1552440195362591 and (np.diff(ts) > 90_000).all() and (np.diff(ts) < 110_000).all()
    )
    T = np.stack([poses[t] for t in ts])
    assert T.dtype == np.float64
    R = T[:, :3, :3]
    np.testing.assert_allclose(
        R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5
    )
    np.testing.assert_array_equal(T[:, 3], np.broadcast_to([0, 0, 0, 1], (199, 4)))
    np.testing.assert_allclose(T[0, :3, 3], [860.5947876, 15568.6748047, -651.4409790], rtol=1e-7)
    # ~20 s of driving at city speed: 10 Hz poses that move a plausible distance.
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert 0 <= step.max() < 3.5
    # The same segment's camera_hkp: camera names are strings there.
    hkp = pq.read_table(
        fixture("waymo_v2", "training", "camera_hkp", f"{SEGMENT}.parquet"), columns=[KEY_CAMERA]
    )
    codes = decode_enum(hkp.column(KEY_CAMERA), CAMERA_NAMES, "camera_hkp", KEY_CAMERA)
    assert set(codes.tolist()) <= {1, 2, 3, 4, 5} and (codes == 1).sum() > 0


def check_round_trip(cache, frames, info):
    assert cache.point_features == (
        "x",
        "y",
        "z",
        "intensity",
        "elongation",
        "return_index",
        "laser_id",
        "in_nlz",
    )
    for frame, src, inf in zip(cache, frames, info, strict=True):
        want = src.points[inf["order"]]
        assert len(frame.points) == len(want) > 0.9 * len(src.points)
        err = np.linalg.norm(frame.points[:, :3] - want[:, :3], axis=1)
        assert (err <= inf["bound"]).all()  # within the range-image discretisation
        np.testing.assert_allclose(frame.points[:, 3], want[:, 3], atol=2e-6)  # tanh(atanh(i))
        np.testing.assert_allclose(frame.points[:, 4], 0.1 + 0.2 * want[:, 3], atol=1e-6)
        assert set(np.unique(frame.points[:, 5])) == {0.0, 1.0}  # both returns
        assert set(np.unique(frame.points[:, 6])) == {1.0, 2.0, 3.0, 4.0, 5.0}  # five lidars
        np.testing.assert_array_equal(frame.points[:, 7], want[:, 0] < -20.0)
        # Boxes: same set (rows come in file order), 1e-4, categories, labels, difficulty.
        b = frame.boxes
        ref = src.boxes.select(inf["boxes"])
        order = np.argsort(b.track_id.astype(str))
        ref_order = np.argsort(ref.track_id.astype(str))
        np.testing.assert_allclose(b.params[order], ref.params[ref_order], atol=1e-4)
        cat = {"car": "TYPE_VEHICLE", "van": "TYPE_VEHICLE", "truck": "TYPE_VEHICLE"}
        cat |= {"pedestrian": "TYPE_PEDESTRIAN", "cyclist": "TYPE_CYCLIST", "post": "TYPE_SIGN"}
        cat |= {"mailbox": "TYPE_SIGN"}
        assert list(b.category[order]) == [cat[c] for c in ref.category[ref_order]]
        lab = {
            "TYPE_VEHICLE": "VEHICLE",
            "TYPE_PEDESTRIAN": "PEDESTRIAN",
            "TYPE_CYCLIST": "CYCLIST",
        }
        assert list(b.label) == [lab.get(c) for c in b.category]
        assert set(b.difficulty.tolist()) <= {1, 2}
        assert ((b.difficulty == 2) == (b.num_points <= 5)).all()
        # Cameras: five, JPEG bytes as written, geometry reproduced (distortion included).
        assert [c.name for c in frame.cameras] == [
            "FRONT",
            "FRONT_LEFT",
            "FRONT_RIGHT",
            "SIDE_LEFT",
            "SIDE_RIGHT",
        ]
        pts = corners(ref.params).reshape(-1, 3)
        for cam, rc in zip(frame.cameras, src.cameras, strict=True):
            assert cam.image == rc.image and (cam.width, cam.height) == (rc.width, rc.height)
            np.testing.assert_allclose(cam.dist, DIST)
            np.testing.assert_allclose(cam.T_cam_from_ego, rc.T_cam_from_ego, atol=1e-5)
            uv, _, ok = project_points(
                torch.from_numpy(pts), cam.K, cam.dist, cam.T_cam_from_ego, cam.width, cam.height
            )
            uv_ref, _, ok_ref = project_points(
                torch.from_numpy(pts), rc.K, rc.dist, rc.T_cam_from_ego, rc.width, rc.height
            )
            assert (ok == ok_ref).all() and ok.any()
            np.testing.assert_allclose(uv[ok].numpy(), uv_ref[ok].numpy(), atol=2e-3)
            assert (pixel_index(uv[ok]) == pixel_index(uv_ref[ok])).float().mean() > 0.99
        np.testing.assert_allclose(frame.T_world_from_ego, src.T_world_from_ego, atol=1e-3)


def test_round_trip_string_enums_float32_unsorted(tmp_path, scene):
    info = write_waymo_segment(
        tmp_path / "training", "seg-a", scene, enums="str", transform_dtype=np.float32
    )
    assert (
        pq.read_schema(tmp_path / "training/lidar/seg-a.parquet").field("key.laser_name").type
        == pa.string()
    )
    assert pq.ParquetFile(tmp_path / "training/lidar/seg-a.parquet").metadata.num_row_groups == 1
    _, cache = convert("waymo", tmp_path, tmp_path / "c", "training", [ALL_FEATURES])
    assert cache.frame_ids == [f"seg-a/{1_552_440_195_362_591 + k * 100_000}" for k in range(3)]
    check_round_trip(cache, scene, info)


def test_round_trip_int_enums_float64_small_row_groups(tmp_path, scene):
    info = write_waymo_segment(
        tmp_path / "validation", "seg-b", scene, row_group_rows=4, shuffle_seed=None
    )
    _, cache = convert("waymo", tmp_path, tmp_path / "c", "validation", [ALL_FEATURES])
    check_round_trip(cache, scene, info)
    # Sorted files with small row groups are read group by group, each row group once.
    f = ComponentFile(tmp_path / "validation/lidar/seg-b.parquet", [KEY_LASER_COL], KEY_TS)
    ts = np.unique(f.keys())
    reader = GroupedReader(f, [ts[:1], ts[1:2], ts[2:]], 1e6, tmp_path)
    assert reader.spill is None
    for i in range(3):
        assert set(reader.read(i).rows(ts[i]).column(KEY_LASER_COL).to_pylist()) == {1, 2, 3, 4, 5}
    # Without the TOP per-pixel pose the moving TOP's points land off by up to speed x 50 ms.
    _, raw = convert(
        "waymo",
        tmp_path,
        tmp_path / "d",
        "validation",
        [ALL_FEATURES, "source.config.top_pixel_pose=false"],
    )
    top = raw[0].points[:, 6] == 1
    want = scene[0].points[info[0]["order"]]
    dx = raw[0].points[top, 0] - want[top, 0]
    assert 0.15 < np.abs(dx).max() < 0.3
    # Options: one laser, first return, no cameras, clipped intensity.
    over = ["source.config.lasers=[FRONT]", "source.config.returns=[1]", "source.config.cameras=[]"]
    over += ["source.config.intensity=clip", "source.config.extra_features=[]"]
    _, small = convert("waymo", tmp_path, tmp_path / "e", "validation", over)
    front = (cache[0].points[:, 6] == 2) & (cache[0].points[:, 5] == 0)
    np.testing.assert_allclose(small[0].points[:, :3], cache[0].points[front, :3])
    assert small[0].cameras == [] and small.point_features == ("x", "y", "z", "intensity")


def test_memory_is_bounded_by_the_buffer(tmp_path):
    frames = synth_frames(8, [], seed=1)
    write_waymo_segment(tmp_path / "training", "long", frames, SMALL)
    cols = ["key.laser_name"] + [ri_values("lidar", r) for r in (1, 2)]
    f = ComponentFile(tmp_path / "training/lidar/long.parquet", cols, KEY_TS)
    per_frame = 5 * f.row_bytes
    pixels = 64 * 1024 + 4 * 50 * 150
    assert per_frame == pytest.approx(pixels * 4 * 4 * 2, rel=0.01)  # 4 channels, 2 returns
    groups = plan_groups(np.unique(f.keys()), [f], 2.5 * per_frame)
    assert [len(g) for g in groups] == [2] * 4
    assert GroupedReader(f, groups, 1e6, tmp_path).spill is not None  # unsorted: staged once
    spill = tmp_path / "spill"
    spill.mkdir()
    budget = [
        f"source.config.buffer_mb={2.5 * per_frame / 1e6}",
        f"source.config.spill_dir={spill}",
    ]

    def peak(cache_dir, buffer):
        pool = pa.proxy_memory_pool(pa.default_memory_pool())
        _POOLS.append(pool)  # buffers made here may outlive the test: keep their pool alive
        previous = pa.default_memory_pool()
        pa.set_memory_pool(pool)
        try:
            over = ["source.config.cameras=[]", *buffer]
            summary, cache = convert("waymo", tmp_path, tmp_path / cache_dir, "training", over)
        finally:
            pa.set_memory_pool(previous)
        assert summary.frames == 8
        return pool.max_memory(), cache

    small, cache = peak("c", budget)
    whole, once = peak("d", ["source.config.buffer_mb=1000"])
    assert list(spill.iterdir()) == []  # the staging files are gone
    # Whole-file reading holds every frame's range images; grouped reading two frames' worth
    # plus the parquet reader's fixed per-column buffers.
    assert whole > 8 * per_frame and small < 0.45 * whole, (small, whole)
    # The grouping changes nothing in the result.
    a = {u: s["sha256"] for u, s in Manifest.read(cache.path).shards.items()}
    assert a == {u: s["sha256"] for u, s in Manifest.read(once.path).shards.items()}


def test_faults(tmp_path, scene):
    split = tmp_path / "training"
    write_waymo_segment(split, "seg-ok", scene[:1], SMALL)
    write_waymo_segment(split, "seg-bad", scene[1:2], SMALL)
    lidar = split / "lidar/seg-bad.parquet"
    lidar.write_bytes(lidar.read_bytes()[:-100])  # a partial download
    with pytest.raises(DataError, match=r"lidar/seg-bad\.parquet: corrupt parquet file"):
        convert("waymo", tmp_path, tmp_path / "c", "training")
    summary, cache = convert("waymo", tmp_path, tmp_path / "c", "training", on_error="skip")
    assert [f.segment for f in cache] == ["seg-ok"]
    assert summary.skipped[0][0] == str(lidar)
    write_waymo_segment(split, "seg-bad", scene[1:2], SMALL)
    (split / "lidar_calibration/seg-bad.parquet").unlink()
    with pytest.raises(DataError, match=r"lidar_calibration/seg-bad\.parquet: missing file"):
        convert("waymo", tmp_path, tmp_path / "d", "training", segments=["seg-bad"])
    write_waymo_segment(split, "seg-bad", scene[1:2], SMALL)
    (split / "lidar_box/seg-bad.parquet").unlink()
    with pytest.raises(DataError, match=r"lidar_box/seg-bad\.parquet: missing file"):
        convert("waymo", tmp_path, tmp_path / "d", "training", segments=["seg-bad"])
    (split / "camera_image/seg-bad.parquet").unlink()
    with pytest.raises(
        DataError, match=r"camera_image/seg-bad\.parquet: missing file \(set source"
    ):
        over = ["source.config.unlabelled_splits=[training]"]
        convert("waymo", tmp_path, tmp_path / "f", "training", over, segments=["seg-bad"])
    # A range image with NaN / inf ranges: those points are dropped and counted.
    write_waymo_segment(split, "seg-nan", scene[:1], SMALL)
    t = pq.read_table(split / "lidar/seg-nan.parquet")
    col = "[LiDARComponent].range_image_return1.values"
    v = t.column(col).combine_chunks()
    values = v.values.to_numpy().copy()
    first = v.offsets.to_numpy()[0]
    values[first : first + 4 * 20 : 4] = np.nan  # 20 pixels of the first row's image
    values[first + 4 * 40] = np.inf
    fixed = pa.ListArray.from_arrays(v.offsets, pa.array(values))
    pq.write_table(
        t.set_column(t.schema.get_field_index(col), col, fixed), split / "lidar/seg-nan.parquet"
    )
    summary, _ = convert("waymo", tmp_path, tmp_path / "e", "training", segments=["seg-nan"])
    assert summary.nonfinite_points == 21
