"""The depth cache (write, read, resume, identity) and resumable `depth train`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_depth import make_depth_data

from aydiv_cli.cache.manifest import Manifest
from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.console import Output
from aydiv_cli.depth.build import build_depth_cache
from aydiv_cli.depth.cache import DepthCache
from aydiv_cli.depth.maps import complete_frame, depth_for_frame, make_stage
from aydiv_cli.depth.train import train_depth
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.preset import loader


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    return make_depth_data(tmp_path_factory.mktemp("depth-cache"))


def _stage(data, *sets):
    loaded = loader.load(str(data["preset"]), list(sets))
    return loaded, make_stage(loaded)


def test_depth_cache_writes_reads_and_resumes(data):
    loaded, stage = _stage(data)
    out = Output(True)
    s = build_depth_cache(loaded, data["cache_dir"], "train", out, stage)
    assert s.complete and s.frames == 12 and s.images == 12 and s.units_done == 3
    assert 0.03 < s.sparse_density < 0.15 and s.dense_density > 0.99
    cache = DepthCache.open(data["cache_dir"], "depth-test", "train", stage)
    assert cache.path.name.startswith("depth-ip_basic-") and len(cache) == 12
    frames = data["cache"]["train"]
    frame = frames[5]
    got = cache.get(frame.frame_id, "front")
    want = complete_frame(frame, stage)[0]["front"]
    assert got.shape == (128, 256) and np.abs(got - want).max() <= 0.5 / 256 + 1e-6
    assert cache.get(frame.frame_id, "rear") is None and cache.get("nope/1", "front") is None
    assert list(cache.frame(frame.frame_id)) == ["front"]
    assert np.array_equal(depth_for_frame(frame, cache, stage)["front"], got)
    assert [fid for fid, _ in cache] == frames.frame_ids

    # a second run is a no-op; losing one shard (as after a kill) rewrites only that one
    again = build_depth_cache(loaded, data["cache_dir"], "train", out, stage)
    assert again.units_done == 0 and again.units_already_complete == 3
    m = Manifest.read(cache.path)
    sha = m.shards["00001"]["sha256"]
    (cache.path / m.shards["00001"]["file"]).unlink()
    del m.shards["00001"]
    m.data["state"] = "incomplete"
    m.path.write_text(json.dumps(m.data))
    with pytest.raises(DataError, match="incomplete"):
        DepthCache(cache.path)
    assert DepthCache.find(data["cache_dir"], "depth-test", "train", stage) is None
    resumed = build_depth_cache(loaded, data["cache_dir"], "train", out, stage)
    assert resumed.units_done == 1 and resumed.units_already_complete == 2 and resumed.complete
    assert Manifest.read(cache.path).shards["00001"]["sha256"] == sha  # same bytes


def test_other_method_or_config_never_reads_this_cache(data):
    loaded, stage = _stage(data)
    build_depth_cache(loaded, data["cache_dir"], "val", Output(True), stage)
    _, other = _stage(data, "depth.method.config.dilation_size=5")
    assert DepthCache.find(data["cache_dir"], "depth-test", "val", other) is None
    _, none = _stage(data, "depth.method.name=none")
    assert DepthCache.find(data["cache_dir"], "depth-test", "val", none) is None
    with pytest.raises(DataError, match="aydiv depth --split val"):
        DepthCache.open(data["cache_dir"], "depth-test", "val", none)
    assert DepthCache.find(data["cache_dir"], "depth-test", "val", stage) is not None


def test_failed_run_leaves_no_shard_marked_complete(data):
    loaded, stage = _stage(data, "depth.method.name=none")

    class Boom(type(stage)):
        calls = 0

        def complete(self, sparse, image=None):
            Boom.calls += 1
            if Boom.calls == 6:
                raise RuntimeError("disk on fire")
            return super().complete(sparse, image)

    with pytest.raises(RuntimeError):
        build_depth_cache(loaded, data["cache_dir"], "train", Output(True), Boom())
    path = next((data["cache_dir"] / "depth-test" / "train").glob("depth-none-*"))
    m = Manifest.read(path)
    assert not m.complete and list(m.shards) == ["00000"]
    assert sorted(p.name for p in path.iterdir() if p.suffix != ".lock") == [
        "depth-00000.parquet",
        "manifest.json",
    ]


def _train(data, run, *sets, stop_at=None, resume=False):
    base = [
        "depth.train.steps=6",
        "depth.train.batch_size=2",
        "depth.train.crop=[32,64]",
        "depth.train.network.channels=[4,8]",
        "depth.train.checkpoint_every=2",
        "depth.train.log_every=1",
    ]
    loaded = loader.load(str(data["preset"]), base + list(sets))
    return train_depth(
        loaded, data["cache"]["train"], run, Output(True), "cpu", resume=resume, stop_at=stop_at
    )


def test_depth_train_resume_continues_exactly(data, tmp_path):
    straight = _train(data, tmp_path / "a")
    assert straight["step"] == 6 and straight["complete"]
    part = _train(data, tmp_path / "b", stop_at=3)
    assert part["step"] == 3 and not part["complete"]
    assert load_checkpoint(tmp_path / "b/checkpoints/last.pt")["step"] == 3
    with pytest.raises(UsageError, match="--resume"):
        _train(data, tmp_path / "b")
    with pytest.raises(UsageError, match="lr"):
        _train(data, tmp_path / "b", "depth.train.lr=0.01", resume=True)
    rest = _train(data, tmp_path / "b", resume=True)
    assert rest["start_step"] == 3 and rest["step"] == 6 and rest["complete"]
    a = load_checkpoint(tmp_path / "a/checkpoints/last.pt")
    b = load_checkpoint(tmp_path / "b/checkpoints/last.pt")
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.allclose(v, b["model"][k], atol=1e-6), k
    log = [json.loads(x) for x in (tmp_path / "b/metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in log] == [1, 2, 3, 4, 5, 6]
    with pytest.raises(DataError, match="no checkpoint to resume"):
        _train(data, tmp_path / "c", resume=True)


def test_holdout_supervision_predicts_hidden_lidar_pixels(data, tmp_path):
    from aydiv_cli.depth.train import TrainImages, make_batch

    sets = ["depth.train.supervision=holdout", "depth.train.holdout_fraction=0.3"]
    loaded = loader.load(str(data["preset"]), sets)
    cfg = loaded.preset.depth.train
    images = TrainImages(data["cache"]["train"], cfg)
    assert not images.dense
    batch = make_batch(images, cfg, step=7, device="cpu")
    inp, tgt = batch["sparse"], batch["target"]
    hidden = tgt > 0
    assert hidden.any() and not (hidden & (inp > 0)).any()  # targets are hidden inputs
    share = hidden.sum() / ((inp > 0).sum() + hidden.sum())
    assert 0.25 < float(share) < 0.35
    again = make_batch(images, cfg, step=7, device="cpu")  # a pure function of the step
    assert torch.equal(again["target"], tgt) and torch.equal(again["rgb"], batch["rgb"])
    s = _train(data, tmp_path / "h", *sets)
    assert s["supervision"] == "holdout" and s["step"] == 6 and np.isfinite(s["last_loss"])
