"""`points_in_rois`: the (RoI, point) pairs of points inside each enlarged RoI, against a
per-RoI reference (the column-run candidates miss none); at most `samples` per RoI, drawn at
random; local coordinates normalised into (-1, 1) with the RoI heading along +x."""

from __future__ import annotations

import math

import numpy as np
import torch

from aydiv_cli.model import roi_direction
from aydiv_cli.model.config import RoIDirectionConfig, RoIHeadConfig
from aydiv_cli.model.points_in_rois import points_in_rois


def _scene(seed=0, n_points=4000, n_rois=30):
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(n_points, 3, generator=g) * torch.tensor([20.0, 20.0, 3.0])
    sample = (torch.rand(n_points, generator=g) < 0.5).float()
    points = torch.cat([sample[:, None], pts, torch.rand(n_points, 1, generator=g)], 1)
    rois = torch.cat(
        [
            torch.rand(n_rois, 2, generator=g) * 20,
            torch.full((n_rois, 1), 1.5),
            torch.rand(n_rois, 3, generator=g) * 3 + 0.5,
            (torch.rand(n_rois, 1, generator=g) - 0.5) * 2 * math.pi,
        ],
        1,
    )
    return rois, torch.arange(n_rois) % 2, points


def _reference(rois, roi_sample, points, scale, margin):
    """Per RoI (a loop, for the test only): the set of points inside."""
    out = []
    for r in range(len(rois)):
        x, y, z, length, w, h, yaw = rois[r].tolist()
        p = points[points[:, 0] == roi_sample[r]]
        idx = (points[:, 0] == roi_sample[r]).nonzero()[:, 0]
        dx, dy = p[:, 1] - x, p[:, 2] - y
        lx = math.cos(yaw) * dx + math.sin(yaw) * dy
        ly = -math.sin(yaw) * dx + math.cos(yaw) * dy
        inside = (
            (lx.abs() < length / 2 * scale + margin[0])
            & (ly.abs() < w / 2 * scale + margin[1])
            & ((p[:, 3] - z).abs() < h / 2 + margin[2])
        )
        out.append(set(idx[inside].tolist()))
    return out


def test_pairs_are_the_points_inside_each_roi_and_capped_at_random():
    rois, roi_sample, points = _scene()
    margin = (0.3, 0.3, 0.2)
    ref = _reference(rois, roi_sample, points, 1.2, margin)
    full = points_in_rois(rois, roi_sample, points, 10_000, 1.2, margin)
    got = [set(full.point[full.roi == r].tolist()) for r in range(len(rois))]
    assert got == ref and sum(map(len, ref)) > 500
    assert float(full.local.abs().max()) < 1
    capped = points_in_rois(rois, roi_sample, points, 16, 1.2, margin, seed=3)
    counts = torch.bincount(capped.roi, minlength=len(rois))
    assert counts.tolist() == [min(16, len(s)) for s in ref]
    assert all(
        set(capped.point[capped.roi == r].tolist()) <= ref[r] for r in range(len(rois))
    )  # a subset of the inside points; drawn at random, not the first in memory order
    busiest = int(np.argmax([len(s) for s in ref]))
    assert max(capped.point[capped.roi == busiest].tolist()) > sorted(ref[busiest])[16]


def test_local_frame_puts_the_front_at_plus_x():
    rois = torch.tensor([[5.0, 5.0, 1.0, 4.0, 2.0, 2.0, math.pi / 2]])
    front = torch.tensor([[0.0, 5.0, 6.9, 1.0, 0.9]])  # 1.9 m ahead along +y (the heading)
    pairs = points_in_rois(rois, torch.zeros(1, dtype=torch.long), front, 8, 1.0, (0, 0, 0))
    torch.testing.assert_close(pairs.local, torch.tensor([[0.95, 0.0, 0.0]]), atol=1e-5, rtol=0)


def test_direction_config_reads_the_former_boolean():
    cfg = RoIHeadConfig.model_validate({"direction": False, "direction_flip": 0.25})
    assert cfg.direction == RoIDirectionConfig(enabled=False, flip=0.25)
    assert RoIHeadConfig().direction.enabled


def test_opposite_and_apply_turn_only_where_the_logit_says():
    boxes = torch.tensor([[0.0, 0, 0, 4, 2, 1.5, 0.3], [1.0, 0, 0, 4, 2, 1.5, -3.0]])
    out = roi_direction.apply(boxes, torch.tensor([1.0, -1.0]))
    assert math.isclose(float(out[0, 6]), 0.3 - math.pi, abs_tol=1e-6)
    assert float(out[1, 6]) == -3.0
    target = roi_direction.opposite(torch.tensor([0.0, 0.0]), torch.tensor([2.0, 1.0]))
    assert target.tolist() == [1.0, 0.0]
