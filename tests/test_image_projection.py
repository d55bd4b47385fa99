"""Voxel -> camera projection and image-feature sampling (model/projection.py)."""

from __future__ import annotations

import math

import torch

from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.geometry.transforms import apply, make_transform, rotation_z
from aydiv_cli.model.projection import (
    neighbourhood_offsets,
    project_to_cameras,
    sample_image_features,
)

# ego x forward, y left, z up -> camera x right, y down, z forward
R_CAM_FROM_EGO = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=torch.float64)


def _camera(yaw: float, t=(0.0, 0.0, 0.0)) -> torch.Tensor:
    """T_cam_from_ego of a camera at ego position t looking along ego yaw."""
    R_ego_from_cam_body = rotation_z(torch.tensor(yaw, dtype=torch.float64))
    T_ego_from_body = make_transform(R_ego_from_cam_body, torch.tensor(t, dtype=torch.float64))
    T_body_from_ego = torch.linalg.inv(T_ego_from_body)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R_CAM_FROM_EGO
    return T @ T_body_from_ego


def _batch(aug: torch.Tensor | None = None, width=64, height=32) -> CameraBatch:
    """Two samples, two camera slots each (sample 1's second camera is padding)."""
    K = torch.tensor([[40.0, 0.0, 31.5], [0.0, 42.0, 15.5], [0.0, 0.0, 1.0]])
    Ks = K.expand(2, 2, 3, 3).clone()
    Ks[0, 1, 0, 0] = 30.0
    dist = torch.tensor([[[-0.2, 0.05, 0.001, -0.002, 0.01], [0.1, 0.0, 0.0, 0.0, 0.0]]] * 2)
    T = torch.stack(
        [
            torch.stack([_camera(0.0, (1.5, 0.0, 1.6)), _camera(math.pi / 2, (0.0, 0.5, 1.6))]),
            torch.stack([_camera(0.3, (1.0, 0.0, 1.5)), _camera(0.0)]),
        ]
    )
    T_aug = torch.eye(4, dtype=torch.float64).expand(2, 4, 4).clone() if aug is None else aug
    return CameraBatch(
        images=torch.zeros(2, 2, 3, height, width),
        depth=None,
        K=Ks,
        dist=dist.float(),
        T_cam_from_ego=T,
        image_size=torch.tensor([[[width, height], [width, height]]] * 2, dtype=torch.float32),
        valid=torch.tensor([[True, True], [True, False]]),
        T_aug_from_ego=T_aug,
    )


def _points(n=4000, seed=0):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([60.0, 60, 4])
    xyz -= torch.tensor([10.0, 30, 1])
    bidx = torch.randint(0, 2, (n,), generator=g)
    return xyz, bidx


def test_projection_matches_project_points_unaugmented():
    cams = _batch()
    xyz, bidx = _points()
    uv, depth, vis = project_to_cameras(xyz, bidx, cams)
    assert uv.shape == (4000, 2, 2) and depth.shape == vis.shape == (4000, 2)
    for b in range(2):
        sel = bidx == b
        ref_uv, ref_z, ref_ok = project_points(
            xyz[sel],
            cams.K[b].double(),
            cams.dist[b].double(),
            cams.T_cam_from_ego[b],
            cams.image_size[b, :, 0].double(),
            cams.image_size[b, :, 1].double(),
        )
        ref_ok = ref_ok & cams.valid[b][:, None]
        assert torch.equal(vis[sel], ref_ok.T)
        ok = ref_ok.T
        torch.testing.assert_close(uv[sel][ok], ref_uv.transpose(0, 1)[ok], atol=1e-9, rtol=0)
        torch.testing.assert_close(depth[sel][ok], ref_z.T[ok], atol=1e-9, rtol=0)
    # the padded camera sees nothing, real cameras see a fair share
    assert not vis[bidx == 1, 1].any()
    assert vis[:, 0].sum() > 200 and vis[bidx == 0, 1].sum() > 100


def test_projection_unchanged_by_augmentation():
    xyz, bidx = _points(seed=1)
    base_uv, base_z, base_vis = project_to_cameras(xyz, bidx, _batch())
    # per-sample global rotation + flip (y -> -y) + scaling + translation of the points
    augs = []
    for yaw, flip, s, t in [(0.7, True, 1.05, (0.3, -0.2, 0.1)), (-2.1, False, 0.93, (0, 0, 0))]:
        R = rotation_z(torch.tensor(yaw, dtype=torch.float64))
        F = torch.diag(torch.tensor([1.0, -1.0 if flip else 1.0, 1.0], dtype=torch.float64))
        augs.append(make_transform(s * R @ F, torch.tensor(t, dtype=torch.float64)))
    T_aug = torch.stack(augs)
    xyz_aug = apply(T_aug[bidx], xyz[:, None, :])[:, 0]
    assert (xyz_aug - xyz).abs().max() > 1.0  # the points really moved
    uv, z, vis = project_to_cameras(xyz_aug.float(), bidx, _batch(aug=T_aug))
    agree = (vis == base_vis).float().mean()
    assert agree > 0.999  # float32 input: a point on an image border may flip
    both = vis & base_vis
    assert both.sum() > 300
    torch.testing.assert_close(uv[both].double(), base_uv[both], atol=2e-3, rtol=0)
    torch.testing.assert_close(z[both].double(), base_z[both], atol=1e-4, rtol=0)
    # and the pixel sampled is the same: identical features from a random map
    feats = torch.randn(2, 2, 5, 8, 16)
    a = sample_image_features(feats, uv, vis & both, bidx, stride=4)
    b = sample_image_features(feats, base_uv.float(), base_vis & both, bidx, stride=4)
    torch.testing.assert_close(a, b, atol=1e-3, rtol=0)


