"""`aydiv eval`: every input mode, JSON keys, --fail-under, plots, bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import REFERENCE
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache
from aydiv_cli.cli import app
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.evaluate import gt_from_cache
from aydiv_cli.predictions import BoxTable, write_predictions
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir


@pytest.fixture(scope="session")
def synth(tmp_path_factory):
    """A synth-tiny val cache and perfect predictions for its GT with points."""
    root = tmp_path_factory.mktemp("eval")
    cache_dir = root / "cache"
    convert_split(loader.load("synth-tiny"), cache_dir, "val", Output(json_mode=True))
    gt = gt_from_cache(FrameCache(cache_dir / "synth-tiny" / "val"))
    keep = np.array([lb is not None for lb in gt.label]) & (gt.num_points > 0)
    pred = BoxTable(
        gt.frame_id[keep], gt.label[keep], gt.params[keep], score=np.full(keep.sum(), 0.9)
    )
    path = root / "perfect.parquet"
    write_predictions(path, pred, {"preset": "synth-tiny"})
    return {"root": root, "cache": cache_dir, "pred": path, "table": pred, "gt": gt}


def invoke(*args):
    return CliRunner().invoke(app, ["eval", *map(str, args)])


def one_error_line(result, code):
    """The one error message (rich may soft-wrap it at 160 columns off a terminal)."""
    assert result.exit_code == code, (result.stdout, result.stderr)
    text = result.stderr.strip()
    assert text.startswith("aydiv: error:") and text.count("aydiv: error:") == 1, text
    assert "Traceback" not in result.stderr + result.stdout
    return " ".join(ln.strip() for ln in text.splitlines())


def test_preset_mode_json_has_the_official_keys(synth):
    r = invoke(
        "--pred", synth["pred"], "--preset", "synth-tiny", "--cache-dir", synth["cache"], "--json"
    )
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    m = doc["metrics"]
    assert len(m) == 32 and set(m["RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_1"]) == {"AP", "APH"}
    for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST"):
        assert m[f"OBJECT_TYPE_TYPE_{t}_LEVEL_2"]["AP"] == pytest.approx(1.0)
        assert m[f"OBJECT_TYPE_TYPE_{t}_LEVEL_2"]["APH"] == pytest.approx(1.0)
    assert doc["headline"] == {"name": "mAPH_L2", "value": pytest.approx(1.0)}
    assert doc["metric"] == "waymo" and doc["inputs"]["preset"] == "synth-tiny"
    assert doc["inputs"]["split"] == "val" and doc["inputs"]["predictions_metadata"] == {
        "preset": "synth-tiny"
    }
    assert doc["details"]["per_cutoff"]["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["fp"][0] == 0
    assert "ALL (L2) mAPH" in r.stderr  # the table goes to stderr under --json


def test_human_output_table_and_plots_and_out(synth, tmp_path):
    out = tmp_path / "m.json"
    r = invoke(
        "--pred",
        synth["pred"],
        "-p",
        "synth-tiny",
        "--cache-dir",
        synth["cache"],
        "--plots",
        tmp_path / "viz",
        "--out",
        out,
    )
    assert r.exit_code == 0, r.stderr
    assert "ALL (L2) mAPH" in r.stdout and "[30, 50)" in r.stdout
    pngs = sorted(p.name for p in (tmp_path / "viz").glob("*.png"))
    assert pngs == ["pr_waymo_CYCLIST.png", "pr_waymo_PEDESTRIAN.png", "pr_waymo_VEHICLE.png"]
    img = cv2.imread(str(tmp_path / "viz" / pngs[0]))
    assert img.shape == (540, 720, 3) and (img < 250).any()
    assert json.loads(out.read_text())["headline"]["name"] == "mAPH_L2"


def test_fail_under(synth):
    base = ["--pred", synth["pred"], "--preset", "synth-tiny", "--cache-dir", synth["cache"]]
    ok = invoke(
        *base,
        "--fail-under",
        "mAPH_L2=0.99",
        "--fail-under",
        "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2/APH=0.5",
    )
    assert ok.exit_code == 0, ok.stderr
    r = invoke(
        *base,
        "--json",
        "--fail-under",
        "mAPH_L2=1.5",
        "--fail-under",
        "RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_1/AP=2",
        "--fail-under",
        "mAP_L1=0.1",
    )
    assert r.exit_code == 3
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("aydiv: error:")]
    assert len(lines) == 2
    assert "mAPH_L2 = 1 is below --fail-under 1.5" in lines[0]
    assert "RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_1/AP = 1 is below --fail-under 2" in lines[1]
    assert json.loads(r.stdout)["headline"]["value"] == pytest.approx(1.0)  # output still given
    line = one_error_line(invoke(*base, "--fail-under", "mAPH_L3=0.5"), 2)
    assert "did you mean 'mAPH_L2'?" in line
    one_error_line(invoke(*base, "--fail-under", "mAPH_L2"), 2)


def test_run_mode_writes_metrics_json(synth, tmp_path):
    run = RunDir(tmp_path / "runs" / "tiny")
    run.write_preset(loader.load("synth-tiny"))
    write_predictions(run.predictions("val"), synth["table"], {"preset": "synth-tiny"})
    r = invoke("--run", run.path, "--cache-dir", synth["cache"], "--json")
    assert r.exit_code == 0, r.stderr
    saved = json.loads(run.metrics_file("val").read_text())
    assert saved == json.loads(r.stdout)
    assert saved["headline"]["value"] == pytest.approx(1.0)
    line = one_error_line(invoke("--run", run.path, "--split", "train"), 1)
    assert "train.parquet: no such file" in line
    one_error_line(invoke("--run", run.path, "--preset", "synth-tiny"), 2)


def test_av2_and_kitti_on_a_preset(synth):
    base = ["--pred", synth["pred"], "--preset", "synth-tiny", "--cache-dir", synth["cache"]]
    r = invoke(*base, "--metric", "av2", "--categories", "VEHICLE,PEDESTRIAN,CYCLIST", "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert list(doc["metrics"]) == ["VEHICLE", "PEDESTRIAN", "CYCLIST", "AVERAGE_METRICS"]
    assert doc["metrics"]["AVERAGE_METRICS"] == {
        "AP": pytest.approx(1.0),
        "ATE": 0.0,
        "ASE": 0.0,
        "AOE": 0.0,
        "CDS": pytest.approx(1.0),
    }
    assert doc["headline"]["name"] == "mCDS"
    classes = "eval.metric.config.classes={VEHICLE: Car, PEDESTRIAN: Pedestrian, CYCLIST: Cyclist}"
    r = invoke(*base, "--metric", "kitti", "--set", classes, "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["headline"]["name"] == "Car_3d/moderate_R40"
    # Perfect boxes, all scored 0.9: N valid GT give N thresholds of precision 1, and R40
    # leaves out slot 0, so min(N - 1, 40) / 40. (Most tiny-camera GT are under 25 px:
    # ignored.)
    n_valid = doc["details"]["counts"]["Car_3d/moderate"]["num_valid_gt"]
    assert n_valid >= 3
    assert doc["headline"]["value"] == pytest.approx(min(n_valid - 1, 40) / 40 * 100)
    assert set(doc["metrics"]) == {
        f"{c}_{m}" for c in ("Car", "Pedestrian", "Cyclist") for m in ("3d", "bev")
    }
    one_error_line(invoke(*base, "--categories", "VEHICLE"), 2)  # waymo has no categories


def test_reference_format_mode(tmp_path):
    gt = {
        "frame_id": ["s/1", "s/1", "s/2"],
        "label": ["VEHICLE", "PEDESTRIAN", "VEHICLE"],
        "x": [10.0, 5.0, 40.0],
        "y": [0.0, 2.0, 0.0],
        "z": [0.0, 0.0, 0.0],
        "length": [4.5, 0.8, 4.5],
        "width": [2.0, 0.8, 2.0],
        "height": [1.6, 1.8, 1.6],
        "heading": [0.0, 0.0, 0.0],
        "num_points": [50, 10, 3],
        "difficulty": [0, 0, 0],
    }
    pred = {k: v for k, v in gt.items() if k not in ("num_points", "difficulty")}
    pred["score"] = [0.9, 0.8, 0.7]
    pred["heading"] = [0.0, 3.14159265358979, 0.0]  # the pedestrian is flipped
    pq.write_table(pa.table(gt), tmp_path / "gt.parquet")
    pq.write_table(pa.table(pred), tmp_path / "pred.parquet")
    files = ["--pred", tmp_path / "pred.parquet", "--gt", tmp_path / "gt.parquet"]
    r = invoke(*files, "--metric", "waymo", "--json")
    assert r.exit_code == 0, r.stderr
    m = json.loads(r.stdout)["metrics"]
    assert m["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["APH"] == pytest.approx(1.0)
    assert m["OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"] == {
        "AP": pytest.approx(1.0),
        "APH": pytest.approx(0.0, abs=1e-9),
    }
    assert m["RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_1"]["AP"] == pytest.approx(1.0)
    r = invoke(*files, "--metric", "av2", "--json")
    assert r.exit_code == 0 and "AVERAGE_METRICS" in json.loads(r.stdout)["metrics"]
    r = invoke(
        *files,
        "--metric",
        "waymo",
        "--set",
        "eval.metric.config.iou_thresholds.VEHICLE=0.99",
        "--json",
    )
    assert (
        r.exit_code == 0
        and json.loads(r.stdout)["inputs"]["metric_config"]["iou_thresholds"]["VEHICLE"] == 0.99
    )
    assert "--metric" in one_error_line(invoke(*files), 2)
    assert "unknown metric stage 'coco'" in one_error_line(invoke(*files, "--metric", "coco"), 2)
    one_error_line(invoke(*files, "--metric", "waymo", "--set", "eval.metric.config.bogus=1"), 2)
    one_error_line(invoke("--pred", tmp_path / "pred.parquet"), 2)
    kitti = "eval.metric.config.classes={VEHICLE: Car, PEDESTRIAN: Pedestrian}"
    line = one_error_line(invoke(*files, "--metric", "kitti", "--set", kitti), 2)
    assert "2D boxes" in line
    line = one_error_line(invoke(*files, "--metric", "kitti"), 1)
    assert "unknown label 'VEHICLE' (known: Car, Cyclist, Pedestrian)" in line


@pytest.mark.skipif(not (REFERENCE / "waymo" / "fake").is_dir(), reason="no shared/reference")
def test_reference_case_through_the_cli():
    folder = REFERENCE / "waymo" / "fake"
    r = invoke(
        "--pred",
        folder / "pred.parquet",
        "--gt",
        folder / "gt.parquet",
        "--metric",
        "waymo",
        "--json",
    )
    assert r.exit_code == 0, r.stderr
    expected = json.loads((folder / "expected.json").read_text())["metrics"]
    got = json.loads(r.stdout)["metrics"]
    assert max(abs(got[k][m] - v[m]) for k, v in expected.items() for m in v) < 1e-6


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t: t.drop_columns(["score"]), "missing column 'score'"),
        (lambda t: t.set_column(2, "x", pa.array([np.nan] + [1.0] * (t.num_rows - 1))), "is nan"),
        (lambda t: t.set_column(6, "width", pa.array([-1.0] * t.num_rows)), "negative width"),
        (lambda t: t.set_column(1, "label", pa.array(["TRUCK"] * t.num_rows)), "unknown label"),
        (
            lambda t: t.set_column(0, "frame_id", pa.array(["nowhere/1"] * t.num_rows)),
            "not in the cache",
        ),
    ],
)
def test_bad_input_is_one_line_without_traceback(synth, tmp_path, change, message):
    table = pq.read_table(synth["pred"])
    path = tmp_path / "bad.parquet"
    pq.write_table(change(table), path)
    r = invoke("--pred", path, "--preset", "synth-tiny", "--cache-dir", synth["cache"])
    assert message in one_error_line(r, 1)


def test_help_ends_with_an_example():
    r = CliRunner().invoke(app, ["eval", "--help"])
    assert r.exit_code == 0 and "Example: aydiv eval --pred" in r.stdout
    assert "--fail-under" in r.stdout and "--gt" in r.stdout
