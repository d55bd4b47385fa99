"""Depth: sparse projection, IP-Basic, metrics, PNG round trip, empty frames, learned network."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from aydiv_cli.depth.config import IPBasicConfig
from aydiv_cli.depth.ip_basic import ip_basic, make_kernel, nearest_fill
from aydiv_cli.depth.maps import DepthWarning, complete_frame, depth_for_frame
from aydiv_cli.depth.metrics import DepthMetrics, interpolate_background
from aydiv_cli.depth.sparse import holdout_depth, holdout_mask, sparse_depth
from aydiv_cli.depthmap import decode_depth_png, encode_depth_png
from aydiv_cli.frames import CameraImage, Frame
from aydiv_cli.preset import loader

# ego x forward, y left, z up -> camera z forward, x right, y down
R_CAM_FROM_EGO = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)


def hand_camera(w=100, h=50, f=100.0, dist=(0, 0, 0, 0, 0), t=(0.0, 0.0, 0.0)) -> CameraImage:
    T = np.eye(4)
    T[:3, :3] = R_CAM_FROM_EGO
    T[:3, 3] = -R_CAM_FROM_EGO @ np.asarray(t)
    K = np.array([[f, 0, 50.0], [0, f, 25.0], [0, 0, 1]])
    return CameraImage("cam", b"", "png", w, h, K, dist, T)


def pts(*xyz) -> np.ndarray:
    p = np.zeros((len(xyz), 4), np.float32)
    p[:, :3] = xyz
    return p


TEST_PRESET = """
description: synth-tiny with few frames, for the depth tests
base: synth-tiny
dataset: {name: depth-test}
source:
  config:
    frames: {train: 12, val: 4}
    frames_per_shard: 4
