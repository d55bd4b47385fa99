"""The final detection score: the RoI confidence alone (Voxel R-CNN) or its geometric blend
with the RPN's score (`model.roi_head.rpn_score_weight`)."""

from __future__ import annotations

import pytest
import torch

from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader


def _proposals():
    """Three proposals 10 m apart (no NMS interaction), with RPN scores 0.9, 0.4, 0.2."""
    rois = torch.tensor(
        [
            [5.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.1],
            [15.0, 0.0, 0.8, 4.5, 2.0, 1.6, 0.2],
            [25.0, 0.0, 0.9, 0.8, 0.8, 1.7, 0.0],
        ]  # fmt: skip
    )[None]
    return {
        "rois": rois,
        "scores": torch.tensor([[0.9, 0.4, 0.2]]),
        "labels": torch.tensor([[0, 0, 1]]),
        "valid": torch.ones(1, 3, dtype=torch.bool),
    }


def _head(weight):
    """synth-tiny's RoI head scoring with `rpn_score_weight` = weight, no score threshold."""
    det = build_detector(loader.load("synth-tiny", [f"model.roi_head.rpn_score_weight={weight}"]))
    head = det.roi_head
    head.cfg = head.cfg.model_copy(update={"score_thresh": 0.0})
    return head


@pytest.mark.parametrize("weight", [0.0, 0.3, 0.5, 1.0])
def test_final_score_blends_roi_confidence_with_the_rpn_score(weight):
    head = _head(weight)
    cls = torch.tensor([[2.0, -1.0, 0.5]])
    reg = torch.zeros(1, 3, 7)
    (out,) = head.postprocess(cls, reg, _proposals())
    expected = torch.sigmoid(cls[0]) ** (1 - weight) * torch.tensor([0.9, 0.4, 0.2]) ** weight
    order = expected.argsort(descending=True)
    torch.testing.assert_close(out["scores"], expected[order])
    torch.testing.assert_close(out["labels"], torch.tensor([0, 0, 1])[order])
    # zero residuals: the refined box is the proposal itself
    torch.testing.assert_close(out["boxes"][:, :6], _proposals()["rois"][0, order, :6])


def test_blend_changes_the_ranking_where_the_two_stages_disagree():
    """A confident RoI on a weak proposal falls below a fair RoI on a strong one."""
    cls = torch.tensor([[0.0, 1.5, -5.0]])  # RoI: 0.5, 0.82, ~0
    props = _proposals()
    ranks = {}
    for weight in (0.0, 0.7):
        (out,) = _head(weight).postprocess(cls, torch.zeros(1, 3, 7), props)
        ranks[weight] = out["boxes"][:, 0].tolist()
    assert ranks[0.0][:2] == [15.0, 5.0]
    assert ranks[0.7][:2] == [5.0, 15.0]
