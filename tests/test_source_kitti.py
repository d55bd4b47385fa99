"""`source: kitti`: the real sample frames, a synthetic round trip, splits, faults."""

from __future__ import annotations

import numpy as np
import pytest
from test_source_common import convert, corners, fixture, project

from aydiv_cli.cache import Manifest
from aydiv_cli.errors import DataError
from aydiv_cli.sources.kitti_format import parse_calib
from aydiv_cli.testing import write_kitti_frame
from aydiv_cli.testing.scenes import kitti_cameras, synth_frames


@pytest.fixture(scope="module")
def scene():
    return synth_frames(3, kitti_cameras(), seed=3)


def write_scene(root, frames, folder="training"):
    return [write_kitti_frame(root, folder, f"{i:06d}", f) for i, f in enumerate(frames)]


def test_real_kitti_frames(tmp_path):
    root = fixture("kitti")
    summary, cache = convert("kitti", root, tmp_path, "training")
    assert summary.frames == 2 and cache.frame_ids == ["000000/0", "000001/0"]
    for index, frame in zip(("000000", "000001"), cache, strict=True):
        velo = root / "training" / "velodyne" / f"{index}.bin"
        assert len(frame.points) == velo.stat().st_size // 16
        np.testing.assert_array_equal(frame.points, np.fromfile(velo, "<f4").reshape(-1, 4))
        lines = (root / "training" / "label_2" / f"{index}.txt").read_text().splitlines()
        kept = [ln.split() for ln in lines if ln.strip() and not ln.startswith("DontCare")]
        assert list(frame.boxes.category) == [k[0] for k in kept]
        (cam,) = frame.cameras
        png = (root / "training" / "image_2" / f"{index}.png").read_bytes()
        assert cam.image == png and cam.format == "png"
        calib_text = (root / "training" / "calib" / f"{index}.txt").read_text()
        assert calib_text.endswith("\n\n")  # the blank last line real files have
        P2 = parse_calib(calib_text, "calib").P[2]
        np.testing.assert_allclose(cam.K, P2[:, :3])
        # Every labelled box holds LiDAR points; each 3D centre projects inside its 2D box.
        b = frame.boxes
        assert (b.num_points > 0).all()
        uv = project(b.params[:, :3], cam)
        assert ((uv >= b.bbox2d[:, :2]) & (uv <= b.bbox2d[:, 2:])).all()
    first, second = cache[0], cache[1]
    assert first.boxes.num_points.tolist() == [377]  # the pedestrian of 000000
    assert (first.cameras[0].width, first.cameras[0].height) == (1224, 370)
    assert (second.cameras[0].width, second.cameras[0].height) == (1242, 375)
    assert list(second.boxes.label) == [None, "Car", "Cyclist"]  # Truck kept, unlabelled
    # Truck 32.9 px tall, visible -> moderate; Car 21.6 px -> none; Cyclist occlusion 3 -> none.
    assert second.boxes.difficulty.tolist() == [1, 3, 3]
    assert first.boxes.difficulty.tolist() == [0]
    # K, T from P2 (with its translation column), R0_rect and Tr_velo_to_cam project velodyne
    # points exactly where KITTI's own y = P2 R0 Tr x does.
    calib = parse_calib((root / "training/calib/000000.txt").read_text(), "calib")
    t = np.linalg.solve(calib.P[2][:, :3], calib.P[2][:, 3])
    np.testing.assert_allclose(t, [0.0605, -0.0018, 0.0050], atol=1e-4)
    pts = first.points[first.points[:, 0] > 5, :3].astype(np.float64)
    y = np.c_[pts, np.ones(len(pts))] @ (calib.P[2] @ calib.T_ref_from_velo).T
    np.testing.assert_allclose(project(pts, first.cameras[0]), y[:, :2] / y[:, 2:], atol=1e-6)


