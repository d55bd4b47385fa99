"""Samples and batches: classes, image / K / depth resizing, augmentation and projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from aydiv_cli.geometry import count_points_in_boxes, project_points
from aydiv_cli.model.batch import (
    SampleBuilder,
    collate,
    fit_size,
    global_transform,
    resize_depth,
    scale_intrinsics,
)
from aydiv_cli.model.projection import project_to_cameras, sample_image_at_points
from aydiv_cli.preset import loader


@pytest.fixture(scope="module")
def tiny():
    loaded = loader.load("synth-tiny")
    src = loaded.preset.source.create("source")
    frames = list(src.frames("train", "00000", limit=3))
    return loaded, frames


def test_fit_size_and_scaled_intrinsics_agree_with_resizing():
    assert fit_size(1920, 1280, 960, 640) == (960, 640)
    assert fit_size(1920, 886, 960, 640) == (960, 443)
    assert fit_size(256, 128, 512, 512) == (512, 256)
    K = np.array([[1000.0, 0, 959.5], [0, 1000.0, 639.5], [0, 0, 1]])
    K2 = scale_intrinsics(K, 0.5, 0.5)
    pts = torch.tensor([[10.0, 1.0, -0.5], [20.0, -3.0, 1.0]], dtype=torch.float64)
    T = torch.tensor(
        [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=torch.float64
    )
    uv, _, ok = project_points(pts, torch.tensor(K), None, T, 1920, 1280)
    uv2, _, ok2 = project_points(pts, torch.tensor(K2), None, T, 960, 640)
    assert ok.all() and ok2.all()
    # pixel centres at integers: u' = (u + 0.5) * s - 0.5
    torch.testing.assert_close(uv2, (uv + 0.5) * 0.5 - 0.5)


def test_resize_depth_min_pools_when_shrinking_and_never_blurs():
    d = np.zeros((4, 4), np.float32)
    d[0, 0], d[0, 1], d[1, 1] = 10.0, 5.0, 7.0  # three hits in the top-left 2x2 block
    d[3, 3] = 20.0
    small = resize_depth(d, 2, 2)
    assert small.tolist() == [[5.0, 0.0], [0.0, 20.0]]
    big = resize_depth(small, 4, 4)
    assert set(np.unique(big).tolist()) <= {0.0, 5.0, 20.0}  # nearest: no new depth values
    assert big[0, 0] == 5.0 and big[3, 3] == 20.0


@pytest.mark.parametrize("size", [(8, 4), (4, 2), (16, 2), (6, 3), (5, 4)])
def test_resize_depth_is_the_min_of_the_valid_depths_each_pixel_covers(size):
    """Whole-number factors (block reduction) and fractional ones (scatter) give the same
    map as taking, per output pixel, the least valid depth of the input pixels whose
    centres fall in it."""
    rng = np.random.default_rng(3)
    d = rng.uniform(1.0, 80.0, (8, 16)).astype(np.float32)
    d[rng.random(d.shape) < 0.6] = 0.0
    width, height = size
    want = np.full((height, width), np.inf, np.float32)
    for v, u in zip(*np.nonzero(d), strict=True):
        tv, tu = int((v + 0.5) * height / 8), int((u + 0.5) * width / 16)
        want[tv, tu] = min(want[tv, tu], d[v, u])
    want[np.isinf(want)] = 0.0
    got = resize_depth(d, width, height)
    assert got.dtype == np.float32 and np.array_equal(got, want)


def test_samples_keep_labelled_boxes_and_collate_pads(tiny):
    loaded, frames = tiny
    builder = SampleBuilder.for_preset(loaded.preset)
    assert builder.images and builder.depth  # the synth-tiny model uses GCFAT (depth)
    samples = [builder(f) for f in frames]
    for f, s in zip(frames, samples, strict=True):
        labelled = np.array([lb is not None for lb in f.boxes.label])
        assert len(s.boxes) == labelled.sum()  # label None (distractors): background, dropped
        names = [loaded.preset.dataset.classes[i] for i in s.labels]
        assert names == list(f.boxes.label[labelled])
    batch = collate(samples)
    b, m = batch.gt_boxes.shape[:2]
    assert b == 3 and m == max(len(s.boxes) for s in samples)
    assert (batch.gt_labels[0] == -1).all()  # frame 0 holds only a distractor
    assert batch.points.shape[1] == 5 and set(batch.points[:, 0].long().tolist()) == {0, 1, 2}
    cams = batch.cameras
    assert cams.images.shape == (3, 1, 3, 128, 256) and cams.depth.shape == (3, 1, 1, 128, 256)
    assert cams.valid.all() and torch.equal(
        cams.T_aug_from_ego, torch.eye(4).expand(3, 4, 4).double()
    )
    assert float((cams.depth > 0).float().mean()) > 0.02  # sparse LiDAR depth is there
    # LiDAR-only builder: no cameras at all
    lidar = SampleBuilder(
        loaded.preset.dataset.classes, loaded.preset.model, images=False, depth=False
    )
    assert collate([lidar(frames[1])]).cameras is None


def test_augmentation_moves_points_and_boxes_together(tiny):
    loaded, frames = tiny
    builder = SampleBuilder(
        loaded.preset.dataset.classes, loaded.preset.model, images=False, depth=False
    )
    s = builder(frames[1])
    T = global_transform(rotation=0.7, flip_y=True, scale=1.1, translation=(0.5, -1.0, 0.2))
    a = s.augmented(T)
    np.testing.assert_allclose(a.T_aug_from_ego, T)
    n0 = count_points_in_boxes(
        torch.from_numpy(s.points[:, :3]).double(), torch.from_numpy(s.boxes)
    )
    n1 = count_points_in_boxes(
        torch.from_numpy(a.points[:, :3]).double(), torch.from_numpy(a.boxes)
    )
    assert torch.equal(n0, n1) and int(n0.min()) > 0
    np.testing.assert_allclose(a.boxes[:, 3:6], s.boxes[:, 3:6] * 1.1)
    # flip then rotate: yaw -> -yaw + 0.7
    d = (a.boxes[:, 6] - (-s.boxes[:, 6] + 0.7) + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(d).max() < 1e-9
    twice = a.augmented(global_transform(rotation=-0.2))
    np.testing.assert_allclose(twice.T_aug_from_ego, global_transform(rotation=-0.2) @ T)
    with pytest.raises(ValueError):
        s.augmented(np.array([[1, 0, 0, 0], [0, 1, 0.3, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))


def test_projection_is_unchanged_by_augmentation(tiny):
    """A voxel centre (and an RoI grid point) samples the same pixel, and the same image
    features, with and without a global rotation + flip + scaling recorded in the batch."""
    loaded, frames = tiny
    builder = SampleBuilder.for_preset(loaded.preset)
    s = builder(frames[1])
    T = global_transform(rotation=-0.6, flip_y=True, scale=0.93, translation=(1.0, 2.0, 0.1))
    plain, aug = collate([s]), collate([s.augmented(T)])
    # voxel centres of the plain sample, and the same physical points after augmentation
    xyz = torch.from_numpy(s.points[:, :3]).double()
    xyz = xyz[xyz[:, 0] > 2][::3]
    xyz_aug = xyz @ torch.from_numpy(T[:3, :3]).T + torch.from_numpy(T[:3, 3])
    bidx = torch.zeros(len(xyz), dtype=torch.long)
    uv0, z0, v0 = project_to_cameras(xyz, bidx, plain.cameras)
    uv1, z1, v1 = project_to_cameras(xyz_aug, bidx, aug.cameras)
    assert int(v0.sum()) > 500 and torch.equal(v0, v1)
    torch.testing.assert_close(uv1[v0], uv0[v0], atol=1e-6, rtol=0)
    torch.testing.assert_close(z1[v0], z0[v0], atol=1e-6, rtol=0)
    # the RoI head's image sampling (fusion: none path) reads the same features
    feats = torch.randn(1, 1, 16, 32, 64, dtype=torch.float64)
    f0, s0 = sample_image_at_points(xyz, bidx, feats, plain.cameras, 4)
    f1, s1 = sample_image_at_points(xyz_aug, bidx, feats, aug.cameras, 4)
    assert torch.equal(s0, s1)
    torch.testing.assert_close(f0, f1, atol=1e-6, rtol=0)
    # without recording the augmentation the pixels would differ
    uv2, _, v2 = project_to_cameras(xyz_aug, bidx, plain.cameras)
    both = v0 & v2
    assert not both.any() or (uv2[both] - uv0[both]).abs().max() > 1.0


def test_depth_comes_from_the_depth_issue_api(tiny):
    """Sparse LiDAR depth by default; completed depth with the preset's depth stage; or the
    caller's own maps (e.g. from the depth cache), resized with the image."""
    from aydiv_cli.depth.maps import make_stage

    loaded, frames = tiny
    sparse = SampleBuilder.for_preset(loaded)(frames[1]).depth
    dense = SampleBuilder.for_preset(loaded, depth_stage=make_stage(loaded))(frames[1]).depth
    assert float((dense > 0).mean()) > 3 * float((sparse > 0).mean())
    cam = frames[1].cameras[0]
    maps = {cam.name: np.full((cam.height, cam.width), 7.5, np.float32)}
    given = SampleBuilder.for_preset(loaded)(frames[1], maps).depth
    assert np.all(given[0, 0] == 7.5)
