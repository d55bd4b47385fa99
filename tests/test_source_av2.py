"""`source: av2`: the real sample log, a synthetic round trip, camera sync, faults."""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow.feather as feather
import pytest
from test_source_common import convert, copy_tree, corners, fixture, project

from aydiv_cli.cache import Manifest
from aydiv_cli.errors import DataError
from aydiv_cli.sources.av2_format import quat_to_matrix
from aydiv_cli.sources.common import count_points
from aydiv_cli.testing import write_av2_log
from aydiv_cli.testing.av2 import SYNTH_TO_AV2
from aydiv_cli.testing.scenes import av2_cameras, synth_frames

LOG = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
SWEEP = 315966265259836000


@pytest.fixture(scope="module")
def scene():
    return synth_frames(3, av2_cameras(), seed=5)


def write_scene(root, frames, split="val", log="log-a", **kw):
    return write_av2_log(root / split, log, frames, **kw)


def test_real_log_points_boxes_and_num_interior_pts(tmp_path):
    root = fixture("av2", "sensor")
    summary, cache = convert("av2", root, tmp_path, "val")
    assert cache.point_features == ("x", "y", "z", "intensity", "laser_number", "offset_ns")
    assert cache.frame_ids == [f"{LOG}/315966265259836", f"{LOG}/315966265360032"]
    for frame in cache:
        ts_ns = frame.timestamp_us * 1000
        sweep = feather.read_table(root / "val" / LOG / "sensors/lidar" / f"{ts_ns}.feather")
        assert len(frame.points) == sweep.num_rows  # 99229 and 99466
        for k, c in enumerate("xyz"):  # float16 cast exactly, nothing invented
            np.testing.assert_array_equal(
                frame.points[:, k], sweep[c].to_numpy().astype(np.float32)
            )
        np.testing.assert_allclose(
            frame.points[:, 3] * 255, sweep["intensity"].to_numpy(), atol=1e-4
        )
        assert frame.cameras == []  # the sample log ships no JPEG
    first = cache.frame(f"{LOG}/315966265259836")
    assert len(first.points) == 99229 and len(first.boxes) == 81
    recount = count_points(first.points, first.boxes.params)
    np.testing.assert_array_equal(recount, first.boxes.num_points)  # all 81 boxes
    assert first.boxes.num_points.sum() > 1000
    # Categories are kept; the 26 evaluated ones are labelled with their own name.
    assert set(first.boxes.category) >= {"REGULAR_VEHICLE", "PEDESTRIAN", "BOLLARD"}
    lab = first.boxes.label
    assert all(lb in (c, None) for lb, c in zip(lab, first.boxes.category, strict=True))
    # The pose is city_SE3_egovehicle at the sweep time.
    poses = feather.read_table(root / "val" / LOG / "city_SE3_egovehicle.feather").to_pandas()
    row = poses[poses.timestamp_ns == SWEEP].iloc[0]
    np.testing.assert_allclose(first.T_world_from_ego[:3, 3], [row.tx_m, row.ty_m, row.tz_m])


