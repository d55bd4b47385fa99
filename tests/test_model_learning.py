"""Learning: on two synth-tiny frames the total loss falls at least fivefold and the predicted
boxes then match the GT boxes (3D IoU > 0.5, same class) with their headings (mean APH
weight > 0.95), for the LiDAR-only and the full
AYDIV model (GCFAT + SFFA + VGA). The default run takes a short fixed number of steps; the
slow tests use the issue's CPU budget of about two minutes (CPU time of this process)."""

from __future__ import annotations

import math
import time

import pytest
import torch

from aydiv_cli.geometry import iou3d
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

LIDAR_ONLY = [
    "model.image_backbone.name=none",
    "model.fusion.name=none",
    "model.roi_fusion.name=none",
]
FULL: list[str] = []  # the synth-tiny preset's model is the full one


@pytest.fixture(scope="module")
def frames():
    src = loader.load("synth-tiny").preset.source.create("source")
    return list(src.frames("train", "00000", limit=3))[1:]  # frame 0 has no labelled box


def overfit(frames, overrides, steps: int, cpu_budget_s: float | None = None):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        loaded = loader.load("synth-tiny", overrides)
        det = build_detector(loaded)
        batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
        opt = torch.optim.Adam(det.parameters(), lr=3e-3)
        det.train()
        losses = []
        t0 = time.process_time()
        for _ in range(steps):
            out = det(batch)
            opt.zero_grad()
            out["total"].backward()
            opt.step()
            losses.append(float(out["total"].detach()))
            if cpu_budget_s is not None and time.process_time() - t0 > cpu_budget_s:
                break
        cpu = time.process_time() - t0
        det.eval()
        preds = det.predict(batch)
    finally:
        torch.set_num_threads(threads)
    return losses, preds, batch, cpu


def best_matches(preds, batch) -> tuple[torch.Tensor, torch.Tensor]:
    """Per GT box, the best 3D IoU of a prediction with the same label, and that prediction's
    heading weight 1 - |yaw error| / pi (Waymo's APH weight: 0 for a box pointing backwards)."""
    ious, weights = [], []
    for i, p in enumerate(preds):
        keep = batch.gt_labels[i] >= 0
        gt, gl = batch.gt_boxes[i][keep].double(), batch.gt_labels[i][keep]
        if len(p["boxes"]) == 0:
            ious.append(torch.zeros(len(gt), dtype=torch.float64))
            weights.append(torch.zeros(len(gt), dtype=torch.float64))
            continue
        iou = iou3d(gt, p["boxes"].double())
        iou = torch.where(gl[:, None] == p["labels"][None], iou, torch.zeros_like(iou))
        best = iou.max(1)
        err = torch.remainder(
            p["boxes"][best.indices, 6].double() - gt[:, 6] + math.pi, 2 * math.pi
        )
        ious.append(best.values)
        weights.append(1 - (err - math.pi).abs() / math.pi)
    return torch.cat(ious), torch.cat(weights)


def check(losses, preds, batch, min_iou: float):
    fall = losses[0] / (sum(losses[-5:]) / 5)
    assert fall >= 5, f"loss fell only {fall:.1f}x ({losses[0]:.3f} -> {losses[-1]:.3f})"
    ious, heading = best_matches(preds, batch)
    assert len(ious) == 12  # 6 + 6 labelled boxes: cars, pedestrians, cyclists
    assert float(ious.min()) > min_iou, f"best IoU per GT box: {ious.numpy().round(2)}"
    # APH / AP of these matches: headings fitted too, none pointing backwards
    assert float(heading.mean()) > 0.95, f"heading weights: {heading.numpy().round(2)}"
    return fall, ious


@pytest.mark.parametrize(
    "overrides, steps", [(LIDAR_ONLY, 40), (FULL, 50)], ids=["lidar-only", "full"]
)
def test_short_overfit_learns_the_boxes(frames, overrides, steps):
    losses, preds, batch, _ = overfit(frames, overrides, steps=steps)
    check(losses, preds, batch, min_iou=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [LIDAR_ONLY, FULL], ids=["lidar-only", "full"])
def test_two_minute_overfit_fits_every_box_tightly(frames, overrides):
    losses, preds, batch, cpu = overfit(frames, overrides, steps=10_000, cpu_budget_s=110.0)
    fall, ious = check(losses, preds, batch, min_iou=0.7)
    assert fall >= 10 and cpu < 125
    # no extra detections: the model also learned what is not an object
    assert sum(len(p["boxes"]) for p in preds if len(p["boxes"])) <= 12 + 4
