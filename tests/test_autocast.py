"""Mixed precision on the CPU (bfloat16 autocast), the dtype path CUDA float16 takes too:
RoI pooling, the sparse-conv boundary, float32 losses and boxes, and every stage (a covering
set of combinations) training two steps and predicting under autocast."""

from __future__ import annotations

import json
import math

import pytest
import torch

from aydiv_cli import registry
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.detector import LOSS_NAMES
from aydiv_cli.model.image.common import TINY_CONFIGS
from aydiv_cli.model.voxel_query import LevelFeatures, VoxelQueryPool
from aydiv_cli.preset import loader

pytestmark = pytest.mark.usefixtures("one_torch_thread")

BF16 = {"device_type": "cpu", "dtype": torch.bfloat16}

# every image backbone, fusion and RoI fusion at least once, and vga / concat with both
# image sources (F^SFFA and the camera maps): 6 of the 21 combinations
COMBOS = [
    ("none", "none", "none"),
    ("gcfat", "sffa", "vga"),
    ("gcvit", "sffa", "concat"),
    ("swinv2", "none", "vga"),
    ("conv", "none", "concat"),
    ("gcfat", "sffa", "none"),
]


def overrides(ib, fu, rf) -> list[str]:
    ov = [f"model.image_backbone.name={ib}", f"model.fusion.name={fu}",
          f"model.roi_fusion.name={rf}"]  # fmt: skip
    if ib != "none":  # no stochastic depth: with one frame it may drop a block's whole branch
        cfg = dict(TINY_CONFIGS[ib])
        if "drop_path" in registry.get("image_backbone", ib).Config.model_fields:
            cfg["drop_path"] = 0.0
        ov.append(f"model.image_backbone.config={json.dumps(cfg)}")
    return ov


@pytest.fixture(scope="module")
def frames():
    """One synth-tiny frame (the dtype paths do not depend on the batch size; a CUDA test
    batches two)."""
    src = loader.load("synth-tiny").preset.source.create("source")
    return list(src.frames("train", "00000", limit=2))[1:]


