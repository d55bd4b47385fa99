"""`aydiv show`: pictures of a cached frame's ground truth (and of a predictions file), no
model; its usage errors; on the real KITTI / AV2 samples (skipped when absent) and on a
synthetic Waymo v2 segment."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_source_common import fixture
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache
from aydiv_cli.cli import app
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.predictions import BoxTable, write_predictions
from aydiv_cli.preset import loader
from aydiv_cli.viz import GT_COLOUR, UNMAPPED_COLOUR, camera_scale, class_colour, safe_name

BAR_ROWS = 44  # the depth colour bar under a camera picture with LiDAR points


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("show")
    convert_split(loader.load("synth-tiny"), root / "cache", "val", Output(json_mode=True))
    return {"cache": root / "cache", "val": FrameCache(root / "cache" / "synth-tiny" / "val")}


def invoke(*args):
    return CliRunner().invoke(app, ["show", *map(str, args)])


def shown(*args) -> dict:
    r = invoke(*args, "--json")
    assert r.exit_code == 0, (r.stdout, r.stderr)
    return json.loads(r.stdout)


def one_error_line(result, code: int) -> str:
    assert result.exit_code == code, (result.stdout, result.stderr)
    text = result.stderr.strip()
    assert text.startswith("aydiv: error:") and text.count("aydiv: error:") == 1, text
    assert "Traceback" not in result.stderr + result.stdout
    return " ".join(ln.strip() for ln in text.splitlines())


def colour_pixels(img: np.ndarray, colour) -> int:
    return int((img.reshape(-1, 3) == colour).all(1).sum())


def test_synthetic_frame_pictures(synth, tmp_path):
    val, out = synth["val"], tmp_path / "out"
    doc = shown("--preset", "synth-tiny", "--split", "val", "--index", "2", "--cache-dir",
                synth["cache"], "--out", out)  # fmt: skip
    frame = val[2]
    name = safe_name(frame.frame_id)
    assert doc["frame_id"] == frame.frame_id and doc["index"] == 2 and doc["split"] == "val"
    assert doc["ground_truth_boxes"] == len(frame.boxes) > 0 and doc["predicted_boxes"] is None
    assert doc["files"] == [str(out / f"{name}_bev.png"), str(out / f"{name}_front.png")]
    assert sorted(p.name for p in out.iterdir()) == [f"{name}_bev.png", f"{name}_front.png"]
    bev = cv2.imread(doc["files"][0])
    assert bev.shape == (500, 800, 3)  # synth-tiny: 51.2 m x 32 m at 800 px
    assert colour_pixels(bev, GT_COLOUR) > 50
    cam = frame.cameras[0]
    k = camera_scale(cam.width)
    assert k == 4  # 256 px wide -> 1024
    pic = cv2.imread(doc["files"][1])
    assert pic.shape == (cam.height * k + BAR_ROWS, cam.width * k, 3)
    image = cv2.resize(cam.decode()[:, :, ::-1], None, fx=k, fy=k).astype(int)
    changed = np.abs(pic[: cam.height * k].astype(int) - image).sum(-1) > 60
    assert changed.mean() > 0.03  # LiDAR dots and box edges over the photograph
    assert colour_pixels(pic, GT_COLOUR) > 50
    bar = pic[cam.height * k :]
    assert len(np.unique(bar[6].reshape(-1, 3), axis=0)) > 50  # the colour ramp


def test_frame_by_id_and_from_the_end(synth, tmp_path):
    val = synth["val"]
    base = ["--preset", "synth-tiny", "--split", "val", "--cache-dir", synth["cache"]]
    doc = shown(*base, "--frame", val.frame_ids[5], "--out", tmp_path / "a")
    assert doc["index"] == 5 and doc["frame_id"] == val.frame_ids[5]
    doc = shown(*base, "--index", "-1", "--out", tmp_path / "b")
    assert doc["index"] == len(val) - 1
    doc = shown("--preset", "synth-tiny", "--cache-dir", synth["cache"], "--out", tmp_path / "c")
    assert doc["split"] == "val" and doc["index"] == 0  # the preset's eval split, frame 0


def test_predictions_drawn_with_scores_from_the_threshold(synth, tmp_path):
    val = synth["val"]
    frame = val[1]
    classes = list(loader.load("synth-tiny").preset.dataset.classes)
    keep = np.array([lb in classes for lb in frame.boxes.label])
    params = frame.boxes.params[keep].copy()
    params[:, 1] += 0.6  # beside the ground truth, so both show
    n = len(params)
    assert n >= 2
    scores = np.linspace(0.2, 0.9, n)  # infer.viz.min_score is 0.3: the first is hidden
    labels = frame.boxes.label[keep]
    pred = tmp_path / "val.parquet"
    table = BoxTable(np.full(n, frame.frame_id, object), labels, params, score=scores)
    write_predictions(pred, table, {"preset": "synth-tiny"})
    base = ["--preset", "synth-tiny", "--split", "val", "--index", "1", "--cache-dir",
            synth["cache"], "--pred", pred]  # fmt: skip
    doc = shown(*base, "--out", tmp_path / "p")
    assert doc["predicted_boxes"] == n
    high = shown(*base, "--out", tmp_path / "q", "--set", "infer.viz.min_score=0.95")
    plain = shown(*base[:-2], "--out", tmp_path / "r")
    colours = {class_colour(classes.index(lb)) for lb in labels}

    def counts(files):  # pixels near a predicted class's colour (lines are anti-aliased)
        bev = cv2.imread(files[0])
        near = [np.abs(bev.astype(int) - c).max(-1) < 40 for c in colours]
        return int(np.logical_or.reduce(near).sum()), bev

    drawn, bev = counts(doc["files"])
    none, bev_high = counts(high["files"])
    assert drawn - none > 200, (drawn, none)  # boxes and "CLASS 0.90" labels, class colours
    # the threshold note: a dark label box in the top-right corner, only with predictions
    corner = bev[4:24, -200:]
    assert colour_pixels(corner, (25, 25, 25)) > 200
    assert colour_pixels(cv2.imread(plain["files"][0])[4:24, -200:], (25, 25, 25)) == 0
    assert not np.array_equal(corner, bev_high[4:24, -200:])  # 0.30 vs 0.95 written


def test_unmapped_categories_drawn_grey(tmp_path):
    """A category the preset does not train on (synth's unlabelled boxes) stays visible."""
    cache = tmp_path / "cache"
    convert_split(loader.load("synth-tiny"), cache, "val", Output(json_mode=True))
    val = FrameCache(cache / "synth-tiny" / "val")
    i = next(i for i, f in enumerate(val) if any(lb is None for lb in f.boxes.label))
    doc = shown("--preset", "synth-tiny", "--split", "val", "--index", i, "--cache-dir", cache,
                "--out", tmp_path / "out")  # fmt: skip
    assert colour_pixels(cv2.imread(doc["files"][0]), UNMAPPED_COLOUR) > 10


@pytest.mark.parametrize(
    "args, says",
    [
        (["--frame", "nope/1"], "--frame 'nope/1': no such frame in split 'val'"),
        (["--index", "999"], "--index 999: split 'val' has 200 frames (--index 0..199)"),
        (["--index", "-201"], "--index -201: split 'val' has 200 frames"),
        (["--split", "nope"], "--split nope: source 'synth' has no split (it has: train, val)"),
        (["--frame", "x", "--index", "1"], "give --frame ID or --index N, not both"),
        (["--pred", "missing.parquet"], "--pred missing.parquet: no such file"),
    ],
)
def test_usage_errors_exit_2(synth, tmp_path, monkeypatch, args, says):
    monkeypatch.chdir(tmp_path)
    r = invoke("--preset", "synth-tiny", "--cache-dir", synth["cache"], "--out", "out", *args)
    assert says in one_error_line(r, 2)
    assert not (tmp_path / "out").exists()


def test_predictions_of_another_split_exit_2(synth, tmp_path):
    pred = tmp_path / "train.parquet"
    fids = np.array(["synth-train-00000/1700000000000000"] * 2, object)
    table = BoxTable(fids, np.array(["VEHICLE"] * 2, object), np.ones((2, 7)), score=np.ones(2))
    write_predictions(pred, table)
    r = invoke("--preset", "synth-tiny", "--split", "val", "--cache-dir", synth["cache"],
               "--pred", pred, "--out", tmp_path / "out")  # fmt: skip
    line = one_error_line(r, 2)
    assert f"{pred}: 1 of its 1 frames are not in split 'val'" in line
    assert "'synth-train-00000/1700000000000000'" in line and "predictions of another split" in line
    assert not (tmp_path / "out").exists()


def test_real_dataset_split_not_converted_exit_2(tmp_path):
    (tmp_path / "cache" / "kitti" / "training").mkdir(parents=True)
    (tmp_path / "cache" / "kitti" / "training" / "manifest.json").write_text("{}")
    r = invoke("--preset", "kitti", "--split", "val", "--cache-dir", tmp_path / "cache",
               "--out", tmp_path / "out")  # fmt: skip
    line = one_error_line(r, 2)
    assert "--split val: no frame cache of split 'val' for preset 'kitti'" in line
    assert "(cached: training)" in line and "aydiv convert --preset kitti --split val" in line
    r = invoke("--preset", "kitti", "--cache-dir", tmp_path / "none", "--out", tmp_path / "out")
    line = one_error_line(r, 2)
    assert "split 'val' (the preset's eval.split): no frame cache" in line
    assert "nothing is cached" in line and not (tmp_path / "out").exists()


def convert_cli(preset, source, split, cache):
    args = ["--preset", preset, "--source-dir", source, "--split", split, "--cache-dir", cache]
    r = CliRunner().invoke(app, ["convert", *map(str, args), "--workers", "0"])
    assert r.exit_code == 0, r.stderr


def lidar_and_boxes_in_cameras(doc, frame, image_of):
    """Per camera picture: (pixels changed by LiDAR dots / boxes, GT-coloured pixels)."""
    out = {}
    for cam, path in zip(frame.cameras, doc["files"][1:], strict=True):
        pic = cv2.imread(path)
        k = camera_scale(cam.width)
        assert pic.shape == (cam.height * k + BAR_ROWS, cam.width * k, 3), cam.name
        base = cv2.resize(image_of(cam), None, fx=k, fy=k).astype(int)
        changed = np.abs(pic[: cam.height * k].astype(int) - base).sum(-1) > 60
        out[cam.name] = (int(changed.sum()), colour_pixels(pic, GT_COLOUR))
    return out


def test_kitti_fixture(tmp_path):
    root = fixture("kitti")
    convert_cli("kitti", root, "training", tmp_path / "cache")
    doc = shown("--preset", "kitti", "--split", "training", "--index", "0", "--cache-dir",
                tmp_path / "cache", "--out", tmp_path / "out")  # fmt: skip
    frame = FrameCache(tmp_path / "cache" / "kitti" / "training")[0]
    assert [Path(f).name for f in doc["files"]] == ["000000_0_bev.png", "000000_0_image_2.png"]
    assert doc["ground_truth_boxes"] == len(frame.boxes) == 1  # one Pedestrian in 000000
    per_cam = lidar_and_boxes_in_cameras(doc, frame, lambda c: c.decode()[:, :, ::-1])
    dots, gt = per_cam["image_2"]
    assert dots > 20_000 and gt > 300  # the HDL-64 covers the lower image; the box is drawn


def test_av2_fixture(tmp_path):
    from test_datasets_e2e import AV2_LOG, _add_ring_jpegs

    log = tmp_path / "av2" / "val" / AV2_LOG
    shutil.copytree(fixture("av2", "sensor", "val", AV2_LOG), log)
    _add_ring_jpegs(log)
    convert_cli("av2", tmp_path / "av2", "val", tmp_path / "cache")
    doc = shown("--preset", "av2", "--split", "val", "--cache-dir", tmp_path / "cache",
                "--out", tmp_path / "out")  # fmt: skip
    frame = FrameCache(tmp_path / "cache" / "av2" / "val")[0]
    assert len(doc["files"]) == 1 + len(frame.cameras) == 8
    per_cam = lidar_and_boxes_in_cameras(doc, frame, lambda c: c.decode()[:, :, ::-1])
    assert all(dots > 1000 for dots, _ in per_cam.values()), per_cam  # points in every camera
    assert per_cam["ring_front_center"][1] > 500  # the annotated vehicles ahead


def test_waymo_synthetic_segment(tmp_path):
    from aydiv_cli.testing import write_waymo_segment
    from aydiv_cli.testing.scenes import synth_frames, waymo_cameras

    frames = synth_frames(1, waymo_cameras(), seed=5)
    write_waymo_segment(tmp_path / "waymo" / "validation", "segment-synth", frames)
    convert_cli("waymo", tmp_path / "waymo", "validation", tmp_path / "cache")
    doc = shown("--preset", "waymo", "--split", "validation", "--cache-dir", tmp_path / "cache",
                "--out", tmp_path / "out")  # fmt: skip
    frame = FrameCache(tmp_path / "cache" / "waymo" / "validation")[0]
    assert len(doc["files"]) == 6  # BEV + 5 cameras
    per_cam = lidar_and_boxes_in_cameras(doc, frame, lambda c: c.decode()[:, :, ::-1])
    assert per_cam["FRONT"][0] > 1000 and sum(gt for _, gt in per_cam.values()) > 100


def test_undecodable_camera_image_exit_1_before_writing(synth, tmp_path, monkeypatch):
    real = FrameCache.__getitem__

    def broken(self, i):
        frame = real(self, i)
        frame.cameras[0].image = b"not a jpeg"
        return frame

    monkeypatch.setattr(FrameCache, "__getitem__", broken)
    r = invoke("--preset", "synth-tiny", "--split", "val", "--cache-dir", synth["cache"],
               "--out", tmp_path / "out")  # fmt: skip
    line = one_error_line(r, 1)
    assert f"frame {synth['val'].frame_ids[0]!r}: camera front: image bytes do not decode" in line
    assert not (tmp_path / "out").exists()
