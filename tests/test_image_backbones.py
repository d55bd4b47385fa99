"""Image backbone stages: gcfat, gcvit, swinv2, conv, none."""

from __future__ import annotations

import pytest
import torch
from pydantic import ValidationError

from aydiv_cli import registry
from aydiv_cli.contracts.image_backbone import ImageBackbone
from aydiv_cli.model.attention import WindowAttention
from aydiv_cli.model.image.common import TINY_CONFIGS, resize_to_grid
from aydiv_cli.model.image.gcvit import GlobalQuery, normalise_depth

DEPTH_USERS = {"gcfat": True, "gcvit": False, "swinv2": False, "conv": False}


def _build(name: str, **over) -> ImageBackbone:
    torch.manual_seed(0)
    return registry.create("image_backbone", name, {**TINY_CONFIGS[name], **over}).build()


def _inputs(n=2, h=128, w=256, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.randn(n, 3, h, w, generator=g)
    depth = torch.rand(n, 1, h, w, generator=g) * 60
    depth[torch.rand(n, 1, h, w, generator=g) < 0.9] = 0  # sparse, like projected LiDAR
    return images, depth


def test_all_registered():
    assert set(registry.names("image_backbone")) >= {"gcfat", "gcvit", "swinv2", "conv", "none"}
    assert registry.create("image_backbone", "none").build() is None


@pytest.mark.parametrize("name", ["gcfat", "gcvit", "swinv2", "conv"])
@pytest.mark.parametrize("out_stride", [4, 8])
def test_forward_backward_shapes_and_every_parameter_learns(name, out_stride):
    model = _build(name, out_stride=out_stride)
    assert isinstance(model, ImageBackbone)
    reported = (model.out_channels, model.stride, model.uses_depth)
    assert reported == (16, out_stride, DEPTH_USERS[name])
    images, depth = _inputs(h=64, w=128)
    y = model(images, depth)
    assert y.shape == (2, 16, 64 // out_stride, 128 // out_stride)
    assert torch.isfinite(y).all()
    y.square().mean().backward()
    dead = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead, f"parameters without gradient: {dead}"


@pytest.mark.parametrize("name", ["gcfat", "gcvit", "swinv2", "conv"])
def test_odd_input_sizes(name):
    model = _build(name).eval()
    images, depth = _inputs(1, 70, 98)
    with torch.no_grad():
        assert model(images, depth).shape == (1, 16, 70 // 4, 98 // 4)


def test_gcfat_depends_on_depth_and_others_do_not():
    images, depth = _inputs(seed=1)
    other = depth.clone()
    other[depth > 0] = depth[depth > 0] * 0.5 + 3.0
    for name, uses in DEPTH_USERS.items():
        model = _build(name).eval()
        with torch.no_grad():
            a, b = model(images, depth), model(images, other)
            c = model(images, torch.zeros_like(depth))
        if uses:
            # at initialisation attention is near-uniform (keys are small), so the effect of
            # the depth queries is small but far above float32 noise (~1e-6)
            assert (a - b).abs().max() > 2e-5, name
            assert (a - c).abs().max() > 1e-3, name
        else:
            assert torch.equal(a, b), name
            with torch.no_grad():
                assert torch.equal(model(images, None), a), name
    with pytest.raises(ValueError, match="depth"):
        _build("gcfat")(images, None)
    # a depth map of another size is resized to the image
    model = _build("gcfat").eval()
    with torch.no_grad():
        assert model(images, depth[..., ::2, ::2]).shape == (2, 16, 32, 64)


def test_gda_queries_come_from_depth_with_window_shapes():
    model = _build("gcfat", window=4).eval()
    queries, attn_q = [], []
    for m in model.modules():
        if isinstance(m, GlobalQuery):
            m.register_forward_hook(lambda mod, args, out: queries.append(out))
        if isinstance(m, WindowAttention) and m.global_query:
            m.register_forward_pre_hook(lambda mod, args: attn_q.append((args[0], args[2])))
    images, depth = _inputs(1)
    with torch.no_grad():
        model(images, depth)
    # stage maps 32x64 (stride 4) and 16x32 (stride 8): 8*16 and 4*8 windows of 4x4 tokens
    assert [q.shape for q in queries] == [(1, 2, 16, 8), (1, 2, 16, 16)]
    assert [w.shape[0] for w, _ in attn_q] == [128, 32]
    for (windows, q), qg in zip(attn_q, queries, strict=True):
        assert q.shape == (windows.shape[0], 2, 16, qg.shape[-1])
        assert torch.equal(q[-1], qg[0])


def test_normalise_depth():
    d = torch.tensor([[[[0.0, 0.5, 2.0, 80.0]]]])
    x = normalise_depth(d, "inverse", min_depth=1.0)
    torch.testing.assert_close(x[0, :, 0], torch.tensor([[0, 1, 0.5, 1 / 80], [0, 1, 1, 1.0]]))
    y = normalise_depth(d, "log", max_depth=80.0)
    assert y[0, 0, 0, 0] == 0 and abs(y[0, 0, 0, 3] - 1) < 1e-6


def test_resize_keeps_cell_centres():
    """A ramp u = input pixel column, sampled at the cell centres of stride 8 and stride 4."""

    def ramp(stride, w):
        return (stride * torch.arange(w) + (stride - 1) / 2).float().expand(1, 1, 2, w)

    up = resize_to_grid(ramp(8, 8), 8, 4, (2, 16))
    torch.testing.assert_close(up[..., 1:-1], ramp(4, 16)[..., 1:-1])  # interior: exact
    down = resize_to_grid(ramp(4, 16), 4, 8, (2, 8))
    torch.testing.assert_close(down, ramp(8, 8))


def test_config_validation():
    with pytest.raises(ValidationError, match="global"):
        registry.get("image_backbone", "gcfat").Config(depths=[1, 1])
    with pytest.raises(ValidationError, match="heads"):
        registry.get("image_backbone", "swinv2").Config(embed_dim=16, heads=3)
    with pytest.raises(ValidationError, match="out_stride"):
        registry.get("image_backbone", "conv").Config(depths=[2, 2], out_stride=16)
    with pytest.raises(ValidationError):
        registry.get("image_backbone", "conv").Config(window=7)  # conv has no attention


def test_paper_defaults():
    cfg = registry.get("image_backbone", "gcfat").Config()
    assert (cfg.embed_dim, cfg.heads, cfg.window, cfg.attn_drop) == (64, 8, 7, 0.3)
    assert cfg.dims() == [64, 128, 256, 512]
    for name in ("gcvit", "swinv2"):
        c = registry.get("image_backbone", name).Config()
        assert (c.embed_dim, c.heads, c.window, c.depths, c.out_channels, c.out_stride) == (
            64, 8, 7, [2, 2, 6, 2], 64, 4
        )  # fmt: skip
    torch.manual_seed(0)
    model = registry.create("image_backbone", "gcfat").build().eval()
    images, depth = _inputs(1, 64, 96)
    with torch.no_grad():
        y = model(images, depth)
    assert y.shape == (1, 64, 16, 24) and torch.isfinite(y).all()


def test_encode_cameras_runs_valid_cameras_only():
    from aydiv_cli.contracts.cameras import CameraBatch
    from aydiv_cli.model.image.common import encode_cameras

    model = _build("gcfat").eval()
    images, depth = _inputs(4, 64, 128, seed=3)
    cams = CameraBatch(
        images=images.view(2, 2, 3, 64, 128),
        depth=depth.view(2, 2, 1, 64, 128),
        K=torch.eye(3).expand(2, 2, 3, 3),
        dist=torch.zeros(2, 2, 5),
        T_cam_from_ego=torch.eye(4).expand(2, 2, 4, 4),
        image_size=torch.full((2, 2, 2), 64.0),
        valid=torch.tensor([[True, True], [True, False]]),
        T_aug_from_ego=torch.eye(4).expand(2, 4, 4),
    )
    with torch.no_grad():
        feats = encode_cameras(model, cams)
        ref = model(images[:3], depth[:3])
    assert feats.shape == (2, 2, 16, 16, 32)
    torch.testing.assert_close(feats.view(4, 16, 16, 32)[:3], ref, atol=1e-5, rtol=1e-5)
    assert torch.count_nonzero(feats[1, 1]) == 0
    cams.depth = None
    with pytest.raises(ValueError, match="depth"):
        encode_cameras(model, cams)