def toy_level(n=300, channels=8, seed=0) -> LevelFeatures:
    """A level of n random voxels (one sample) on a 16^3 grid of 0.5 m cells."""
    g = torch.Generator().manual_seed(seed)
    flat = torch.randperm(16**3, generator=g)[:n]
    zyx = torch.stack([flat // 256, (flat // 16) % 16, flat % 16], 1)
    idx = torch.cat([torch.zeros(n, 1, dtype=torch.long), zyx], 1).int()
    centers = (zyx.flip(1).float() + 0.5) * 0.5
    feats = torch.randn(n, channels, generator=g)
    return LevelFeatures(feats, idx, centers, (16, 16, 16), (1, 1, 1), (0.0, 0.0, 0.0),
                         (0.5, 0.5, 0.5), (0.0, 0.0, 0.0, 8.0, 8.0, 8.0))  # fmt: skip


def test_voxel_query_pooling_runs_under_autocast_and_matches_float32():
    """The RoI pooling step that failed ("Expected self.dtype to be equal to src.dtype")."""
    torch.manual_seed(0)
    level = toy_level()
    pool = VoxelQueryPool(8, [16, 16], (1, 1, 1), 0.8, 8).train()
    xyz = torch.rand(200, 3) * 8
    batch = torch.zeros(200, dtype=torch.long)
    ref = pool(level, xyz, batch)
    with torch.autocast(**BF16):
        out = pool(level, xyz, batch)
    assert out.shape == (200, 16) and out.dtype == torch.bfloat16
    assert torch.isfinite(out.float()).all()
    err = (out.detach().float() - ref.detach()).abs().max() / ref.detach().abs().max()
    assert float(err) < 0.05, float(err)
    out.float().sum().backward()
    for name, p in pool.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_sparse_convs_run_in_float32_on_the_cpu_under_autocast(frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny", overrides("none", "none", "none"))
    det = build_detector(loaded).eval()
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    with torch.no_grad():
        ref = det._features(batch)
        with torch.autocast(**BF16):
            amp = det._features(batch)
    for lvl, lf in ref["levels"].items():
        got = amp["levels"][lvl].features
        assert got.dtype == torch.float32  # spconv's CPU kernels: float32 in and out
        torch.testing.assert_close(got, lf.features, rtol=0, atol=0)  # exactly the same convs
    assert amp["bev"].dtype == torch.bfloat16  # the dense BEV convs do run in bfloat16
    err = (amp["bev"].float() - ref["bev"]).abs().max() / ref["bev"].abs().max()
    assert 0 < float(err) < 0.05


@pytest.mark.parametrize("combo", COMBOS, ids=["-".join(c) for c in COMBOS])
def test_every_stage_trains_two_steps_and_predicts_under_cpu_autocast(combo, frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny", overrides(*combo))
    det = build_detector(loaded)
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    opt = torch.optim.AdamW(det.parameters(), lr=1e-3)
    before = {n: p.detach().clone() for n, p in det.named_parameters()}
    det.train()
    for step in range(2):
        with torch.autocast(**BF16):
            out = det(batch)
        for k in (*LOSS_NAMES, "total"):
            assert out[k].dtype == torch.float32, k  # losses are computed in float32
            assert torch.isfinite(out[k]) and float(out[k].detach()) >= 0, (step, k)
        assert float(out["rpn_cls"].detach()) > 0 and float(out["rcnn_cls"].detach()) > 0
        opt.zero_grad(set_to_none=True)
        out["total"].backward()
        if step == 0:
            missing = [n for n, p in det.named_parameters()
                       if p.grad is None or not torch.isfinite(p.grad).all()
                       or not p.grad.abs().sum() > 0]  # fmt: skip
            assert not missing, f"{combo}: no finite gradient for {missing[:10]}"
        opt.step()
    assert all(torch.isfinite(p).all() for p in det.parameters())
    moved = [n for n, p in det.named_parameters() if not torch.equal(p, before[n])]
    assert len(moved) == len(before)
    det.eval()
    with torch.autocast(**BF16):
        preds = det.predict(batch)
    assert len(preds) == len(frames)
    cfg = det.cfg.roi_head
    for p in preds:
        n = p["boxes"].shape[0]
        assert p["boxes"].dtype == p["scores"].dtype == torch.float32  # decoded in float32
        assert p["boxes"].shape == (n, 7) and p["scores"].shape == (n,) and n <= cfg.max_detections
        assert torch.isfinite(p["boxes"]).all() and (p["boxes"][:, 3:6] > 0).all()
        assert (p["scores"] >= cfg.score_thresh).all() and (p["scores"] <= 1).all()
        assert ((p["labels"] >= 0) & (p["labels"] < 3)).all()
        assert (p["boxes"][:, 6] >= -math.pi).all() and (p["boxes"][:, 6] < math.pi).all()


def test_rpn_losses_under_autocast_stay_close_to_float32(frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny")
    det = build_detector(loaded).train()  # gcfat + sffa + vga
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    state = {k: v.clone() for k, v in det.state_dict().items()}
    torch.manual_seed(1)
    ref = det(batch)
    det.load_state_dict(state)  # (BatchNorm running stats moved)
    torch.manual_seed(1)
    with torch.autocast(**BF16):
        amp = det(batch)
    for k in ("rpn_cls", "rpn_box", "rpn_dir"):
        a, r = float(amp[k].detach()), float(ref[k].detach())
        assert abs(a - r) <= 0.05 * r + 1e-4, (k, a, r)


def test_float32_region_turns_autocast_off_and_casts_its_arguments():
    from aydiv_cli.model.precision import autocast_enabled, float32_region

    @float32_region
    def inner(a, named):
        return (a @ a).dtype, named["b"][0].dtype, autocast_enabled("cpu")

    x = torch.ones(3, 3, dtype=torch.bfloat16, requires_grad=True)
    with torch.autocast(**BF16):
        assert (x.float() @ x.float()).dtype == torch.bfloat16  # autocast is on out here
        assert inner(x, {"b": [x]}) == (torch.float32, torch.float32, False)
        assert autocast_enabled("cpu")
        y = float32_region(lambda t: (t * 2).sum())(x)
    y.backward()  # the gradient flows back through the cast
    assert y.dtype == torch.float32 and x.grad.dtype == torch.bfloat16
    assert torch.equal(x.grad.float(), torch.full((3, 3), 2.0))


@pytest.mark.parametrize(
    "amp, device, dtype, scaler",
    [(True, "cpu", torch.bfloat16, False), ("auto", "cpu", None, False),
     (False, "cpu", None, False), (True, "cuda", torch.float16, True),
     ("auto", "cuda", torch.float16, True), (False, "cuda", None, False)],
)  # fmt: skip
def test_train_amp_policy_per_device(amp, device, dtype, scaler):
    import warnings

    from aydiv_cli.model.amp import amp_policy

    policy = amp_policy(amp, device)
    assert policy.dtype == dtype and policy.enabled == (dtype is not None)
    assert policy.name == ("float32" if dtype is None else str(dtype)[6:])
    with warnings.catch_warnings():  # a CUDA GradScaler built without CUDA warns and disables
        warnings.simplefilter("ignore", UserWarning)
        assert (policy.grad_scaler() is not None) == scaler
