"""Test-time views (views.py) and TTA inference (tta.py, `aydiv infer --tta`)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from trainkit import fresh_checkpoint, micro_cache, micro_preset
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache
from aydiv_cli.cli import app
from aydiv_cli.errors import UsageError
from aydiv_cli.model.batch import SampleBuilder, collate, transform_boxes
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.projection import project_to_cameras
from aydiv_cli.predict import predict_cache
from aydiv_cli.predictions import read_predictions
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir
from aydiv_cli.tta import predict_tta
from aydiv_cli.views import IDENTITY, MergeConfig, parse_views

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SPEC = "flip_x,flip_y,rot:-0.3927,rot:0.3927,scale:0.95,scale:1.05,flip_y+rot:0.7+scale:1.1"


def test_views_parse_and_start_with_the_original():
    views = parse_views(SPEC)
    assert [v.name for v in views][:3] == ["identity", "flip_x", "flip_y"] and len(views) == 8
    assert np.allclose(views[3].T[:2, :2], [[np.cos(0.3927), np.sin(0.3927)],
                                            [-np.sin(0.3927), np.cos(0.3927)]])  # fmt: skip
    last = views[-1].T
    assert np.isclose(abs(np.linalg.det(last[:3, :3])), 1.1**3) and last[2, 2] == 1.1
    assert len(parse_views("identity")) == 1 and len(parse_views("flip_y,flip_y")) == 2
    assert len(parse_views("")) == 1


@pytest.mark.parametrize("bad", ["flip_z", "rot:", "rot:abc", "scale:-1", "scale:0", "rot:nan"])
def test_bad_views(bad):
    with pytest.raises(UsageError, match="TTA view"):
        parse_views(bad)


def test_a_view_and_its_inverse_map_a_box_back_to_itself():
    rng = np.random.default_rng(0)
    boxes = np.column_stack([rng.uniform(-30, 30, (20, 3)), rng.uniform(0.5, 5, (20, 3)),
                             rng.uniform(-np.pi, np.pi, 20)])  # fmt: skip
    for view in parse_views(SPEC):
        seen = transform_boxes(boxes, view.T)
        back = transform_boxes(seen, np.linalg.inv(view.T))
        np.testing.assert_allclose(back[:, :6], boxes[:, :6], atol=1e-6)
        dyaw = (back[:, 6] - boxes[:, 6] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(dyaw, 0, atol=1e-6)
        if view.name == "flip_y":  # a mirrored box: y and yaw negated
            np.testing.assert_allclose(seen[:, 1], -boxes[:, 1])
            np.testing.assert_allclose(np.sin(seen[:, 6]), -np.sin(boxes[:, 6]), atol=1e-12)


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    return loader.load(str(preset)), cache


def test_camera_projection_under_a_view_lands_on_the_same_pixel(micro):
    loaded, cache = micro
    frame = FrameCache(cache / "synth-micro" / "val")[0]
    builder = SampleBuilder(loaded.preset.dataset.classes, loaded.preset.model, True, False)
    plain = builder(frame)
    ref = collate([plain])
    xyz = ref.points[:, 1:4].double()
    uv0, d0, vis0 = project_to_cameras(xyz, ref.points[:, 0].long(), ref.cameras)
    assert vis0.sum() > 100  # the camera sees many points
    for view in parse_views("flip_x,flip_y,rot:-0.3927,rot:0.3927,scale:0.95,flip_y+rot:0.5"):
        b = collate([view.apply(plain)])
        moved = b.points[:, 1:4].double()
        if not view.is_identity:
            assert (moved - xyz).abs().max() > 0.1  # the points did move
        uv, d, vis = project_to_cameras(moved, b.points[:, 0].long(), b.cameras)
        assert torch.equal(vis, vis0)
        torch.testing.assert_close(uv[vis], uv0[vis0], atol=1e-3, rtol=0)  # float32 points
        torch.testing.assert_close(d[vis], d0[vis0], atol=1e-4, rtol=0)


@pytest.fixture(scope="module")
def model(micro):
    loaded, cache = micro
    torch.manual_seed(5)
    net = build_detector(loaded)
    net.eval()
    return net, SampleBuilder.for_preset(loaded), FrameCache(cache / "synth-micro" / "val")


def test_tta_with_the_identity_view_alone_is_plain_inference(model, micro):
    net, builder, val = model
    classes = list(micro[0].preset.dataset.classes)
    plain = predict_cache(net, val, builder, classes, torch.device("cpu"), 2)
    tta = predict_tta(net, val, builder, classes, torch.device("cpu"), [IDENTITY], MergeConfig(),
                      batch_size=2)  # fmt: skip
    assert len(plain.table) > 0
    t = tta.result.table
    assert t.frame_id.tolist() == plain.table.frame_id.tolist()
    assert t.label.tolist() == plain.table.label.tolist()
    np.testing.assert_array_equal(t.params, plain.table.params)
    np.testing.assert_array_equal(t.score, plain.table.score)
    assert tta.view_boxes == [len(plain.table)]


def test_views_batched_or_one_at_a_time_give_the_same_fused_boxes(model, micro):
    net, builder, val = model
    classes = list(micro[0].preset.dataset.classes)
    views = parse_views("flip_y,rot:0.3927")
    runs = [
        predict_tta(
            net,
            val,
            builder,
            classes,
            torch.device("cpu"),
            views,
            MergeConfig(),
            batch_size=2,
            views_per_batch=k,
        )  # fmt: skip
        for k in (0, 1)
    ]
    a, b = (r.result.table for r in runs)
    assert runs[0].view_boxes == runs[1].view_boxes and len(runs[1].view_seconds) == 3
    assert len(a) == len(b) > 0
    assert a.frames == tuple(val.frame_ids)
    # the same boxes; boxes whose scores tie within float noise may swap places
    oa, ob = (np.lexsort((t.params[:, 1].round(3), t.params[:, 0].round(3), t.frame_id))
              for t in (a, b))  # fmt: skip
    assert (a.frame_id[oa] == b.frame_id[ob]).all()
    np.testing.assert_allclose(a.params[oa], b.params[ob], atol=1e-4)
    np.testing.assert_allclose(a.score[oa], b.score[ob], atol=1e-5)


def test_infer_tta_cli_reports_each_view(micro, tmp_path):
    loaded, cache = micro
    rd = RunDir(tmp_path / "run")
    rd.write_preset(loaded)
    fresh_checkpoint(loaded, rd.last_checkpoint, seed=3)
    out = tmp_path / "tta.parquet"
    r = CliRunner().invoke(app, ["infer", "--run", str(rd.path), "--cache-dir", str(cache),
                                 "--tta", "flip_y,rot:0.3927", "--merge", "nms", "--merge-iou",
                                 "0.5,CYCLIST=0.4", "--out", str(out), "--workers", "0",
                                 "--format", "waymo", "--json"])  # fmt: skip
    assert r.exit_code == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert [v["view"] for v in doc["tta"]["views"]] == ["identity", "flip_y", "rot:0.3927"]
    assert all(v["model_seconds"] > 0 for v in doc["tta"]["views"])
    table, meta = read_predictions(out)
    assert len(table) == doc["boxes"] and meta["tta"] == "identity,flip_y,rot:0.3927"
    assert json.loads(meta["merge"]) == {"method": "nms", "iou": 0.5,
                                         "iou_per_class": {"CYCLIST": 0.4}}  # fmt: skip
    assert out.with_suffix(".bin").is_file()
    bad_out = tmp_path / "x.parquet"
    bad = CliRunner().invoke(app, ["infer", "--run", str(rd.path), "--cache-dir", str(cache),
                                   "--tta", "flip_q", "--out", str(bad_out)])  # fmt: skip
    assert bad.exit_code == 2 and "flip_q" in bad.stderr and not bad_out.exists()


def test_preset_infer_tta_is_the_default_and_identity_turns_it_off(
    micro, tmp_path, tmp_path_factory
):
    cache, preset = micro[1], str(micro_preset(tmp_path_factory))
    sets = ["infer.tta.views=flip_y", "infer.tta.views_per_batch=1", "infer.tta.merge.iou=0.6"]
    with_tta = loader.load(preset, sets)
    rd = RunDir(tmp_path / "run")
    rd.write_preset(with_tta)
    fresh_checkpoint(with_tta, rd.last_checkpoint, seed=3)
    args = ["infer", "--run", str(rd.path), "--cache-dir", str(cache), "--workers", "0", "--json"]
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "a.parquet")])
    assert r.exit_code == 0, r.stderr[-3000:]
    assert [v["view"] for v in json.loads(r.stdout)["tta"]["views"]] == ["identity", "flip_y"]
    assert json.loads(read_predictions(tmp_path / "a.parquet")[1]["merge"])["iou"] == 0.6
    r = CliRunner().invoke(app, [*args, "--tta", "identity", "--out", str(tmp_path / "b.parquet")])
    assert r.exit_code == 0 and "tta" not in json.loads(r.stdout)
    with pytest.raises(UsageError, match="scale"):
        loader.load(preset, ["infer.tta.views=scale:0"])
