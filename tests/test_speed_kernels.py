"""The fast kernels of the training step equal the reference ones on random cases."""

from __future__ import annotations

import pytest
import torch

from aydiv_cli.model.voxel_query import LevelFeatures, query_neighbours


def _random_level(gen, shape=(5, 12, 10), batches=2, fill=0.3, scale=(2, 2, 2)):
    occupied = torch.rand((batches, *shape), generator=gen) < fill
    indices = occupied.nonzero().to(torch.int32)
    perm = torch.randperm(indices.shape[0], generator=gen)
    indices = indices[perm]  # any voxel order
    off = (0.5, 0.5, 0.5)
    vs = (0.4, 0.4, 0.25)
    zyx = indices[:, 1:].float() * torch.tensor(scale) + 0.5 + torch.tensor(off)
    centers = zyx.flip(1) * torch.tensor(vs)
    feats = torch.randn(indices.shape[0], 3, generator=gen)
    return LevelFeatures(
        feats, indices, centers, shape, scale, off, vs, (0.0, 0.0, 0.0, 10.0, 10.0, 3.0)
    )


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "query_range,radius,nsample", [((1, 1, 1), 1.2, 8), ((2, 2, 1), 2.4, 6), ((1, 1, 1), 10.0, 32)]
)
def test_dense_neighbour_query_equals_the_sorted_key_query(seed, query_range, radius, nsample):
    gen = torch.Generator().manual_seed(seed)
    level = _random_level(gen)
    # points inside, near the border and far outside the grid, in both samples and beyond
    xyz = torch.rand(500, 3, generator=gen) * torch.tensor([14.0, 14.0, 5.0]) - 2.0
    batch = torch.randint(0, 3, (500,), generator=gen)
    ref = query_neighbours(level, xyz, batch, query_range, radius, nsample, dense=False)
    got = query_neighbours(level, xyz, batch, query_range, radius, nsample)
    assert ref[0].numel() > 100  # the case finds neighbours
    assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])


def test_a_level_answers_a_repeated_query_once_and_a_changed_one_anew():
    gen = torch.Generator().manual_seed(0)
    level = _random_level(gen)
    xyz = torch.rand(50, 3, generator=gen) * 8
    batch = torch.zeros(50, dtype=torch.long)
    first = query_neighbours(level, xyz, batch, (1, 1, 1), 1.2, 8)
    shared = level.with_features(level.features * 2)
    assert query_neighbours(shared, xyz, batch, (1, 1, 1), 1.2, 8) is first
    xyz += 1.0  # in place: a new query
    again = query_neighbours(shared, xyz, batch, (1, 1, 1), 1.2, 8)
    ref = query_neighbours(level, xyz, batch, (1, 1, 1), 1.2, 8, dense=False)
    assert again is not first and torch.equal(again[1], ref[1])


@pytest.mark.parametrize("seed", range(2))
def test_bounded_bev_iou_decides_like_the_full_iou_matrix(seed):
    from aydiv_cli.geometry.iou import _features, _pairwise_feats, bev_iou

    gen = torch.Generator().manual_seed(seed)
    n = 80
    centre = torch.rand(n, 2, generator=gen) * 4  # crowded: many overlapping pairs
    size = torch.rand(n, 3, generator=gen) * 3 + 0.3
    yaw = (torch.rand(n, 1, generator=gen) - 0.5) * 7
    boxes = torch.cat([centre, torch.zeros(n, 1), size, yaw], 1).double()
    boxes[::7, 3:5] = boxes[1::7, 3:5].repeat(1, 1)[: boxes[::7].shape[0]]  # shared sizes
    boxes[1::9] = boxes[::9][: boxes[1::9].shape[0]] + 1e-9  # near-identical pairs
    full = bev_iou(boxes, boxes)
    f = _features(boxes)
    for thr in (0.1, 0.5, 0.7, 0.8):
        got = _pairwise_feats(f, f, "bev", None, None, thr)
        assert torch.equal(got > thr, full > thr)
        assert (full > thr).sum() > n  # the case has suppressing pairs
