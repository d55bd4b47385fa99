"""Heading machinery, oracle tests: GT-derived targets fed through the decode return the GT yaw.

- RPN: residuals `box_coder.encode(gt, anchor)` and the direction bin
  `box_coder.direction_target(gt yaw)` as the head's outputs decode (`RPNHead.decode`) to the
  GT yaw for every positive anchor, in every quadrant and next to +-pi and the bin borders.
- RoI head: the canonical residual of the GT in its RoI (heading folded by pi into
  [-pi/2, pi/2]) decodes (`RoIHead.decode`) to the GT yaw when the RoI points within pi/2 of
  it, and to the GT yaw + pi when the RoI points backwards: the final direction is the
  proposal's, so the RPN's direction bin is what decides it. With the direction branch's logit
  (`model.roi_direction`) set from its target, the box returns to the GT yaw in both cases.
"""

from __future__ import annotations

import math

import pytest
import torch

from aydiv_cli.model import box_coder, roi_direction
from aydiv_cli.model.anchors import assign_anchors
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.roi_grid import to_canonical
from aydiv_cli.preset import loader

LIDAR_ONLY = [
    "model.image_backbone.name=none",
    "model.fusion.name=none",
    "model.roi_fusion.name=none",
]


def _angle_error(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi


def _test_yaws() -> torch.Tensor:
    """Yaws of every quadrant, next to +-pi, 0, +-pi/2 and the bin borders pi/4, -3pi/4."""
    edges = torch.tensor([-math.pi, -3 * math.pi / 4, -math.pi / 2, 0.0, math.pi / 4, math.pi / 2])
    near = (edges[:, None] + torch.tensor([-1e-3, 1e-3])[None]).flatten()
    grid = torch.linspace(-math.pi, math.pi, 37)[:-1] + 0.01
    return box_coder.wrap_angle(torch.cat([near, grid, torch.tensor([math.pi - 1e-4])]))


def _gt_boxes(yaws: torch.Tensor, x0: float = 6.0) -> torch.Tensor:
    """Vehicles in a row along x (10 m apart), one per yaw, inside synth-tiny's BEV range."""
    n = len(yaws)
    i = torch.arange(n, dtype=torch.float32)
    x = x0 + (i % 3) * 10.0
    y = -22.0 + (i // 3) * 4.0
    return torch.stack(
        [x, y, torch.full((n,), 0.8), torch.full((n,), 4.5), torch.full((n,), 1.9),
         torch.full((n,), 1.6), yaws.float()], -1,
    )  # fmt: skip


@pytest.mark.parametrize(
    "frame", [[], ["model.rpn.direction_frame=view", "model.rpn.dir_offset=1.5707963"]]
)
def test_rpn_oracle_targets_decode_to_the_gt_yaw(frame):
    det = build_detector(loader.load("synth-tiny", LIDAR_ONLY + frame))
    rpn = det.rpn
    cfg = rpn.cfg
    yaws = _test_yaws()
    checked = 0
    for part in yaws.split(12):  # 12 boxes per sample: 3 x 4 slots of the BEV range
        gt = _gt_boxes(part)
        h, w = 64, 40  # synth-tiny's BEV map: 51.2 / 0.8 by 32 / 0.8 cells
        anchor_set = rpn.anchor_gen(h, w, "cpu")
        anchors = anchor_set["anchors"]
        t = assign_anchors(anchor_set, gt, torch.zeros(len(gt), dtype=torch.long))
        pos = t.labels > 0
        assert set(t.gt_index[pos].tolist()) == set(range(len(gt)))  # every box has anchors
        target = box_coder.encode(gt[t.gt_index], anchors)
        bins = rpn.direction_bins(gt[t.gt_index, 6], anchors)
        out = {
            "anchor_set": anchor_set,
            "box": target[None],
            "dir": torch.nn.functional.one_hot(bins, cfg.num_dir_bins).float()[None] * 10,
        }
        decoded = rpn.decode(out)[0]
        err = _angle_error(decoded[pos, 6], gt[t.gt_index[pos], 6]).abs()
        assert float(err.max()) < 1e-4, f"max yaw error {float(err.max()):.4f}"
        torch.testing.assert_close(decoded[pos, :6], gt[t.gt_index[pos], :6], atol=1e-4, rtol=0)
        checked += int(pos.sum())
    assert checked > 2 * len(yaws)


def test_rpn_direction_target_splits_opposite_headings():
    cfg = build_detector(loader.load("synth-tiny", LIDAR_ONLY)).rpn.cfg
    yaws = _test_yaws()
    a = box_coder.direction_target(yaws, cfg.dir_offset, cfg.num_dir_bins)
    b = box_coder.direction_target(box_coder.wrap_angle(yaws + math.pi), cfg.dir_offset, 2)
    far = _angle_error(yaws, torch.tensor(cfg.dir_offset)).abs() % math.pi > 1e-2
    assert bool((a[far] != b[far]).all())  # opposite headings never share a bin


def test_roi_oracle_residuals_decode_to_the_gt_yaw_or_its_flip():
    det = build_detector(loader.load("synth-tiny", LIDAR_ONLY))
    head = det.roi_head
    yaws = _test_yaws().double()
    gt = _gt_boxes(yaws).double()
    g = torch.Generator().manual_seed(0)
    for turn in (0.0, math.pi):  # RoIs pointing along the GT, and backwards
        rois = gt.clone()
        rois[:, :3] += torch.randn(len(gt), 3, generator=g, dtype=torch.float64) * 0.2
        rois[:, 3:6] *= 1 + torch.rand(len(gt), 3, generator=g, dtype=torch.float64) * 0.2
        wobble = (torch.rand(len(gt), generator=g, dtype=torch.float64) - 0.5) * 0.6
        rois[:, 6] = box_coder.wrap_angle(gt[:, 6] + turn + wobble)
        local_anchor = torch.cat(
            [torch.zeros_like(rois[:, :3]), rois[:, 3:6], torch.zeros_like(rois[:, 6:])], -1
        )
        reg = box_coder.encode(to_canonical(gt, rois), local_anchor)
        decoded = head.decode(reg, rois)
        err = _angle_error(decoded[:, 6], gt[:, 6] + turn).abs()
        assert float(err.max()) < 1e-9, f"turn {turn}: max yaw error {float(err.max())}"
        torch.testing.assert_close(decoded[:, :6], gt[:, :6], atol=1e-9, rtol=0)
        logit = (roi_direction.opposite(gt[:, 6], rois[:, 6]) - 0.5) * 20
        assert bool((logit > 0).all()) == (turn > 0) and bool((logit < 0).all()) == (turn == 0)
        decoded = roi_direction.apply(head.decode(reg, rois), logit)
        assert float(_angle_error(decoded[:, 6], gt[:, 6]).abs().max()) < 1e-9
