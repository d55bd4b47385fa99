"""The assembled detector on synth-tiny: every stage combination builds, runs forward and
backward with gradients reaching every parameter; VGA gates; predict; usage errors."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from trainkit import one_thread

from aydiv_cli import registry
from aydiv_cli.config.stage_spec import stage_values
from aydiv_cli.errors import UsageError
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector, build_model
from aydiv_cli.model.config import ModelConfig
from aydiv_cli.model.detector import LOSS_NAMES
from aydiv_cli.preset import loader

BACKBONES = ["gcfat", "gcvit", "swinv2", "conv"]
# toy sizes for the image backbones (the preset's gcfat config is dropped when the name changes);
# no stochastic depth: a dropped block would get no gradient by chance
_TOY_TRANSFORMER = (
    "{embed_dim: 8, depths: [1, 2], heads: 2, window: 4, out_channels: 16, drop_path: 0.0}"
)
TOY = {
    "gcvit": _TOY_TRANSFORMER,
    "swinv2": _TOY_TRANSFORMER,
    "conv": "{embed_dim: 8, depths: [1, 1], out_channels: 16}",
}


def combos():
    """(image_backbone, fusion, roi_fusion) combinations that make sense (21)."""
    out = [("none", "none", "none")]
    for ib in BACKBONES:
        out += [(ib, "sffa", rf) for rf in ("vga", "concat", "none")]
        out += [(ib, "none", rf) for rf in ("vga", "concat")]
    return out


def overrides(ib, fu, rf):
    ov = [
        f"model.image_backbone.name={ib}",
        f"model.fusion.name={fu}",
        f"model.roi_fusion.name={rf}",
    ]
    if ib in TOY:
        ov.append(f"model.image_backbone.config={TOY[ib]}")
    return ov


@pytest.fixture(autouse=True, scope="module")
def _one_thread_per_module():
    """Many small sparse-conv matmuls: one thread is faster than two on a shared machine."""
    with one_thread():
        yield


@pytest.fixture(scope="module")
def frames():
    src = loader.load("synth-tiny").preset.source.create("source")
    return list(src.frames("train", "00000", limit=3))[1:]


def run_step(combo, frames, extra=()):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny", overrides(*combo) + list(extra))
    det = build_detector(loaded)
    builder = SampleBuilder.for_preset(loaded)
    batch = collate([builder(f) for f in frames])
    det.train()
    out = det(batch)
    out["total"].backward()
    return det, batch, out


def check_step(combo, det, out):
    for k in LOSS_NAMES:
        assert torch.isfinite(out[k]) and float(out[k].detach()) >= 0, k
    torch.testing.assert_close(out["total"], sum(out[k] for k in LOSS_NAMES))
    assert float(out["rpn_cls"].detach()) > 0 and float(out["rcnn_cls"].detach()) > 0
    missing = [
        n for n, p in det.named_parameters()
        if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0
    ]  # fmt: skip
    assert not missing, f"{combo}: no gradient for {missing[:10]}"
    ib, fu, rf = combo
    counts = det.parameter_counts()
    assert (counts["image_backbone"] > 0) == (ib != "none")
    assert (counts["fusion"] > 0) == (fu == "sffa")
    assert (counts["roi_fusion"] > 0) == (rf != "none")
    assert sum(v for k, v in counts.items() if k != "total") == counts["total"]
    topo = det.topology()
    sffa = "sffa+camera" if det.cfg.roi_head.camera_grid else "sffa"
    assert topo["roi_head"]["image_mode"] == (
        None if rf == "none" else (sffa if fu == "sffa" else "camera")
    )
    if rf == "vga":
        assert "vga_gate_lidar" in out["stats"]


@pytest.mark.parametrize("combo", combos(), ids=["-".join(c) for c in combos()])
def test_every_combination_trains_with_gradients_everywhere(combo, frames):
    det, _, out = run_step(combo, frames)
    check_step(combo, det, out)


def test_combinations_cover_the_ablation_matrix():
    all_ = combos()
    assert len(all_) == len(set(all_)) == 21
    names = set(itertools.chain.from_iterable(all_))
    assert {"gcfat", "gcvit", "swinv2", "conv", "none", "sffa", "vga", "concat"} <= names


def test_vga_gates_lie_strictly_between_zero_and_one(frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny")  # the preset: gcfat + sffa + vga
    det = build_detector(loaded)
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    det.eval()
    with torch.no_grad():
        feats = det._features(batch)
        rois = batch.gt_boxes.clone()
        _, _, extras = det.roi_head(
            rois, feats["levels"], feats["sffa"], feats["image"], batch.cameras
        )
    g = extras["gates"]
    assert g.shape == (rois.shape[0] * rois.shape[1], det.roi_head.num_grid, 2)
    assert float(g.min()) > 0 and float(g.max()) < 1
    # the gates do differ between grid points (they are per point, not constants)
    assert float(g.std(dim=(0, 1)).min()) > 0


def test_camera_grid_adds_the_sampled_image_maps_beside_pooled_sffa(frames):
    """camera_grid: the VGA's image grid features are pooled F^SFFA followed by the image
    maps sampled at the grid points, both trained (gradients into the pool and GCFAT)."""
    combo = ("gcfat", "sffa", "vga")
    det, batch, out = run_step(combo, frames, ["model.roi_head.camera_grid=true"])
    check_step(combo, det, out)
    head = det.roi_head
    assert det.topology()["roi_head"]["image_mode"] == "sffa+camera"
    plain = head.image_pool.out_channels  # what the VGA reads without camera_grid
    assert head.image_grid_channels == plain + det.image_backbone.out_channels
    det.eval()
    with torch.no_grad():
        feats = det._features(batch)
        rois = batch.gt_boxes.clone()
        args = (rois, feats["levels"], feats["sffa"], feats["image"], batch.cameras)
        seen = []
        hook = head.roi_fusion.register_forward_hook(lambda m, i, o: seen.append(i[1]))
        head(*args)
        hook.remove()
    image = seen[0]
    assert image.shape == (rois.shape[0] * rois.shape[1], head.num_grid, head.image_grid_channels)
    # the camera part is non-zero for GT boxes in front of the camera
    assert float(image[..., plain:].abs().sum()) > 0


def test_detach_image_trains_the_image_backbone_through_the_camera_grid_only(frames):
    """detach_image + camera_grid: every parameter still gets a gradient (GCFAT's through the
    VGA's sampled maps); without camera_grid the image backbone would get none: refused."""
    combo = ("gcfat", "sffa", "vga")
    ov = ["model.fusion.config.detach_image=true", "model.roi_head.camera_grid=true"]
    det, _, out = run_step(combo, frames, ov)
    check_step(combo, det, out)
    with pytest.raises(UsageError, match="detach_image leaves the image backbone"):
        build_detector(loader.load("synth-tiny", overrides(*combo) + ov[:1]))


@pytest.mark.parametrize("seed", [0, 1])
def test_relu_features_attention_reaches_every_visible_voxel_at_initialisation(frames, seed):
    """The preset's detector on synth-tiny frames with SFFA's relu_features similarity: no
    visible voxel starts with zero attention (relu_dot: 86 % of them at seed 0, 4 % at 1)."""
    loaded = loader.load("synth-tiny", ["model.fusion.config.similarity=relu_features"])
    torch.manual_seed(seed)
    det = build_detector(loaded)
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    mass = []
    det.fusion.norm.register_forward_hook(lambda m, i, o: mass.append(i[0].abs().sum(-1)))
    det.eval()
    with torch.no_grad():
        det._features(batch)
    (m,) = mass
    assert m.numel() > 100 and int((m == 0).sum()) == 0


def test_predict_returns_boxes_labels_scores_per_frame(frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny")
    det = build_detector(loaded)
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    det.eval()
    preds = det(batch)  # eval mode: forward is predict
    assert len(preds) == 2
    cfg = det.cfg.roi_head
    for p in preds:
        n = p["boxes"].shape[0]
        assert (
            p["boxes"].shape == (n, 7) and p["labels"].shape == (n,) and p["scores"].shape == (n,)
        )
        assert n <= cfg.max_detections and torch.isfinite(p["boxes"]).all()
        assert ((p["labels"] >= 0) & (p["labels"] < 3)).all()
        assert (p["scores"] >= cfg.score_thresh).all() and (p["scores"] <= 1).all()
        assert torch.equal(p["scores"], p["scores"].sort(descending=True).values)
        assert (p["boxes"][:, 6] >= -math.pi).all() and (p["boxes"][:, 6] < math.pi).all()


@pytest.mark.parametrize(
    "combo, message",
    [
        (("none", "none", "vga"), "needs an image_backbone"),
        (("none", "sffa", "none"), "needs an image_backbone"),
        (("conv", "none", "none"), "is unused"),
    ],
)
def test_combinations_that_make_no_sense_are_usage_errors(combo, message):
    with pytest.raises(UsageError, match=message):
        build_detector(loader.load("synth-tiny", overrides(*combo)))


def test_missing_anchor_class_is_a_usage_error():
    with pytest.raises(UsageError, match="no anchor for class"):
        build_detector(loader.load("synth-tiny", ["dataset.classes=[VEHICLE, TRAM]"]))


def model_section(name: str) -> ModelConfig:
    """A preset's validated model section (without its source stage, which may live in
    another issue's plugin), each stage config validated by its stage."""
    m = ModelConfig.model_validate(loader.load_raw(name)["model"])
    for _, kind, spec in stage_values(m):
        spec.config = registry.get(kind, spec.name).Config.model_validate(spec.config)
    return m


def test_model_sections_of_the_presets():
    for name in ("synth", "synth-tiny"):
        assert loader.load(name).preset.model is not None
    w = model_section("waymo")
    det = build_model(w, ["VEHICLE", "PEDESTRIAN", "CYCLIST"])
    topo = det.topology()
    assert topo["voxel_grid_zyx"] == [41, 1504, 1504] and topo["backbone3d"]["out_channels"] == 256
    assert topo["bev"]["stride"] == 8 and topo["fusion"]["level"] == 4
    assert w.voxel.voxel_size == (0.1, 0.1, 0.15)
    assert w.voxel.point_range == (-75.2, -75.2, -2.0, 75.2, 75.2, 4.0)
    assert w.backbone3d.channels == [16, 32, 64, 64]
    assert w.roi_head.grid_size == 6 and w.roi_head.sampler.rois_per_image == 128
    assert w.roi_head.sampler.fg_fraction == 0.5 and w.roi_head.nms_iou == 0.1
    assert (w.rpn.test.iou, w.rpn.test.post_max) == (0.7, 100)
    ib = w.image_backbone.config
    assert (ib.heads, ib.embed_dim, ib.window, ib.attn_drop) == (8, 64, 7, 0.3)
    assert w.fusion.name == "sffa" and w.fusion.config.heads == 1
    assert w.roi_fusion.name == "vga" and w.roi_fusion.config.filters == 64


def test_fusion_to_bev_switch_widens_the_conv_after_the_fusion_level():
    on = build_detector(loader.load("synth-tiny"))
    off = build_detector(loader.load("synth-tiny", ["model.fusion_to_bev=false"]))
    w_on = on.backbone3d.conv_out[0].weight
    w_off = off.backbone3d.conv_out[0].weight
    c4, c_sffa = on.backbone3d.level_channels[3], on.fusion.out_channels
    # spconv weights are (out, k..., in): the input grows by the F^SFFA channels
    assert w_off.shape[-1] == c4 and w_on.shape[-1] == c4 + c_sffa
    assert off.topology()["fusion"]["to_bev"] is False


def test_fusion_only_in_the_roi_head_trains(frames):
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny", ["model.fusion_to_bev=false"])
    det = build_detector(loaded)
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
    det.train()
    out = det(batch)
    out["total"].backward()
    check_step(("gcfat", "sffa", "vga"), det, out)
