"""SFFA fusion stage (stages/fusion/sffa.py) and `fusion: none`."""

from __future__ import annotations

import math

import pytest
import torch
from aydiv_stages.fusion.sffa import SFFA, RMSNorm

from aydiv_cli import registry
from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.contracts.fusion import Fusion
from aydiv_cli.geometry.transforms import apply, make_transform, rotation_z

R_CAM_FROM_EGO = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=torch.float64)


def _cam(yaw: float) -> torch.Tensor:
    """T_cam_from_ego of a camera at the ego origin looking along ego yaw."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R_CAM_FROM_EGO @ rotation_z(torch.tensor(-yaw, dtype=torch.float64))
    return T


def _cameras(T_aug=None, width=64, height=32) -> CameraBatch:
    """Two samples; sample 0 has a front and a left camera, sample 1 a front one (+ padding)."""
    K = torch.tensor([[30.0, 0, 31.5], [0, 30, 15.5], [0, 0, 1]]).expand(2, 2, 3, 3)
    T = torch.stack([torch.stack([_cam(0.0), _cam(math.pi / 2)])] * 2)
    return CameraBatch(
        images=torch.zeros(2, 2, 3, height, width),
        depth=None,
        K=K.clone(),
        dist=torch.zeros(2, 2, 5),
        T_cam_from_ego=T,
        image_size=torch.tensor([[[width, height]] * 2] * 2, dtype=torch.float32),
        valid=torch.tensor([[True, True], [True, False]]),
        T_aug_from_ego=torch.eye(4, dtype=torch.float64).expand(2, 4, 4).clone()
        if T_aug is None
        else T_aug,
    )


def _voxels():
    xyz = torch.tensor(
        [
            [10.0, 0.0, 0.0],  # sample 0: front camera
            [0.0, 10.0, 0.5],  # sample 0: left camera only
            [-10.0, 0.0, 0.0],  # sample 0: behind, nobody sees it
            [10.0, 1.0, -0.5],  # sample 1: front camera
            [0.0, 10.0, 0.0],  # sample 1: left camera is padding -> unseen
            [8.0, -3.0, 0.2],  # sample 0: front camera
        ]
    )
    batch = torch.tensor([0, 0, 0, 1, 1, 0])
    return xyz, batch


def _sffa(**cfg) -> SFFA:
    torch.manual_seed(0)
    stage = registry.create("fusion", "sffa", {"dim": 16, "out_channels": 12, **cfg})
    return stage.build(voxel_channels=8, image_channels=6, image_stride=4)


def test_registered_and_none():
    assert set(registry.names("fusion")) >= {"sffa", "none"}
    assert registry.create("fusion", "none").build(8, 6, 4) is None
    cfg = registry.get("fusion", "sffa").Config()
    assert (cfg.heads, cfg.neighbourhood, cfg.out_channels) == (1, 3, 64)
    m = _sffa()
    assert isinstance(m, Fusion) and m.out_channels == 12 and m.voxel_level == 4


def test_unseen_voxels_get_exact_zeros_and_gradients_flow():
    m = _sffa()
    xyz, batch = _voxels()
    feats = torch.randn(6, 8, requires_grad=True)
    image = torch.randn(2, 2, 6, 8, 16, requires_grad=True)
    out, visible = m(feats, xyz, batch, image, _cameras())
    assert out.shape == (6, 12) and visible.dtype == torch.bool
    assert visible.tolist() == [True, True, False, True, False, True]
    assert torch.count_nonzero(out[~visible]) == 0
    assert (out[visible].abs().sum(1) > 0).all()
    out.square().sum().backward()
    assert feats.grad[visible].abs().sum(1).gt(0).all()
    assert torch.count_nonzero(feats.grad[~visible]) == 0
    assert image.grad.abs().sum() > 0
    assert torch.count_nonzero(image.grad[1, 1]) == 0  # the padded camera is never read
    dead = [n for n, p in m.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead, dead


def test_only_cameras_that_see_a_voxel_contribute():
    m = _sffa()
    xyz, batch = _voxels()
    feats = torch.randn(6, 8)
    image = torch.randn(2, 2, 6, 8, 16)
    base, _ = m(feats, xyz, batch, image, _cameras())
    other = image.clone()
    other[0, 1] = torch.randn(6, 8, 16)  # sample 0's left camera
    out, _ = m(feats, xyz, batch, other, _cameras())
    front_only = torch.tensor([0, 3, 5])
    torch.testing.assert_close(out[front_only], base[front_only], atol=0, rtol=0)
    assert not torch.allclose(out[1], base[1])
    # the padded camera slot of sample 1 is never read either
    other[1, 1] = torch.randn(6, 8, 16)
    torch.testing.assert_close(m(feats, xyz, batch, other, _cameras())[0][3], base[3])


def test_matches_the_formula_for_one_sample():
    """neighbourhood 1: F = W_o RMSNorm(ReLU(q k / sqrt(d)) v) with k, v the pixel's feature."""
    m = _sffa(neighbourhood=1, mlp=False)
    xyz = torch.tensor([[10.0, 0.0, 0.0]])  # projects to (31.5, 15.5): between cells 7, 8 / 3, 4
    feats = torch.randn(1, 8)
    image = torch.randn(2, 2, 6, 8, 16)
    f = image[0, 0, :, 3:5, 7:9].mean((1, 2))  # bilinear at the 2x2 cell corner
    with torch.no_grad():
        m.q.bias.zero_()  # q(-x) = -q(x): one sign of the voxel feature passes the ReLU
    for sign in (1.0, -1.0):
        x = sign * feats
        out, vis = m(x, xyz, torch.zeros(1, dtype=torch.long), image, _cameras())
        q, k, v = m.q(x[0]), m.k(f) + m.pos[0], m.v(f)
        a = torch.relu(q @ k / math.sqrt(16))
        torch.testing.assert_close(out[0], m.out(m.norm(a * v)), atol=1e-5, rtol=1e-5)
        assert vis.item()
        if a == 0:  # switched off by the ReLU: the image part is exactly zero
            assert torch.count_nonzero(out) == 0
        else:
            assert out.abs().sum() > 0.1


