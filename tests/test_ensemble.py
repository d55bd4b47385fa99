"""`aydiv ensemble`: fused prediction files, and one-line usage errors for bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.predictions import BoxTable, read_predictions, write_predictions

META = {"dataset": "synth-tiny", "split": "val", "classes": "VEHICLE,PEDESTRIAN,CYCLIST"}


def write(path, rows, frames=("f0", "f1"), **meta):
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    fid = np.array([frames[i % len(frames)] for i in range(len(a))], dtype=object)
    lab = np.array(["VEHICLE", "PEDESTRIAN"] * len(a), dtype=object)[: len(a)]
    write_predictions(path, BoxTable(fid, lab, a[:, :7], score=a[:, 7]), {**META, **meta})
    return path


ROWS = [[10, 2, 0.8, 4.5, 2, 1.6, 0.3, 0.9], [12, -3, 0.9, 0.8, 0.8, 1.8, 1.0, 0.7],
        [20, 5, 0.8, 4.5, 2, 1.6, -2.0, 0.5], [8, 1, 0.9, 0.8, 0.8, 1.8, 2.0, 0.4]]  # fmt: skip


def invoke(*args):
    return CliRunner().invoke(app, ["ensemble", *map(str, args)])


def test_identical_files_ensemble_to_the_same_boxes(tmp_path):
    a = write(tmp_path / "a.parquet", ROWS)
    b = write(tmp_path / "b.parquet", ROWS)
    out = tmp_path / "ens" / "c.parquet"
    r = invoke("--pred", a, "--pred", b, "--weights", "2,1", "--out", out, "--json")
    assert r.exit_code == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["boxes"] == 4 and doc["weights"] == [2.0, 1.0] and doc["frames"] == 2
    got, meta = read_predictions(out)
    ref, _ = read_predictions(a)
    key = np.lexsort((ref.params[:, 0], ref.frame_id.astype(str)))
    order = np.lexsort((got.params[:, 0], got.frame_id.astype(str)))
    np.testing.assert_allclose(got.params[order], ref.params[key], atol=1e-9)
    np.testing.assert_allclose(got.score[order], ref.score[key], atol=1e-12)
    assert meta["dataset"] == "synth-tiny" and meta["weights"] == "2,1"
    assert meta["ensemble"] == f"{a},{b}"


def test_ensemble_of_shifted_files_fuses_and_nms_keeps_one(tmp_path):
    a = write(tmp_path / "a.parquet", [[10.2, 0, 0.8, 4.5, 2, 1.6, 0, 0.8]])
    b = write(tmp_path / "b.parquet", [[9.8, 0, 0.8, 4.5, 2, 1.6, 0, 0.6]])
    for method, x, score in (("wbf", 10.2 * 4 / 7 + 9.8 * 3 / 7, 0.7), ("nms", 10.2, 0.8)):
        out = tmp_path / f"{method}.parquet"
        r = invoke("--pred", a, "--pred", b, "--merge", method, "--out", out)
        assert r.exit_code == 0, r.stderr
        got, _ = read_predictions(out)
        assert len(got) == 1
        assert got.params[0, 0] == pytest.approx(x) and got.score[0] == pytest.approx(score)


@pytest.mark.parametrize(
    "case, message",
    [
        ("weights", "2 weights for 3 --pred files"),
        ("negative", "every weight must be"),
        ("classes", "classes"),
        ("split", "split 'test' differs"),
        ("frames", "no frame in common"),
        ("one", "at least two --pred"),
        ("merge", "--merge 'mean'"),
        ("format", "--format 'kitti9'"),
    ],
)
def test_bad_inputs_are_one_line_and_exit_2(tmp_path, case, message):
    a = write(tmp_path / "a.parquet", ROWS)
    b = write(tmp_path / "b.parquet", ROWS)
    out = tmp_path / "c.parquet"
    args = ["--pred", a, "--pred", b]
    if case == "weights":
        args += ["--pred", a, "--weights", "2,1"]
    elif case == "negative":
        args += ["--weights", "1,-1"]
    elif case == "classes":
        args[3] = write(tmp_path / "d.parquet", ROWS, classes="VEHICLE")
    elif case == "split":
        args[3] = write(tmp_path / "d.parquet", ROWS, split="test")
    elif case == "frames":
        args[3] = write(tmp_path / "d.parquet", ROWS, frames=("g0",))
    elif case == "one":
        args = args[:2]
    elif case == "merge":
        args += ["--merge", "mean"]
    elif case == "format":
        args += ["--format", "kitti9"]
    r = invoke(*args, "--out", out)
    assert r.exit_code == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in r.stderr
    assert not out.exists()


def test_a_file_that_is_not_predictions_is_one_line_exit_1(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_text("not parquet")
    a = write(tmp_path / "a.parquet", ROWS)
    r = invoke("--pred", a, "--pred", bad, "--out", tmp_path / "c.parquet")
    assert r.exit_code == 1 and str(bad) in r.stderr and not (tmp_path / "c.parquet").exists()


@pytest.mark.parametrize(
    "fmt, message",
    [
        ("av2", "class 'VEHICLE' is not an Argoverse 2"),
        ("kitti", "needs --preset (and --source-dir)"),
    ],
)
def test_submission_formats_refused_before_any_work(tmp_path, fmt, message):
    a = write(tmp_path / "a.parquet", ROWS)
    b = write(tmp_path / "b.parquet", ROWS)
    out = tmp_path / "c.parquet"
    r = invoke("--pred", a, "--pred", b, "--format", fmt, "--out", out)
    assert r.exit_code == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()
