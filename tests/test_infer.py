"""`aydiv infer`: predictions Parquet (ego frame, metadata), the AV2 feather, pictures."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
import torch
from trainkit import fresh_checkpoint, micro_cache, micro_preset
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache
from aydiv_cli.cli import app
from aydiv_cli.infer import AV2_COLUMNS
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.predictions import read_predictions
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir
from aydiv_cli.viz import GT_COLOUR, BevCanvas, camera_scale, safe_name

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run directory with a freshly initialised checkpoint (no training needed)."""
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    loaded = loader.load(str(preset))
    rd = RunDir(tmp_path_factory.mktemp("run"))
    rd.write_preset(loaded)
    fresh_checkpoint(loaded, rd.last_checkpoint, seed=3)
    return rd, cache, loaded


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_infer_writes_predictions_av2_and_pictures(run, tmp_path):
    rd, cache, loaded = run
    viz = tmp_path / "viz"
    r = invoke("infer", "--run", rd.path, "--cache-dir", cache, "--format", "waymo", "--viz", viz,
               "--viz-limit", "2", "--workers", "1", "--batch-size", "3", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    val = FrameCache(cache / "synth-micro" / "val")
    assert doc["frames"] == len(val) == 4 and doc["frames_per_s"] > 0
    assert doc["pictures"] == 4  # two frames x (BEV + one camera)

    path = rd.predictions("val")
    assert doc["files"]["predictions"] == str(path)
    pf = pq.read_table(path)
    assert pf.column_names == ["frame_id", "label", "x", "y", "z", "length", "width", "height",
                               "yaw", "score"]  # fmt: skip
    table, meta = read_predictions(path, loaded.preset.dataset.classes)
    assert meta["preset"] == "synth-micro" and meta["preset_hash"] == loaded.hash
    assert meta["checkpoint"] == str(rd.last_checkpoint) and meta["split"] == "val"
    assert doc["boxes"] == len(table) > 0

    # the same boxes as the model predicts on un-augmented frames (ego frame)
    model = build_detector(loaded)
    model.load_state_dict(torch.load(rd.last_checkpoint, weights_only=True)["model"])
    model.eval()
    builder = SampleBuilder.for_preset(loaded)
    frame = val[1]
    out = model.predict(collate([builder(frame)]))[0]
    mine = table.frame_id == frame.frame_id
    assert mine.sum() == len(out["boxes"])
    assert np.allclose(table.params[mine], out["boxes"].double().numpy(), atol=1e-5)
    assert np.allclose(table.score[mine], out["scores"].double().numpy(), atol=1e-6)

    # the Waymo submission (--format waymo) holds the same boxes
    from aydiv_cli.submission.waymo import read_waymo

    ctx, ts, wb = read_waymo([doc["files"]["waymo"]])
    assert np.array_equal(wb.params, table.params) and wb.label.tolist() == table.label.tolist()

    # the Argoverse 2 submission table (its writer; --format av2 refuses these class names)
    from aydiv_cli.infer import write_av2_feather

    write_av2_feather(
        tmp_path / "av2.feather", table, {f.frame_id: (f.segment, f.timestamp_us) for f in val}
    )
    av2 = feather.read_table(tmp_path / "av2.feather")
    assert tuple(av2.column_names) == AV2_COLUMNS and av2.num_rows == len(table)
    d = av2.to_pydict()
    seg = {f.frame_id: (f.segment, f.timestamp_us) for f in val}
    assert d["log_id"] == [seg[f][0] for f in table.frame_id]
    assert d["timestamp_ns"] == [seg[f][1] * 1000 for f in table.frame_id]
    assert d["category"] == table.label.tolist()
    q = np.c_[d["qw"], d["qx"], d["qy"], d["qz"]]
    assert np.allclose((q**2).sum(1), 1) and np.allclose(q[:, 1:3], 0)
    yaw = 2 * np.arctan2(q[:, 3], q[:, 0])
    assert np.allclose(np.angle(np.exp(1j * (yaw - table.params[:, 6]))), 0, atol=1e-9)
    assert np.allclose(np.c_[d["tx_m"], d["length_m"]], table.params[:, [0, 3]])

    # pictures: a BEV and a camera overlay per frame, of the right sizes, with content
    canvas = BevCanvas(loaded.preset.model.voxel.point_range, loaded.preset.infer.viz.bev_pixels)
    assert (canvas.width, canvas.height) == (800, 500)  # 51.2 m x 32 m at 800 px
    for f in (val[0], val[1]):
        bev = cv2.imread(str(viz / f"{safe_name(f.frame_id)}_bev.png"))
        assert bev.shape == (500, 800, 3)
        assert (bev.reshape(-1, 3) != 18).any(1).mean() > 0.02  # points, rings, boxes
        cam = f.cameras[0]
        pic = cv2.imread(str(viz / f"{safe_name(f.frame_id)}_front.png"))
        k = camera_scale(cam.width)  # small cameras are enlarged to >= 1024 px wide
        assert pic.shape == (cam.height * k, cam.width * k, 3) and cam.width * k >= 1024
        labelled = [lb in loaded.preset.dataset.classes for lb in f.boxes.label]
        if any(labelled):
            assert (bev.reshape(-1, 3) == GT_COLOUR).all(1).sum() > 20
            image = cv2.resize(cam.decode()[:, :, ::-1], None, fx=k, fy=k)
            changed = np.abs(pic.astype(int) - image).sum(-1) > 30
            assert changed.sum() > 50  # projected boxes drawn over the image


def test_eval_reads_what_infer_wrote(run):
    rd, cache, _ = run
    if not rd.predictions("val").exists():
        r = invoke("infer", "--run", rd.path, "--cache-dir", cache, "--workers", "0")
        assert r.exit_code == 0
    r = invoke("eval", "--run", rd.path, "--cache-dir", cache, "--json")
    assert r.exit_code == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert doc["metric"] == "waymo" and 0.0 <= doc["headline"]["value"] <= 1.0
    assert rd.metrics_file("val").is_file()


def test_infer_with_a_checkpoint_of_another_model(run, tmp_path):
    rd, cache, loaded = run
    other = loader.load(str(rd.path / "preset.yaml"), ["model.bev.num_filters=[16,32]"])
    fresh_checkpoint(other, tmp_path / "other.pt")
    r = invoke("infer", "--run", rd.path, "--cache-dir", cache, "--checkpoint",
               tmp_path / "other.pt")  # fmt: skip
    assert r.exit_code == 1
    msg = " ".join(r.stderr.split())
    assert msg.count("aydiv: error:") == 1 and "Traceback" not in msg
    assert "module bev" in msg and "differ in shape" in msg
    r = invoke("infer", "--run", rd.path, "--format", "nuscenes")
    assert r.exit_code == 2 and "--format 'nuscenes'" in r.stderr


def test_infer_says_when_last_pt_is_further_trained_than_the_best_pt_it_takes(run, tmp_path):
    from aydiv_cli.checkpoint import save_checkpoint
    from aydiv_cli.model.checkpoints import peek_step

    _, cache, loaded = run
    rd = RunDir(tmp_path / "run")
    rd.write_preset(loaded)
    state = fresh_checkpoint(loaded, rd.best_checkpoint, seed=3)
    best = {**state, "global_step": 4, "best": {"name": "mAPH_L2", "value": 0.25, "epoch": 1}}
    save_checkpoint(rd.best_checkpoint, best)
    save_checkpoint(rd.last_checkpoint, {**state, "global_step": 9})
    assert peek_step(rd.last_checkpoint) == 9 and peek_step(tmp_path / "none.pt") is None
    args = ("infer", "--run", rd.path, "--cache-dir", cache, "--workers", "0", "--tta", "identity")
    r = invoke(*args, "--out", tmp_path / "a.parquet")
    assert r.exit_code == 0, r.stderr[-3000:]
    assert "using best.pt (step 4, mAPH_L2 0.2500 at validation); last.pt is 5 steps further" in (
        " ".join(r.stderr.split())
    )
    assert read_predictions(tmp_path / "a.parquet")[1]["checkpoint_step"] == "4"
    save_checkpoint(rd.last_checkpoint, {**state, "global_step": 4})  # the same state: no word
    r = invoke(*args, "--out", tmp_path / "b.parquet")
    assert r.exit_code == 0 and "further" not in r.stderr
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert peek_step(tmp_path / "junk.pt") is None


def test_bev_canvas_orientation():
    c = BevCanvas((0, -20, -1, 40, 20, 3), 400)
    assert (c.width, c.height) == (400, 400)
    # x forward is up, y left is left
    assert np.allclose(c.to_px(np.array([40.0, 20.0])), [0, 0])
    assert np.allclose(c.to_px(np.array([0.0, -20.0])), [400, 400])
    assert math.isclose(c.scale, 10.0)