def test_augmentation_does_not_change_the_features():
    m = _sffa()
    xyz, batch = _voxels()
    feats = torch.randn(6, 8)
    image = torch.randn(2, 2, 6, 8, 16)
    base, vis = m(feats, xyz, batch, image, _cameras())
    R = rotation_z(torch.tensor(0.9, dtype=torch.float64))
    flip = torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))
    T_aug = torch.stack(
        [
            make_transform(1.1 * R @ flip, torch.tensor([0.5, -0.3, 0.1], dtype=torch.float64)),
            make_transform(0.95 * R.T, torch.zeros(3, dtype=torch.float64)),
        ]
    )
    xyz_aug = apply(T_aug[batch], xyz.double()[:, None])[:, 0].float()
    out, vis_aug = m(feats, xyz_aug, batch, image, _cameras(T_aug))
    assert torch.equal(vis, vis_aug)
    torch.testing.assert_close(out, base, atol=1e-4, rtol=1e-4)


def test_sum_normalisation_and_rmsnorm():
    m = _sffa(normalize="sum", heads=2)
    xyz, batch = _voxels()
    out, vis = m(torch.randn(6, 8), xyz, batch, torch.randn(2, 2, 6, 8, 16), _cameras())
    assert torch.isfinite(out).all() and torch.count_nonzero(out[~vis]) == 0
    n = RMSNorm(4)
    x = torch.tensor([[3.0, -3.0, 3.0, -3.0], [0.0, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(n(x), torch.tensor([[1.0, -1, 1, -1], [0, 0, 0, 0]]), atol=1e-6,
                               rtol=0)  # fmt: skip
    # no voxel at all
    out, vis = m(torch.zeros(0, 8), torch.zeros(0, 3), torch.zeros(0, dtype=torch.long),
                 torch.randn(2, 2, 6, 8, 16), _cameras())  # fmt: skip
    assert out.shape == (0, 12) and vis.shape == (0,)


def test_the_fusion_level_comes_from_the_stage_config():
    from aydiv_cli.errors import UsageError
    from aydiv_cli.model.build import fusion_level
    from aydiv_cli.preset import loader

    assert registry.create("fusion", "sffa").config.voxel_level == 4
    level = lambda *s: fusion_level(loader.load("synth-tiny", list(s)).preset.model)  # noqa: E731
    assert level("model.fusion.config.voxel_level=3") == 3
    assert level("model.fusion.name=none", "model.roi_fusion.name=vga") == 4  # no voxel_level
    with pytest.raises(UsageError, match="voxel_level must be 1..4, got 5"):
        level("model.fusion.config.voxel_level=5")


@pytest.mark.parametrize("similarity", ["relu_dot", "relu_features"])
def test_matches_a_direct_implementation_with_heads_and_neighbourhoods(similarity):
    """Projected keys / values per sample, attention per head: the same numbers; relu_dot
    a_j = ReLU(q.k_j / sqrt(d)), relu_features a_j = ReLU(q).ReLU(k_j) / sqrt(d)."""
    from aydiv_cli.model.projection import project_to_cameras, sample_image_features

    m = _sffa(heads=2, neighbourhood=3, spacing=0.7, mlp=False, similarity=similarity)
    xyz, batch = _voxels()
    feats, image, cams = torch.randn(6, 8), torch.randn(2, 2, 6, 8, 16), _cameras()
    out, vis = m(feats, xyz, batch, image, cams)
    uv, _, seen = project_to_cameras(xyz, batch, cams)
    s = sample_image_features(image, uv, seen, batch, 4, m.offsets)  # (6, 2, 9, 6)
    pix = uv[:, :, None] + m.offsets
    inside = ((pix >= -0.5) & (pix < torch.tensor([63.5, 31.5]))).all(-1) & seen[:, :, None]
    k = (m.k(s) + m.pos).view(6, 18, 2, 8)
    v = m.v(s).view(6, 18, 2, 8)
    q = m.q(feats).view(6, 1, 2, 8)
    if similarity == "relu_dot":
        a = torch.relu((q * k).sum(-1) / math.sqrt(8))
    else:
        a = (q.relu() * k.relu()).sum(-1) / math.sqrt(8)
    a = a * inside.view(6, 18, 1)  # (6, 18, 2)
    ref = m.out(m.norm((a[..., None] * v).sum(1).reshape(6, 16))) * vis[:, None]
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    assert inside[vis].float().mean() < 1  # some neighbourhood samples fell off an image


def test_relu_dot_can_silence_a_voxel_that_relu_features_keeps():
    """Neighbouring keys share the sign of q.k: with the query's sign flipped relu_dot gives
    exactly zero features and no gradient to the image; relu_features still attends."""
    xyz = torch.tensor([[10.0, 0.0, 0.0]])
    image = torch.randn(2, 2, 6, 1, 1).expand(2, 2, 6, 8, 16)  # one patch: the keys agree
    base = torch.randn(1, 8)
    silenced = {}
    for sim in ("relu_dot", "relu_features"):
        m = _sffa(mlp=False, similarity=sim)
        with torch.no_grad():
            m.q.bias.zero_()
            m.pos.zero_()
            m.k.bias.zero_()
        outs = []
        for sign in (1.0, -1.0):
            img = image.clone().requires_grad_(True)
            out, _ = m(sign * base, xyz, torch.zeros(1, dtype=torch.long), img, _cameras())
            out.sum().backward()
            outs.append((float(out.abs().sum()), float(img.grad.abs().sum())))
        silenced[sim] = [o == 0 and g == 0 for o, g in outs]
    # q(-x) = -q(x) with the biases at zero: q.k_j changes sign for every key at once, so
    # one of the two signs silences relu_dot
    assert any(silenced["relu_dot"]) and not all(silenced["relu_dot"])
    assert not any(silenced["relu_features"])
