"""Heading is learned with the default world augmentation active (mirror, rotation, scale:
what breaks a memorised heading): the LiDAR-only synth-tiny detector's RoI direction logit,
trained on a few frames, each step under a fresh world augmentation, learns which end of a
box carries the front-face cue. Checked on the frames without augmentation: for vehicle and
cyclist GT boxes offered as RoIs as they are and turned by pi, the logit says which is which
(a wrong direction costs a true positive its whole APH weight, so this share bounds
APH / AP). The training uses the direction loss alone (`roi_direction.loss` on those RoIs,
through the whole LiDAR path: VFE, sparse CNN, voxel-query pooling, FC layers): the complete
detector needs some hundred steps more to get there (see benchmarks/results/heading-*.jsonl
for the held-out figures)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from aydiv_cli.data.augment import world_transform
from aydiv_cli.model import roi_direction
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

LIDAR_ONLY = [
    "model.image_backbone.name=none",
    "model.fusion.name=none",
    "model.roi_fusion.name=none",
    "model.roi_head.direction=true",
]
STEPS = 60
CUED = (0, 2)  # VEHICLE, CYCLIST: the classes with a retro-reflective front face


@pytest.fixture(scope="module")
def frames():
    src = loader.load("synth-tiny").preset.source.create("source")
    return list(src.frames("train", "00000", limit=5))[1:]  # frame 0 has no labelled box


def offered_rois(batch):
    """Every GT box as it is and turned by pi (B, 2M, 7); the direction target; the masks of
    the cued (vehicle, cyclist) and of all labelled boxes (pedestrians train too: their
    points carry no LiDAR direction cue, but the features they shape are shared)."""
    gt, gl = batch.gt_boxes, batch.gt_labels
    turned = gt.clone()
    turned[..., 6] = turned[..., 6] + math.pi
    want = torch.cat([torch.zeros_like(gl), torch.ones_like(gl)], 1).bool()
    cued = torch.isin(gl, torch.tensor(CUED))
    labelled = gl >= 0
    return (
        torch.cat([gt, turned], 1),
        want,
        torch.cat([cued, cued], 1),
        torch.cat([labelled] * 2, 1),
    )


def direction_logits(det, batch, rois):
    feats = det._features(batch)
    _, reg, _ = det.roi_head(rois, feats["levels"], feats["sffa"], feats["image"])
    return reg[..., 7]


def train_direction(frames, steps: int, lr: float = 3e-3, seed: int = 0):
    """The detector after `steps` direction-only steps, each under a new world augmentation."""
    loaded = loader.load("synth-tiny", LIDAR_ONLY)
    torch.manual_seed(seed)
    det = build_detector(loaded)
    samples = [SampleBuilder.for_preset(loaded)(f) for f in frames]
    rng = np.random.default_rng(seed)
    world = loaded.preset.augment.world
    opt = torch.optim.Adam(det.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=steps, pct_start=0.2)
    det.train()
    for _ in range(steps):
        batch = collate([s.augmented(world_transform(world, rng)) for s in samples])
        rois, want, _, mask = offered_rois(batch)
        logit = direction_logits(det, batch, rois)
        loss = roi_direction.loss(logit, rois[..., 6] + math.pi * want, rois[..., 6], mask)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    det.eval()
    return det, collate(samples)


def direction_accuracy(det, batch) -> tuple[float, int]:
    """Share of the offered cued RoIs whose direction logit is right, and their number."""
    rois, want, mask, _ = offered_rois(batch)
    with torch.no_grad():
        right = ((direction_logits(det, batch, rois) > 0) == want) & mask
    return float(right.sum() / mask.sum()), int(mask.sum())


def test_roi_direction_learns_the_front_face_under_world_augmentation(frames, one_torch_thread):
    det, batch = train_direction(frames, steps=STEPS)
    acc, n = direction_accuracy(det, batch)
    assert n >= 12 and acc > 0.95, f"direction right for {acc:.2f} of {n} RoIs"