def _hand_camera(width=64, height=32):
    K = torch.tensor([[100.0, 0, 32], [0, 100, 16], [0, 0, 1]])
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R_CAM_FROM_EGO
    return CameraBatch(
        images=torch.zeros(1, 1, 3, height, width),
        depth=None,
        K=K[None, None],
        dist=torch.zeros(1, 1, 5),
        T_cam_from_ego=T[None, None],
        image_size=torch.tensor([[[width, height]]], dtype=torch.float32),
        valid=torch.ones(1, 1, dtype=torch.bool),
        T_aug_from_ego=torch.eye(4, dtype=torch.float64)[None],
    )


def _ego_point_at(u, v, z=10.0):
    """The ego point that the hand camera (fx = fy = 100, c = (32, 16)) sees at (u, v)."""
    cx = (u - 32) / 100 * z
    cy = (v - 16) / 100 * z
    return [z, -cx, -cy]  # ego x = cam z, ego y = -cam x, ego z = -cam y


def test_known_point_samples_known_feature():
    cams = _hand_camera()
    # stride 4: cell (row 3, col 5) is centred at input pixel (4*5 + 1.5, 4*3 + 1.5)
    pts = torch.tensor(
        [_ego_point_at(21.5, 13.5), _ego_point_at(7, 3), _ego_point_at(200, 3), [-5.0, 0, 0]]
    )
    uv, depth, vis = project_to_cameras(pts, torch.zeros(4, dtype=torch.long), cams)
    torch.testing.assert_close(uv[:2, 0], torch.tensor([[21.5, 13.5], [7.0, 3.0]]))
    torch.testing.assert_close(depth[:2, 0], torch.tensor([10.0, 10.0]))
    assert vis[:, 0].tolist() == [True, True, False, False]  # right of the image; behind
    f4 = torch.randn(1, 1, 6, 8, 16)
    s = sample_image_features(f4, uv, vis, torch.zeros(4, dtype=torch.long), stride=4)
    assert s.shape == (4, 1, 1, 6)
    torch.testing.assert_close(s[0, 0, 0], f4[0, 0, :, 3, 5])
    assert torch.count_nonzero(s[2:]) == 0  # invisible points read exact zeros
    # stride 1: pixel (row 3, column 7) is centred at (7, 3)
    f1 = torch.randn(1, 1, 6, 32, 64)
    s1 = sample_image_features(f1, uv, vis, torch.zeros(4, dtype=torch.long), stride=1)
    torch.testing.assert_close(s1[1, 0, 0], f1[0, 0, :, 3, 7])
    # a 3x3 neighbourhood at the feature stride reads the 3x3 cells around (3, 5)
    off = neighbourhood_offsets(3, stride=4)
    s3 = sample_image_features(f4, uv[:1], vis[:1], torch.zeros(1, dtype=torch.long), 4, off)
    expect = f4[0, 0, :, 2:5, 4:7].permute(1, 2, 0).reshape(9, 6)
    torch.testing.assert_close(s3[0, 0], expect)
    # halfway between two cells is their mean (bilinear)
    mid = torch.tensor([[[21.5 + 2.0, 13.5]]])
    sm = sample_image_features(f4, mid, torch.ones(1, 1, dtype=torch.bool), torch.zeros(1), 4)
    torch.testing.assert_close(sm[0, 0, 0], (f4[0, 0, :, 3, 5] + f4[0, 0, :, 3, 6]) / 2)


def test_sampling_batches_and_gradients():
    feats = torch.randn(2, 2, 3, 4, 8, requires_grad=True)
    uv = torch.tensor([[[1.5, 1.5], [5.5, 9.5]], [[13.5, 5.5], [1.5, 1.5]], [[9.5, 13.5]] * 2])
    vis = torch.tensor([[True, True], [True, False], [True, True]])
    bidx = torch.tensor([1, 0, 1])
    s = sample_image_features(feats, uv, vis, bidx, stride=4)
    f = feats.detach()
    torch.testing.assert_close(s[0, 0, 0], f[1, 0, :, 0, 0])
    torch.testing.assert_close(s[0, 1, 0], f[1, 1, :, 2, 1])
    torch.testing.assert_close(s[1, 0, 0], f[0, 0, :, 1, 3])
    assert torch.count_nonzero(s[1, 1]) == 0
    torch.testing.assert_close(s[2, 1, 0], f[1, 1, :, 3, 2])
    s.sum().backward()
    assert feats.grad[1, 0, :, 0, 0].eq(1).all() and feats.grad[0, 1].eq(0).all()


def test_mean_over_cameras():
    from aydiv_cli.model.projection import mean_over_cameras

    s = torch.arange(12.0).view(2, 3, 1, 2)
    vis = torch.tensor([[True, False, True], [False, False, False]])
    out = mean_over_cameras(s, vis)
    torch.testing.assert_close(out[0, 0], (s[0, 0, 0] + s[0, 2, 0]) / 2)
    assert out.shape == (2, 1, 2) and torch.count_nonzero(out[1]) == 0
