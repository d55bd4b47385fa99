"""SFFA's closing MLP (the paper's MLP shared with the block after GDA): F + MLP(LN(F)) on the
attended features of the voxels a camera sees, switchable from the preset's fusion config."""

from __future__ import annotations

import torch
from test_sffa import _cameras, _sffa, _voxels

from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader


def test_mlp_follows_the_attention_and_unseen_voxels_stay_zero():
    plain, with_mlp = _sffa(mlp=False), _sffa()
    assert plain.mlp is None and with_mlp.mlp is not None
    assert with_mlp.mlp.fc1.out_features == 48  # 4 x out_channels 12
    with_mlp.load_state_dict(plain.state_dict(), strict=False)  # the attention's weights
    xyz, batch = _voxels()
    feats, image = torch.randn(6, 8), torch.randn(2, 2, 6, 8, 16)
    base, vis = plain(feats, xyz, batch, image, _cameras())
    out, vis2 = with_mlp(feats, xyz, batch, image, _cameras())
    assert torch.equal(vis, vis2)
    ref = base[vis] + with_mlp.mlp(with_mlp.mlp_norm(base[vis]))
    torch.testing.assert_close(out[vis], ref, atol=1e-6, rtol=1e-6)
    assert (out[vis] - base[vis]).abs().max() > 1e-3  # the MLP changes the features
    assert torch.count_nonzero(out[~vis]) == 0
    out.square().sum().backward()
    assert with_mlp.mlp.fc1.weight.grad.abs().sum() > 0


def test_switchable_from_the_preset():
    on = build_detector(loader.load("synth-tiny"))
    off = build_detector(loader.load("synth-tiny", ["model.fusion.config.mlp=false"]))
    assert on.fusion.mlp is not None and off.fusion.mlp is None
    c = 16  # synth-tiny's SFFA out_channels
    extra = on.parameter_counts()["fusion"] - off.parameter_counts()["fusion"]
    assert extra == 2 * c + (c * 4 * c + 4 * c) + (4 * c * c + c)  # LN, fc1, fc2


def test_zero_init_starts_as_zero_and_learns():
    """zero_init: F^SFFA is exactly zero at step 0 (fusion = the LiDAR-only detector), yet W_o
    gets a gradient, and one SGD step makes the features non-zero."""
    m = _sffa(zero_init=True)
    assert not m.out.weight.any() and not m.mlp.fc2.weight.any() and not m.mlp.fc2.bias.any()
    xyz, batch = _voxels()
    feats, image = torch.randn(6, 8), torch.randn(2, 2, 6, 8, 16)
    out, vis = m(feats, xyz, batch, image, _cameras())
    assert vis.sum() == 4 and torch.count_nonzero(out) == 0
    target = torch.randn_like(out)
    (out - target).square().sum().backward()
    assert m.out.weight.grad.abs().sum() > 0 and m.mlp.fc2.weight.grad.abs().sum() > 0
    assert m.q.weight.grad is None or not m.q.weight.grad.any()  # nothing upstream yet
    with torch.no_grad():
        for p in m.parameters():
            if p.grad is not None:
                p -= 1e-3 * p.grad
    out2, _ = m(feats, xyz, batch, image, _cameras())
    assert (out2[vis].abs().sum(1) > 0).all() and torch.count_nonzero(out2[~vis]) == 0
    assert (out2 - target).square().sum() < (out - target).square().sum()


def test_detach_image_stops_the_gradient_at_the_image_maps_only():
    """detach_image: the same F^SFFA, SFFA's own layers still learn, the image maps get none of
    SFFA's gradient (without it they do)."""
    torch.manual_seed(0)
    plain = _sffa()
    detached = _sffa(detach_image=True)
    detached.load_state_dict(plain.state_dict())
    xyz, batch = _voxels()
    feats = torch.randn(6, 8)
    outs, image_grads = {}, {}
    for name, m in (("plain", plain), ("detached", detached)):
        image = torch.randn(2, 2, 6, 8, 16, generator=torch.Generator().manual_seed(1))
        image.requires_grad_(True)
        outs[name], _ = m(feats, xyz, batch, image, _cameras())
        outs[name].square().sum().backward()
        assert m.q.weight.grad.abs().sum() > 0 and m.v.weight.grad.abs().sum() > 0
        assert m.out.weight.grad.abs().sum() > 0
        image_grads[name] = image.grad
    torch.testing.assert_close(outs["plain"], outs["detached"])
    assert image_grads["plain"].abs().sum() > 0
    assert image_grads["detached"] is None
