"""Predictions / reference-GT files and ground truth from a cache: formats and validation."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from aydiv_cli.cache import FrameCache
from aydiv_cli.convert import convert_split
from aydiv_cli.errors import DataError
from aydiv_cli.evaluate import check_frames, gt_from_cache
from aydiv_cli.metrics.groundtruth import cameras_from_cache
from aydiv_cli.predictions import BoxTable, read_predictions, read_reference_gt, write_predictions


def sample(n=3) -> BoxTable:
    rng = np.random.default_rng(0)
    params = np.c_[rng.uniform(-20, 20, (n, 3)), rng.uniform(1, 4, (n, 3)), rng.uniform(-3, 3, n)]
    return BoxTable(
        np.array([f"seg/{i}" for i in range(n)], object),
        np.array(["VEHICLE"] * n, object),
        params,
        score=rng.uniform(0, 1, n),
    )


def columns(**over):
    cols = {
        "frame_id": ["a/1", "a/2"],
        "label": ["VEHICLE", "PEDESTRIAN"],
        "x": [1.0, 2.0],
        "y": [0.0, 1.0],
        "z": [0.5, 0.5],
        "length": [4.0, 0.8],
        "width": [2.0, 0.8],
        "height": [1.5, 1.8],
        "heading": [0.1, -3.0],
        "score": [0.9, 0.4],
    }
    cols.update(over)
    return {k: v for k, v in cols.items() if v is not None}


def write(tmp_path, name="p.parquet", **over):
    path = tmp_path / name
    pq.write_table(pa.table(columns(**over)), path)
    return path


def test_round_trip_with_metadata(tmp_path):
    table = sample()
    path = tmp_path / "preds.parquet"
    write_predictions(
        path, table, {"preset": "synth-tiny", "preset_hash": "abc", "checkpoint": None}
    )
    got, meta = read_predictions(path, classes=["VEHICLE"])
    assert meta == {"preset": "synth-tiny", "preset_hash": "abc"}
    np.testing.assert_array_equal(got.params, table.params)
    np.testing.assert_array_equal(got.score, table.score)
    assert got.frame_id.tolist() == table.frame_id.tolist()
    schema = pq.read_schema(path)
    assert schema.names == [
        "frame_id",
        "label",
        "x",
        "y",
        "z",
        "length",
        "width",
        "height",
        "yaw",
        "score",
    ]
    assert schema.field("x").type == pa.float64()
    assert not list(tmp_path.glob(".*.tmp"))


def test_heading_is_an_alias_of_yaw(tmp_path):
    got, _ = read_predictions(write(tmp_path))
    assert got.params[:, 6].tolist() == [0.1, -3.0]
    both, _ = read_predictions(write(tmp_path, yaw=[1.0, 2.0]))
    assert both.params[:, 6].tolist() == [1.0, 2.0]


@pytest.mark.parametrize(
    "over, message",
    [
        ({"score": None}, "missing column 'score'"),
        ({"heading": None}, "missing column 'yaw' (or 'heading')"),
        ({"x": [1.0, float("nan")]}, "frame 'a/2': column 'x' is nan"),
        ({"score": [float("inf"), 0.1]}, "frame 'a/1': column 'score' is inf"),
        ({"width": [2.0, -0.8]}, "frame 'a/2': negative width (-0.8)"),
        ({"x": ["1", "2"]}, "column 'x' has type string, expected a number"),
        ({"label": ["VEHICLE", "TRUCK"]}, "frame 'a/2': unknown label 'TRUCK'"),
        ({"label": ["VEHICLE", None]}, "column 'label' is empty in row 1"),
        ({"y": [1.0, None]}, "frame 'a/2': column 'y' is null"),
    ],
)
def test_bad_predictions_are_one_clear_line(tmp_path, over, message):
    path = write(tmp_path, **over)
    with pytest.raises(DataError) as err:
        read_predictions(path, classes=["VEHICLE", "PEDESTRIAN"])
    text = str(err.value)
    assert message in text and str(path) in text and "\n" not in text


def test_not_a_parquet_file(tmp_path):
    bad = tmp_path / "p.parquet"
    bad.write_text("frame_id,label\n")
    with pytest.raises(DataError, match="not a readable Parquet file"):
        read_predictions(bad)
    with pytest.raises(DataError, match="no such file"):
        read_predictions(tmp_path / "missing.parquet")


def test_reference_gt_reader(tmp_path):
    path = tmp_path / "gt.parquet"
    cols = columns(score=None)
    cols.update(num_points=[10, 0], difficulty=pa.array([0, 2], pa.int8()))
    pq.write_table(pa.table(cols), path)
    gt = read_reference_gt(path)
    assert gt.num_points.tolist() == [10, 0] and gt.difficulty.tolist() == [0, 2]
    assert gt.frames is None and gt.score is None
    del cols["num_points"]
    pq.write_table(pa.table(cols), path)
    with pytest.raises(DataError, match="missing column 'num_points'"):
        read_reference_gt(path)


def test_frames_not_in_the_ground_truth():
    gt = BoxTable.empty(predictions=False).with_frames(["a/1", "a/2"])
    pred = sample()
    with pytest.raises(DataError, match=r"3 predicted frame\(s\) are not in gt .*e.g. 'seg/0'"):
        check_frames(gt, pred, "gt", "preds")
    check_frames(BoxTable.empty(predictions=False), pred, "gt", "preds")  # frames unknown: fine


def test_ground_truth_and_cameras_from_a_cache(plugin_dir, tmp_path):
    from aydiv_cli.console import Output
    from aydiv_cli.preset import loader

    loaded = loader.load(str(plugin_dir / "counting.yaml"))
    convert_split(loaded, tmp_path, "val", Output(json_mode=True))
    cache = FrameCache(tmp_path / "counting" / "val")
    gt = gt_from_cache(cache)
    assert len(gt.frames) == 15 and len(gt) == 30  # two boxes per frame
    assert gt.label.tolist()[:2] == ["VEHICLE", None] and gt.category.tolist()[:2] == [
        "car",
        "post",
    ]
    assert gt.num_points.tolist()[:2] == [10, 0] and gt.difficulty.tolist()[:2] == [1, 2]
    assert np.isnan(gt.bbox2d).all() and gt.params.shape == (30, 7)
    assert set(gt.frame_id.tolist()) == set(gt.frames)
    cams = cameras_from_cache(cache)
    assert cams.frame_ids == () and cams.K.shape == (0, 3, 3)  # the plugin has no cameras
