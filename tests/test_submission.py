"""Submission writers: the Waymo Objects protobuf (bytes derived by hand from the .proto
field numbers, round trip, shards), KITTI label_2 results (the ground truth of converted
frames written back reproduces the original label lines), and the class refusals."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import yaml
from test_source_common import convert, fixture
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.metrics.groundtruth import cameras_from_cache, gt_from_cache
from aydiv_cli.predictions import BoxTable
from aydiv_cli.preset import loader
from aydiv_cli.sources.kitti_format import parse_labels
from aydiv_cli.submission import FrameInfo, write_submission
from aydiv_cli.submission.kitti import KITTI_TYPES
from aydiv_cli.submission.waymo import read_waymo
from aydiv_cli.testing import write_kitti_frame
from aydiv_cli.testing.scenes import kitti_cameras, synth_frames


def tag(field: int, wire: int) -> bytes:
    """A one-byte protobuf key: field_number << 3 | wire_type (fields < 16)."""
    return bytes([field << 3 | wire])


def test_waymo_bytes_of_a_hand_made_case(tmp_path):
    # label.proto Label.Box: center_x 1, center_y 2, center_z 3, width 4, length 5,
    # height 6, heading 7 (double: wire type 1). Label: box 1 (LEN: 2), type 3 (varint: 0).
    # metrics.proto Object: object 1 (LEN), score 2 (float: wire type 5), context_name 4
    # (LEN), frame_timestamp_micros 5 (varint). Objects: objects 1 (LEN).
    def d(v):
        return struct.pack("<d", v)

    box = (tag(1, 1) + d(1.0) + tag(2, 1) + d(-2.0) + tag(3, 1) + d(0.5) + tag(4, 1) + d(2.0)
           + tag(5, 1) + d(4.0) + tag(6, 1) + d(1.5) + tag(7, 1) + d(0.25))  # fmt: skip
    assert len(box) == 63
    label = tag(1, 2) + bytes([63]) + box + tag(3, 0) + b"\x01"  # TYPE_VEHICLE = 1
    ts = bytes([1000 & 0x7F | 0x80, 1000 >> 7])  # varint of 1000
    obj = (tag(1, 2) + bytes([len(label)]) + label + tag(2, 5) + struct.pack("<f", 0.5)
           + tag(4, 2) + b"\x03seg" + tag(5, 0) + ts)  # fmt: skip
    expected = tag(1, 2) + bytes([len(obj)]) + obj
    boxes = BoxTable(["f"], ["VEHICLE"], [[1.0, -2.0, 0.5, 4.0, 2.0, 1.5, 0.25]], score=[0.5])
    (path,) = write_submission("waymo", boxes, tmp_path / "val.bin", classes=["VEHICLE"],
                               frames=FrameInfo({"f": ("seg", 1000)}))  # fmt: skip
    assert path.read_bytes() == expected
    assert expected.hex().startswith("0a520a430a3f09")


def test_waymo_round_trip_and_shards(tmp_path):
    from aydiv_cli.submission import waymo

    rng = np.random.default_rng(0)
    n = 10
    classes = ["VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN"]
    fids = np.array([f"f{i % 3}" for i in range(n)], object)
    boxes = BoxTable(fids, rng.choice(classes, n).astype(object), rng.normal(size=(n, 7)) * 5,
                     score=rng.uniform(size=n))  # fmt: skip
    meta = {f"f{i}": (f"segment_{i}", 1_550_000_000_000_000 + i) for i in range(3)}
    paths = waymo.write_waymo(boxes, tmp_path / "val.bin", meta, classes, max_objects_per_file=4)
    assert [p.name for p in paths] == ["val0.bin", "val1.bin", "val2.bin"]
    ctx, ts, back = read_waymo(paths)
    order = np.r_[0:n:3, 1:n:3, 2:n:3]  # object i went to shard i % 3
    np.testing.assert_array_equal(back.params, boxes.params[order])
    np.testing.assert_allclose(back.score, boxes.score[order], rtol=1e-7)  # float32 on disk
    assert back.label.tolist() == boxes.label[order].tolist()
    assert ctx.tolist() == [meta[f][0] for f in fids[order]]
    assert ts.tolist() == [meta[f][1] for f in fids[order]]
    (single,) = waymo.write_waymo(boxes, tmp_path / "one.bin", meta, classes)
    assert single.name == "one.bin" and len(read_waymo([single])[2]) == n


def _kitti_round_trip(root, cache, tmp_path, with_bbox):
    gt = gt_from_cache(cache)
    keep = np.isin(gt.category.astype(str), KITTI_TYPES)
    gt = gt.select(keep)
    boxes = BoxTable(gt.frame_id, gt.category, gt.params, score=np.ones(len(gt)),
                     bbox2d=gt.bbox2d if with_bbox else None)  # fmt: skip
    meta = {f: (f.split("/")[0], 0) for f in cache.frame_ids}
    info = FrameInfo(meta, cameras_from_cache(cache, "image_2"), root / "training" / "calib")
    (folder,) = write_submission("kitti", boxes, tmp_path / "out", classes=list(KITTI_TYPES),
                                 frames=info)  # fmt: skip
    pairs = []
    for index in (f.split("/")[0] for f in meta):
        path = root / "training" / "label_2" / f"{index}.txt"
        original = parse_labels(path.read_text(), path).without_dont_care()
        text = (folder / f"{index}.txt").read_text()
        lines = text.splitlines()
        assert all(len(line.split()) == 16 for line in lines) and len(lines) == len(original)
        pairs.append((original, parse_labels(text, folder / f"{index}.txt"), lines))
    return pairs


def test_kitti_labels_of_converted_fixture_frames_round_trip(tmp_path):
    root = fixture("kitti")
    _, cache = convert("kitti", root, tmp_path / "c", "training")
    pairs = _kitti_round_trip(root, cache, tmp_path, with_bbox=True)
    assert sum(len(o) for o, _, _ in pairs) == 4
    for original, back, lines in pairs:
        assert back.type.tolist() == original.type.tolist()
        for name in ("bbox", "hwl", "location", "rotation_y"):
            np.testing.assert_allclose(getattr(back, name), getattr(original, name), atol=0.0051)
        # alpha is recomputed from the 2-decimal location and rotation_y, so it may differ
        # by one unit in the last printed digit (-0.2051 -> -0.21 where KITTI has -0.20)
        np.testing.assert_allclose(back.alpha, original.alpha, atol=0.0101)
        assert (back.truncated == -1).all() and (back.occluded == -1).all()
        assert all(line.endswith(" 1.0000") for line in lines)


def test_kitti_projected_boxes_match_a_synthetic_scene(tmp_path):
    root = tmp_path / "kitti"
    for i, f in enumerate(synth_frames(2, kitti_cameras(), seed=2)):
        write_kitti_frame(root, "training", f"{i:06d}", f)
    _, cache = convert("kitti", root, tmp_path / "c", "training")
    pairs = _kitti_round_trip(root, cache, tmp_path, with_bbox=False)
    assert sum(len(o) for o, _, _ in pairs) >= 3
    for original, back, _ in pairs:  # the writer's 2D boxes are projections, clipped
        np.testing.assert_allclose(back.bbox, original.bbox, atol=0.0051)
        np.testing.assert_allclose(back.location, original.location, atol=0.0051)


def _run_dir(tmp_path, preset):
    run = tmp_path / f"run-{preset}"
    run.mkdir()
    (run / "preset.yaml").write_text(yaml.safe_dump(loader.load(preset).resolved))
    return run


@pytest.mark.parametrize(
    "preset, fmt, extra, message",
    [
        ("kitti", "av2", [], "class 'Car' is not an Argoverse 2 evaluation category"),
        ("av2", "waymo", [], "class 'REGULAR_VEHICLE' is not a Waymo object type"),
        ("waymo", "kitti", [], "class 'VEHICLE' is not a KITTI object type"),
        ("kitti", "kitti", [], "--format kitti needs --source-dir"),
        (
            "kitti",
            "nuscenes",
            [],
            "--format 'nuscenes': expected one of parquet, waymo, av2, kitti",
        ),
    ],
)
def test_refusals_exit_2_in_one_line(tmp_path, preset, fmt, extra, message):
    run = _run_dir(tmp_path, preset)
    r = CliRunner().invoke(app, ["infer", "--run", str(run), "--format", fmt, *extra,
                                 "--cache-dir", str(tmp_path / "c")])  # fmt: skip
    assert r.exit_code == 2, (r.stdout, r.stderr)
    err = r.stderr.strip()
    assert err.count("\n") == 0 and message in err, err
    assert sorted(p.name for p in run.iterdir()) == ["preset.yaml"]  # nothing written
