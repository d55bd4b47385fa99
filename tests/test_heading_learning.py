"""The RoI direction branch learns front from back: from the raw points of each box (the
retro-reflective front face of vehicles and cyclists, or its absence where the sensor sees the
back), trained on a few synth-tiny frames, each step under a fresh world augmentation (mirror,
rotation, scale: what breaks a memorised heading), it tells the direction of the GT boxes
offered as they are and turned by pi: on its training frames (overfit) and on val frames it
never saw. A wrong direction costs a true positive its whole APH weight, so the share right
bounds APH / AP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from aydiv_cli.data.augment import world_transform
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.detector import _sensor
from aydiv_cli.preset import loader

LIDAR_ONLY = ["model.image_backbone.name=none", "model.fusion.name=none",
              "model.roi_fusion.name=none"]  # fmt: skip
CUED = (0, 2)  # VEHICLE, CYCLIST: the classes with a retro-reflective front face


@pytest.fixture(scope="module")
def loaded():
    return loader.load("synth-tiny", LIDAR_ONLY + ["source.config.frames.train=48"])


@pytest.fixture(scope="module")
def samples(loaded):
    src = loaded.preset.source.create("source")
    sb = SampleBuilder.for_preset(loaded)
    train = [sb(f) for u in src.units("train") for f in src.frames("train", u.name)]
    val = [sb(f) for f in src.frames("val", "00000", limit=16)]
    return [s for s in train if len(s.boxes)], [s for s in val if len(s.boxes)]


def offered_rois(batch, rng=None):
    """Every labelled GT box as it is and turned by pi, flattened: rois (R, 7) (jittered
    like proposals when `rng` is given), their sample (R,), turned (R,) and cued (R,)."""
    gt, gl = batch.gt_boxes, batch.gt_labels
    keep = gl >= 0
    sample = keep.nonzero(as_tuple=True)[0]
    boxes, labels = gt[keep].double(), gl[keep]
    if rng is not None:
        n = len(boxes)
        boxes[:, :2] += torch.from_numpy(rng.normal(0, 0.2, (n, 2)))
        boxes[:, 3:6] *= torch.from_numpy(np.exp(rng.normal(0, 0.05, (n, 3))))
        boxes[:, 6] += torch.from_numpy(rng.normal(0, 0.1, n))
    turned = boxes.clone()
    turned[:, 6] += math.pi
    flag = torch.cat([torch.zeros(len(boxes)), torch.ones(len(boxes))]).bool()
    cued = torch.isin(labels, torch.tensor(CUED))
    return torch.cat([boxes, turned]).float(), sample.repeat(2), flag, cued.repeat(2)


def train_branch(loaded, samples, steps, seed=0, per_step=4):
    """The detector's direction branch after `steps` steps on its own loss."""
    torch.manual_seed(seed)
    det = build_detector(loaded)
    branch = det.direction
    rng = np.random.default_rng(seed)
    world = loaded.preset.augment.world
    opt = torch.optim.Adam(branch.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 3e-3, total_steps=steps, pct_start=0.2)
    branch.train()
    for _ in range(steps):
        pick = rng.choice(len(samples), min(per_step, len(samples)), replace=False)
        batch = collate([samples[i].augmented(world_transform(world, rng)) for i in pick])
        rois, sample, turned, _ = offered_rois(batch, rng)
        logit = branch(rois, sample, batch.points, _sensor(batch), batch.cameras)
        loss = F.binary_cross_entropy_with_logits(logit, turned.float())
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return branch.eval()


def accuracy(branch, samples) -> tuple[float, int]:
    """Share of the cued boxes (as they are and turned) whose direction the branch tells."""
    batch = collate(samples)
    rois, sample, turned, cued = offered_rois(batch)
    with torch.no_grad():
        logit = branch(rois, sample, batch.points, _sensor(batch), batch.cameras)
        right = ((logit > 0) == turned) & cued
    return float(right.sum() / cued.sum()), int(cued.sum())


def test_direction_branch_overfits_a_few_frames(loaded, samples, one_torch_thread):
    few = samples[0][:4]
    acc, n = accuracy(train_branch(loaded, few, steps=80), few)
    assert n >= 12 and acc > 0.95, f"direction right for {acc:.2f} of {n} RoIs"


def test_direction_branch_generalises_to_frames_it_never_saw(loaded, samples, one_torch_thread):
    train, val = samples
    branch = train_branch(loaded, train, steps=200)
    acc, n = accuracy(branch, val)
    assert n >= 60 and acc > 0.8, f"held-out direction right for {acc:.2f} of {n} RoIs"
