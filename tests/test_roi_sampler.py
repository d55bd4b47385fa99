"""The RoI head's training sample (OpenPCDet's proposal target layer): foreground, hard and
easy background, and `model.roi_head.sampler.easy_bg` (uniform or by RPN score)."""

from __future__ import annotations

import pytest
import torch

from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

N_EMPTY = 120  # empty-space proposals, low RPN score


def _scene():
    """One GT car at x = 10; proposals: 4 on the car (IoU 1 after jitter), 2 next to it (hard
    background), 2 confident ones on a look-alike 30 m away (easy: no overlap with any box)
    and N_EMPTY weak empty-space ones."""
    gt = torch.tensor([[[10.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.0]]])
    on_car = gt[0].repeat(4, 1) + torch.tensor([0.05, 0, 0, 0, 0, 0, 0]) * torch.arange(4)[:, None]
    beside = gt[0].repeat(2, 1) + torch.tensor([[2.5, 0, 0, 0, 0, 0, 0], [-2.5, 0, 0, 0, 0, 0, 0]])
    lookalike = torch.tensor(
        [[40.0, 5.0, 0.8, 4.5, 2.0, 1.6, 0.0], [40.0, 8.0, 0.8, 4.5, 2.0, 1.6, 0.0]]
    )
    empty = torch.stack(
        [torch.tensor([60.0, -40.0 + i, 0.8, 4.5, 2.0, 1.6, 0.0]) for i in range(N_EMPTY)]
    )
    rois = torch.cat([on_car, beside, lookalike, empty])
    scores = torch.cat(
        [torch.full((6,), 0.8), torch.tensor([0.95, 0.9]), torch.full((N_EMPTY,), 0.1)]
    )
    k = rois.shape[0]
    proposals = {
        "rois": rois[None],
        "scores": scores[None],
        "labels": torch.zeros(1, k, dtype=torch.long),
        "valid": torch.ones(1, k, dtype=torch.bool),
    }
    return proposals, gt, torch.zeros(1, 1, dtype=torch.long)


def _head(easy_bg, *more):
    sets = (f"model.roi_head.sampler.easy_bg={easy_bg}", "model.roi_head.sampler.rois_per_image=16")
    return build_detector(loader.load("synth-tiny", [*sets, *more])).roi_head


def _lookalike_draws(easy_bg, trials=20):
    head = _head(easy_bg)
    proposals, gt, labels = _scene()
    draws = 0
    for seed in range(trials):
        torch.manual_seed(seed)
        t = head.sample_targets(proposals, gt, labels)
        draws += int((t["rois"][0, :, 0] == 40.0).sum())
        # the same split either way: the 5 foreground RoIs (4 proposals and the GT box, under
        # fg_fraction 0.5 of 16), 11 background: int(11 * 0.8) = 8 hard wanted, but at most
        # as many draws as there are hard RoIs (2), so 9 easy
        assert int(t["reg_valid"].sum()) == 5
        bg = t["iou"][0] < 0.55
        assert int(bg.sum()) == 11
        assert int(((t["iou"][0] >= 0.1) & bg).sum()) == 2
    return draws / trials


def test_score_mined_easy_background_always_shows_the_head_the_confident_lookalikes():
    # 9 easy draws a sample: by score the first two are the look-alike proposals, every time
    assert _lookalike_draws("score") == pytest.approx(2.0)
    # uniform: 9 draws among 122 easy RoIs, of which 2 are look-alikes: about 0.15 a sample
    assert _lookalike_draws("uniform") < 0.6


def test_score_mining_tops_up_uniformly_when_easy_background_is_short():
    head = _head("score", "model.roi_head.sampler.hard_bg_ratio=0.0")  # background: all easy
    proposals, gt, labels = _scene()
    keep = torch.zeros_like(proposals["valid"])
    keep[0, :8] = True  # no empty-space proposals: the 2 look-alikes are all the easy RoIs
    proposals["valid"] = keep
    t = head.sample_targets(proposals, gt, labels)
    bg = t["rois"][0][t["iou"][0] < 0.55]
    assert bg.shape[0] == 11
    # both look-alikes from the top-score draw, the other 9 repeats of them (uniform)
    assert bg[:2, 1].tolist() == [5.0, 8.0]  # best score first
    assert set(bg[:, 1].tolist()) == {5.0, 8.0}