def test_real_log_matches_a_camera_jpeg_near_the_sweep(tmp_path):
    log = copy_tree(fixture("av2", "sensor", "val", LOG), tmp_path / "av2" / "val" / LOG)
    intr = feather.read_table(log / "calibration/intrinsics.feather").to_pandas()
    cam = intr[intr.sensor_name == "ring_front_center"].iloc[0]
    w, h = int(cam.width_px), int(cam.height_px)
    assert (w, h) == (1550, 2048)
    img = np.full((h, w, 3), 90, np.uint8)
    cv2.circle(img, (w // 2, h // 2), 200, (0, 200, 255), -1)
    jpg = cv2.imencode(".jpg", img)[1].tobytes()
    folder = log / "sensors/cameras/ring_front_center"
    folder.mkdir(parents=True)
    (folder / f"{SWEEP + 12_000_000}.jpg").write_bytes(jpg)  # 12 ms after the sweep: matched
    (folder / f"{SWEEP - 38_000_000}.jpg").write_bytes(b"not chosen: farther away")
    _, cache = convert("av2", tmp_path / "av2", tmp_path / "c", "val")
    frame = cache.frame(f"{LOG}/315966265259836")
    (c,) = frame.cameras
    assert c.name == "ring_front_center" and c.image == jpg and (c.width, c.height) == (w, h)
    np.testing.assert_allclose(
        c.K, [[cam.fx_px, 0, cam.cx_px], [0, cam.fy_px, cam.cy_px], [0, 0, 1]]
    )
    assert (c.dist == 0).all()  # images are undistorted although k1..k3 are not zero
    assert cam.k1 < -0.2
    # Camera +z looks along ego +x, +x is ego -y, +y is ego -z (fact on the fixture).
    R_ego_from_cam = np.linalg.inv(c.T_cam_from_ego)[:3, :3]
    x_cam, y_cam, z_cam = R_ego_from_cam.T.round(1) + 0.0  # columns: camera axes in ego
    assert z_cam.tolist() == [1, 0, 0] and x_cam.tolist() == [0, -1, 0]
    assert y_cam.tolist() == [0, 0, -1]
    assert cache.frame(f"{LOG}/315966265360032").cameras == []  # 88 ms away: no match


def test_round_trip_synthetic_log(tmp_path, scene):
    log = write_scene(tmp_path, scene)
    _, cache = convert("av2", tmp_path, tmp_path / "c", "val")
    assert Manifest.read(cache.path).units == ["log-a"] and len(cache) == 3
    anns = feather.read_table(log / "annotations.feather").to_pandas()
    for k, (frame, src) in enumerate(zip(cache, scene, strict=True)):
        assert frame.timestamp_us == (315_966_265_259_836_000 + k * 100_000_000) // 1000
        # Points within float16 quantisation; intensity within uint8's.
        np.testing.assert_allclose(frame.points[:, :3], src.points[:, :3], rtol=2**-11, atol=1e-7)
        np.testing.assert_allclose(frame.points[:, 3], src.points[:, 3], atol=0.5 / 255 + 1e-6)
        assert frame.points[:, 4].max() == 63 and frame.points[:, 5].min() >= 2.6e6
        keep = np.isin(src.boxes.category.astype(str), list(SYNTH_TO_AV2))
        want = src.boxes.select(keep)
        np.testing.assert_allclose(frame.boxes.params, want.params, atol=1e-9)
        assert list(frame.boxes.category) == [SYNTH_TO_AV2[c] for c in want.category]
        assert list(frame.boxes.track_id) == list(want.track_id)
        n_file = anns[anns.timestamp_ns == frame.timestamp_us * 1000].num_interior_pts.to_numpy()
        np.testing.assert_array_equal(frame.boxes.num_points, n_file)
        np.testing.assert_array_equal(count_points(frame.points, frame.boxes.params), n_file)
        np.testing.assert_allclose(frame.T_world_from_ego, src.T_world_from_ego, atol=1e-9)
        assert [c.name for c in frame.cameras] == [c.name for c in src.cameras]  # all 7
        pts = corners(want.params).reshape(-1, 3)
        for cam, ref in zip(frame.cameras, src.cameras, strict=True):
            assert cam.image == ref.image and (cam.width, cam.height) == (ref.width, ref.height)
            np.testing.assert_allclose(cam.K, ref.K)
            np.testing.assert_allclose(project(pts, cam), project(pts, ref), atol=1e-6)


def test_camera_motion_compensation_and_options(tmp_path, scene):
    log = write_scene(tmp_path, scene[:1])
    table = feather.read_table(log / "city_SE3_egovehicle.feather").to_pandas()
    t_cam = 315_966_265_259_836_000 + 8_000_000
    table.loc[table.timestamp_ns == t_cam, "tx_m"] += 0.4  # the ego moved 0.4 m by then
    feather.write_feather(table, log / "city_SE3_egovehicle.feather")
    _, cache = convert("av2", tmp_path, tmp_path / "c", "val")
    frame, src = cache[0], scene[0]
    P = quat_to_matrix(table[["qw", "qx", "qy", "qz"]].to_numpy())
    row = table.timestamp_ns == t_cam
    T_city_cam = np.eye(4)
    T_city_cam[:3, :3] = P[row.to_numpy()][0]
    T_city_cam[:3, 3] = table.loc[row, ["tx_m", "ty_m", "tz_m"]].to_numpy()[0]
    want = src.cameras[0].T_cam_from_ego @ np.linalg.inv(T_city_cam) @ src.T_world_from_ego
    np.testing.assert_allclose(frame.cameras[0].T_cam_from_ego, want, atol=1e-9)
    # Static extrinsics when compensation is off; fewer cameras and features by config.
    over = [
        "source.config.motion_compensate_cameras=false",
        "source.config.cameras=[ring_front_left]",
        "source.config.extra_features=[]",
    ]
    _, plain = convert("av2", tmp_path, tmp_path / "d", "val", over)
    (cam,) = plain[0].cameras
    assert cam.name == "ring_front_left" and plain.point_features == ("x", "y", "z", "intensity")
    np.testing.assert_allclose(cam.T_cam_from_ego, src.cameras[1].T_cam_from_ego, atol=1e-9)


def test_test_split_has_no_boxes_and_logs_are_units(tmp_path, scene):
    write_scene(tmp_path, scene[:1], split="test", log="log-t", annotations=False)
    write_scene(tmp_path, scene[1:], split="test", log="log-u", annotations=False)
    s1, cache = convert("av2", tmp_path, tmp_path / "c", "test", segments=["log-u"])
    assert [f.segment for f in cache] == ["log-u", "log-u"]  # one log, addressed by its id
    s2, cache = convert("av2", tmp_path, tmp_path / "c", "test")
    assert s2.units_done == 1 and s2.units_already_complete == 1
    assert sorted(f.segment for f in cache) == ["log-t", "log-u", "log-u"]
    assert all(len(f.boxes) == 0 for f in cache)
    _, again = convert("av2", tmp_path, tmp_path / "d", "test")
    same = Manifest.read(again.path).shards
    assert {u: s["sha256"] for u, s in Manifest.read(cache.path).shards.items()} == {
        u: s["sha256"] for u, s in same.items()
    }


def test_faults(tmp_path, scene):
    good = write_scene(tmp_path, scene[:1], log="log-a")
    bad = write_scene(tmp_path, scene[1:], log="log-b")
    (bad / "calibration/intrinsics.feather").unlink()
    with pytest.raises(DataError, match=r"log-b/calibration/intrinsics\.feather: missing file"):
        convert("av2", tmp_path, tmp_path / "c", "val")
    summary, cache = convert("av2", tmp_path, tmp_path / "c", "val", on_error="skip")
    assert [f.segment for f in cache] == ["log-a"]
    assert summary.skipped == [(str(bad / "calibration/intrinsics.feather"), "missing file")]
    # A log without annotations in a labelled split; a corrupt sweep; NaN points.
    (good / "annotations.feather").unlink()
    with pytest.raises(DataError, match="annotations.feather: missing file: every log of labelled"):
        convert("av2", tmp_path, tmp_path / "d", "val", segments=["log-a"])
    bad2 = write_scene(tmp_path, scene[:2], log="log-c")
    sweeps = sorted((bad2 / "sensors/lidar").iterdir())
    sweeps[0].write_bytes(sweeps[0].read_bytes()[:100])
    with pytest.raises(DataError, match=rf"{sweeps[0].name}: corrupt feather file"):
        convert("av2", tmp_path, tmp_path / "e", "val", segments=["log-c"])
    table = feather.read_table(sweeps[1]).to_pandas()
    table.loc[:2, "x"] = np.nan
    feather.write_feather(table, sweeps[1])
    summary, cache = convert(
        "av2", tmp_path, tmp_path / "e", "val", segments=["log-c"], on_error="skip"
    )
    assert summary.frames == 1 and summary.nonfinite_points == 3
    assert len(cache[0].points) == len(table) - 3
    # A JPEG whose size disagrees with intrinsics.feather.
    jpg = bad2 / "sensors/cameras/ring_side_left" / f"{int(sweeps[1].stem) + 8_000_000}.jpg"
    jpg.write_bytes(cv2.imencode(".jpg", np.zeros((10, 20, 3), np.uint8))[1].tobytes())
    summary, cache = convert(
        "av2",
        tmp_path,
        tmp_path / "f",
        "val",
        ["source.config.cameras=[ring_side_left]"],
        on_error="skip",
        segments=["log-c"],
    )
    assert summary.frames == 0 and len(summary.skipped) == 2
    assert summary.skipped[1] == (str(jpg), "image is 20x10, intrinsics say 200x150")