def test_round_trip_synthetic_scene(tmp_path, scene):
    written = write_scene(tmp_path / "kitti", scene)
    sets = tmp_path / "kitti" / "ImageSets"
    sets.mkdir()
    (sets / "train.txt").write_text("000000\n000002\n")
    (sets / "val.txt").write_text("000001\n")
    over = ["source.config.frames_per_unit=2"]
    summary, cache = convert("kitti", tmp_path / "kitti", tmp_path / "c", "training", over)
    assert Manifest.read(cache.path).units == ["000000-000001", "000002-000002"]
    assert len(cache) == 3
    for frame, src, mask in zip(cache, scene, written, strict=True):
        np.testing.assert_array_equal(frame.points, src.points)
        b, want = frame.boxes, src.boxes.select(mask)
        assert len(b) == mask.sum() >= 3
        np.testing.assert_allclose(b.params, want.params, atol=1e-4)
        kitti_type = {"car": "Car", "van": "Van", "truck": "Truck"}
        kitti_type |= {"pedestrian": "Pedestrian", "cyclist": "Cyclist"}
        assert list(b.category) == [kitti_type.get(c, "Misc") for c in want.category]
        assert set(b.label) <= {"Car", "Pedestrian", "Cyclist", None}
        assert (b.category[b.label == None] != "Car").all()  # noqa: E711
        np.testing.assert_array_equal(b.num_points, want.num_points)
        assert (b.truncation >= 0).all() and (b.occlusion == 0).all()
        (cam,) = frame.cameras
        ref = src.cameras[0]
        np.testing.assert_allclose(cam.K, ref.K, atol=1e-9)
        np.testing.assert_allclose(cam.T_cam_from_ego, ref.T_cam_from_ego, atol=1e-9)
        c = corners(want.params).reshape(-1, 3)
        np.testing.assert_allclose(project(c, cam), project(c, ref), atol=1e-6)
        assert cam.decode().shape == (ref.height, ref.width, 3)
    # ImageSets splits: train / val read from training/.
    summary, train = convert("kitti", tmp_path / "kitti", tmp_path / "c", "train")
    assert train.frame_ids == ["000000/0", "000002/0"]
    _, val = convert("kitti", tmp_path / "kitti", tmp_path / "c", "val")
    assert val.frame_ids == ["000001/0"]
    np.testing.assert_array_equal(val[0].points, scene[1].points)


def test_testing_folder_is_unlabelled_and_splits(tmp_path, scene):
    for i, f in enumerate(scene[:2]):
        write_kitti_frame(tmp_path, "testing", f"{i:06d}", f, with_labels=False)
    write_kitti_frame(tmp_path, "training", "000000", scene[2])
    (tmp_path / "ImageSets").mkdir()
    (tmp_path / "ImageSets" / "test.txt").write_text("000001\n")
    from aydiv_stages.sources.kitti import KittiSource

    src = KittiSource(source_dir=tmp_path)
    assert src.splits() == ["training", "testing", "test"]
    (frame,) = list(src.frames("test", "000001-000001"))
    assert len(frame.boxes) == 0 and len(frame.points) == len(scene[1].points)
    # Deterministic and addressable by unit: a unit converted twice gives the same bytes.
    a, _ = convert("kitti", tmp_path, tmp_path / "a", "testing")
    b, _ = convert("kitti", tmp_path, tmp_path / "b", "testing", segments=["000000-000001"])
    ha = {u: s["sha256"] for u, s in Manifest.read(tmp_path / "a/kitti/testing").shards.items()}
    hb = {u: s["sha256"] for u, s in Manifest.read(tmp_path / "b/kitti/testing").shards.items()}
    assert ha == hb and len(ha) == 1


def test_faults_one_line_naming_the_file(tmp_path, scene):
    root = tmp_path / "kitti"
    write_scene(root, scene)
    velo = root / "training/velodyne/000001.bin"
    velo.write_bytes(velo.read_bytes()[:-6])  # truncated mid-point
    (root / "training/calib/000002.txt").unlink()
    with pytest.raises(DataError, match=r"000001\.bin: truncated: \d+ bytes is not a multiple"):
        convert("kitti", root, tmp_path / "c", "training")
    assert list((tmp_path / "c/kitti/training").glob("frames-*")) == []
    m = Manifest.read(tmp_path / "c/kitti/training")
    assert not m.complete and m.shards == {}  # nothing half-written is recorded
    summary, cache = convert("kitti", root, tmp_path / "c", "training", on_error="skip")
    assert cache.frame_ids == ["000000/0"]
    skipped = {f.split("/")[-1]: r for f, r in summary.skipped}
    assert skipped.keys() == {"000001.bin", "000002.txt"}
    assert skipped["000002.txt"] == "missing file"
    # NaN points are dropped and counted by the driver.
    pts = np.fromfile(root / "training/velodyne/000000.bin", "<f4").reshape(-1, 4)
    pts[:5, 1] = np.nan
    pts[5, 2] = np.inf
    pts.tofile(root / "training/velodyne/000000.bin")
    summary, cache = convert("kitti", root, tmp_path / "d", "training", on_error="skip")
    assert summary.nonfinite_points == 6 and len(cache[0].points) == len(pts) - 6


def test_cli_error_is_one_line(cli, tmp_path, scene):
    write_scene(tmp_path, scene[:1])
    (tmp_path / "training/label_2/000000.txt").write_text("Car 0.0 0 1.0 1 2 3\n")
    args = ["convert", "--preset", "kitti", "--source-dir", tmp_path, "--cache-dir", tmp_path / "c"]
    r = cli(*args, "--split", "training")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert "label_2/000000.txt: line 1: expected 15 fields, got 7" in line
    summary, cache = convert("kitti", tmp_path, tmp_path / "c", "training", on_error="skip")
    assert summary.frames == 0 and summary.complete and len(cache) == 0
    assert summary.skipped[0][0].endswith("label_2/000000.txt")