"""


def make_depth_data(root: Path) -> dict:
    """A small synth-tiny world (12 train frames in 3 shards, 4 val frames) and its cache."""
    from aydiv_cli.console import Output
    from aydiv_cli.convert import ensure_split

    root.mkdir(parents=True, exist_ok=True)
    preset = root / "depth-test.yaml"
    preset.write_text(TEST_PRESET)
    loaded = loader.load(str(preset))
    cache_dir = root / "cache"
    caches = {s: ensure_split(loaded, cache_dir, s, Output(True)) for s in ("train", "val")}
    return {"preset": preset, "cache_dir": cache_dir, "cache": caches}


@pytest.fixture(scope="module")
def depth_data(tmp_path_factory) -> dict:
    return make_depth_data(tmp_path_factory.mktemp("depth-data"))


# -- sparse depth ----------------------------------------------------------------------------


def test_sparse_point_lands_on_its_pixel_with_its_depth():
    cam = hand_camera()
    # ego (10, -1, 0.5): cam x = 1, y = -0.5, z = 10 -> u = 100 * 0.1 + 50 = 60, v = 20
    d = sparse_depth(pts((10, -1, 0.5)), cam)
    assert d.shape == (50, 100) and d.dtype == np.float32
    assert np.count_nonzero(d) == 1
    assert d[20, 60] == pytest.approx(10.0)
    # with a camera 1.5 m forward and 0.4 m up, the depth is measured from the camera
    cam2 = hand_camera(t=(1.5, 0.0, 0.4))
    d2 = sparse_depth(pts((11.5, 0.0, 0.4)), cam2)
    assert d2[25, 50] == pytest.approx(10.0) and np.count_nonzero(d2) == 1


def test_sparse_nearest_point_wins_and_outsiders_are_dropped():
    cam = hand_camera()
    # three points on the principal ray (pixel (25, 50)), far first: the nearest must win
    near_far = pts((30, 0, 0), (10, 0, 0), (20, 0, 0))
    d = sparse_depth(near_far, cam)
    assert d[25, 50] == pytest.approx(10.0) and np.count_nonzero(d) == 1
    # behind the camera, beside the image, below it, and too close: all dropped
    out = pts((-10, 0, 0), (10, -20, 0), (10, 0, -10), (0.05, 0, 0))
    assert np.count_nonzero(sparse_depth(out, cam)) == 0
    assert np.count_nonzero(sparse_depth(np.zeros((0, 4), np.float32), cam)) == 0


def test_sparse_pixel_centres_follow_opencv_with_distortion():
    dist = (-0.2, 0.05, 0.001, -0.002, 0.0)
    cam = hand_camera(dist=dist)
    rng = np.random.default_rng(0)
    p = np.c_[rng.uniform(5, 40, 200), rng.uniform(-8, 8, 200), rng.uniform(-3, 3, 200)]
    d = sparse_depth(pts(*p), cam)
    cam_xyz = p @ R_CAM_FROM_EGO.T
    uv, _ = cv2.projectPoints(cam_xyz, np.zeros(3), np.zeros(3), cam.K, np.asarray(dist))
    uv = uv[:, 0]
    col, row = np.floor(uv + 0.5).astype(int).T
    inside = (col >= 0) & (col < 100) & (row >= 0) & (row < 50)
    assert inside.sum() > 50
    # every inside point's pixel holds a depth no deeper than the point's own z
    z = cam_xyz[:, 2]
    assert np.all(d[row[inside], col[inside]] <= z[inside] + 1e-4)
    assert np.all(d[row[inside], col[inside]] > 0)
    assert np.count_nonzero(d) == len(
        {(r, c) for r, c in zip(row[inside], col[inside], strict=True)}
    )


def test_holdout_split_is_deterministic_and_disjoint():
    cam = hand_camera()
    rng = np.random.default_rng(1)
    p = pts(*np.c_[rng.uniform(5, 40, 3000), rng.uniform(-8, 8, 3000), rng.uniform(-3, 3, 3000)])
    m1 = holdout_mask(len(p), 0.2, "seg/1")
    assert np.array_equal(m1, holdout_mask(len(p), 0.2, "seg/1"))
    assert not np.array_equal(m1, holdout_mask(len(p), 0.2, "seg/2"))
    assert 0.17 < m1.mean() < 0.23
    inp, tgt = holdout_depth(p, cam, 0.2, "seg/1")
    assert np.count_nonzero(tgt) > 50 and not np.any((inp > 0) & (tgt > 0))
    full = sparse_depth(p, cam)
    assert np.all((inp == 0) | (inp >= full))  # a kept point never beats the full z-buffer


# -- depth PNG ---------------------------------------------------------------------------------


def test_depth_png_round_trip_is_exact_to_a_256th_of_a_metre():
    rng = np.random.default_rng(2)
    d = rng.uniform(0, 250, (37, 53)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = 0
    back = decode_depth_png(encode_depth_png(d))
    assert back.dtype == np.float32 and back.shape == d.shape
    assert np.abs(back - d).max() <= 0.5 / 256 + 1e-6
    assert np.array_equal(back == 0, d == 0)
    q = np.round(d * 256) / 256  # values on the 1/256 grid come back bit-exact
    assert np.array_equal(decode_depth_png(encode_depth_png(q)), q.astype(np.float32))


# -- IP-Basic and metrics ----------------------------------------------------------------------


def test_diamond_kernel_is_the_papers():
    assert make_kernel("diamond", 5).tolist() == [
        [0, 0, 1, 0, 0],
        [0, 1, 1, 1, 0],
        [1, 1, 1, 1, 1],
        [0, 1, 1, 1, 0],
        [0, 0, 1, 0, 0],
    ]


def test_ip_basic_prefers_the_nearer_surface_and_fills_everything():
    sparse = np.zeros((40, 60), np.float32)
    sparse[::4, 0:30:2] = 20.0  # background on the left
    sparse[::4, 30::2] = 5.0  # foreground on the right
    d = ip_basic(sparse, IPBasicConfig(blur="none", median_size=1))
    assert np.all(d > 0)
    # the gap between the two regions is claimed by the foreground (inversion + max-dilate)
    assert d[20, 29] == pytest.approx(5.0) and d[20, 10] == pytest.approx(20.0)
    assert np.all(ip_basic(np.zeros((8, 8), np.float32)) == 0)


def test_metrics_match_hand_computation_and_devkit_fill():
    gt = np.array([[10.0, 20.0, 0.0, 40.0]], np.float32)
    pred = np.array([[11.0, 18.0, 5.0, 40.0]], np.float32)
    m = DepthMetrics(bands=[15.0], max_depth=100)
    m.add(pred, gt)
    r = m.result()["overall"]
    err = np.array([1.0, -2.0, 0.0])
    ierr = 1 / np.array([11.0, 18, 40]) - 1 / np.array([10.0, 20, 40])
    assert r["mae_mm"] == pytest.approx(1000 * np.abs(err).mean())
    assert r["rmse_mm"] == pytest.approx(1000 * np.sqrt((err**2).mean()))
    assert r["imae_1km"] == pytest.approx(1000 * np.abs(ierr).mean())
    assert r["irmse_1km"] == pytest.approx(1000 * np.sqrt((ierr**2).mean()))
    assert r["pixels"] == 3
    bands = m.result()["bands"]
    assert bands["[0,15)"]["pixels"] == 1 and bands["[15,inf)"]["pixels"] == 2
    # devkit fill: inner gap -> nearer neighbour, row ends extrapolated, empty rows from columns
    row = np.array([[0, 4.0, 0, 0, 9.0, 0], [0, 0, 0, 0, 0, 0]], np.float32)
    filled = interpolate_background(row)
    assert filled[0].tolist() == [4, 4, 4, 4, 9, 9] and filled[1].tolist() == filled[0].tolist()


def _synth_images(ds, split, n):
    out = []
    for i, frame in enumerate(ds[split]):
        if i >= n:
            break
        cam = frame.cameras[0]
        out.append((frame, cam, sparse_depth(frame.points, cam), decode_depth_png(cam.depth_gt)))
    return out


def _rmse(pred_gt, max_depth):
    m = DepthMetrics([10.0, 30.0], max_depth)
    for pred, gt in pred_gt:
        m.add(pred, gt)
    return m.result()["overall"]["rmse_mm"]


def test_ip_basic_beats_nearest_neighbour_on_synthetic_frames(depth_data):
    loaded = loader.load(str(depth_data["preset"]))
    cfg = loaded.preset.depth.method.config
    maxd = loaded.preset.depth.eval.max_depth
    images = _synth_images(depth_data["cache"], "val", 4)
    nn = _rmse([(nearest_fill(s), g) for _, _, s, g in images], maxd)
    ipb = _rmse([(ip_basic(s, cfg), g) for _, _, s, g in images], maxd)
    paper = _rmse([(ip_basic(s), g) for _, _, s, g in images], maxd)
    print(f"RMSE mm on 4 synth-tiny val frames: nearest {nn:.0f}, ip_basic (preset) {ipb:.0f}, "
          f"ip_basic (paper kernels) {paper:.0f}")  # fmt: skip
    assert ipb < 0.8 * nn  # measured: 955 vs 1327 on the 16-frame val split
    assert ipb < paper  # the preset's kernels suit the denser 256x128 projection


# -- empty frames ------------------------------------------------------------------------------


def test_frames_without_cameras_or_points_give_empty_entries_and_warnings():
    stage = loader.load("synth-tiny").preset.depth.method.create("depth")
    cam = hand_camera()
    no_cams = Frame("s/1", "s", 1, np.eye(4), pts((10, 0, 0)))
    maps, counts, problems = complete_frame(no_cams, stage)
    assert maps == {} and counts == {} and "no camera images" in problems[0]
    no_pts = Frame("s/2", "s", 2, np.eye(4), np.zeros((0, 4), np.float32), cameras=[cam])
    maps, counts, problems = complete_frame(no_pts, stage)
    assert list(maps) == ["cam"] and maps["cam"].shape == (50, 100) and not maps["cam"].any()
    assert "no LiDAR points" in problems[0]
    with pytest.warns(DepthWarning, match="no LiDAR points"):
        assert not depth_for_frame(no_pts, None, stage)["cam"].any()
    with pytest.warns(DepthWarning, match="no camera images"):
        assert depth_for_frame(no_cams, None, None) == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sparse_only = depth_for_frame(
            Frame("s/3", "s", 3, np.eye(4), pts((10, 0, 0)), cameras=[cam])
        )
    assert sparse_only["cam"][25, 50] == pytest.approx(10.0)


# -- learned network ---------------------------------------------------------------------------


def test_network_starts_as_its_prefill_and_handles_any_size():
    from aydiv_cli.depth.config import NetworkConfig
    from aydiv_cli.depth.network import CompletionNet

    torch.manual_seed(0)
    net = CompletionNet(NetworkConfig(channels=[4, 8, 8]))
    rgb, sparse = torch.rand(1, 3, 37, 61), torch.rand(1, 1, 37, 61) * 10
    prefill = torch.rand(1, 1, 37, 61) * 30
    out = net(rgb, sparse, prefill)
    assert out["depth"].shape == (1, 1, 37, 61)
    assert torch.allclose(out["depth"], prefill) and torch.allclose(
        out["weight_cd"], torch.tensor(0.5)
    )


def test_learned_short_training_beats_ip_basic(depth_data, tmp_path):
    """40 steps (batch 2, 64x128 crops, 4-32 channels) on 12 frames, scored on 4 unseen ones."""
    from aydiv_stages.depth.learned import LearnedConfig, LearnedDepth

    from aydiv_cli.console import Output
    from aydiv_cli.depth.train import train_depth

    sets = ["steps=40", "batch_size=2", "lr=0.002", "network.channels=[4,8,16,32]"]
    loaded = loader.load(str(depth_data["preset"]), [f"depth.train.{s}" for s in sets])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the shared test machine: no oversubscription
    try:
        summary = train_depth(
            loaded, depth_data["cache"]["train"], tmp_path / "run", Output(True), "cpu"
        )
    finally:
        torch.set_num_threads(threads)
    assert summary["step"] == 40 and summary["supervision"] == "dense"
    stage = LearnedDepth(LearnedConfig(checkpoint=summary["checkpoint"]))
    cfg = loaded.preset.depth.method.config
    maxd = loaded.preset.depth.eval.max_depth
    images = _synth_images(depth_data["cache"], "val", 4)
    ipb = _rmse([(ip_basic(s, cfg), g) for _, _, s, g in images], maxd)
    learned = _rmse([(stage.complete(s, c.decode()), g) for _, c, s, g in images], maxd)
    print(f"RMSE mm, 4 val frames: ip_basic {ipb:.0f}, learned after 40 steps {learned:.0f}")
    assert learned < ipb  # measured: 1038 vs 990


@pytest.mark.slow
def test_learned_preset_budget_beats_ip_basic_clearly(tmp_path):
    """The synth-tiny preset's own budget (600 steps, about 2 CPU minutes), its val split."""
    from aydiv_cli.console import Output
    from aydiv_cli.convert import ensure_split
    from aydiv_cli.depth.evaluate import evaluate_depth
    from aydiv_cli.depth.maps import make_stage
    from aydiv_cli.depth.train import train_depth

    torch.set_num_threads(1)
    out = Output(True)
    cache = tmp_path / "cache"
    loaded = loader.load("synth-tiny")
    train = ensure_split(loaded, cache, "train", out)
    summary = train_depth(loaded, train, tmp_path / "run", out, "cpu")
    ipb = evaluate_depth(loaded, cache, "val", out, make_stage(loaded))
    learned_preset = loader.load(
        "synth-tiny",
        ["depth.method.name=learned", f"depth.method.config.checkpoint={summary['checkpoint']}"],
    )
    learned = evaluate_depth(learned_preset, cache, "val", out, make_stage(learned_preset))
    a, b = ipb["overall"]["rmse_mm"], learned["overall"]["rmse_mm"]
    print(f"synth-tiny val RMSE mm: ip_basic {a:.0f}, learned (600 steps) {b:.0f}")
    assert b < 0.75 * a  # measured: 955 vs 557
