"""Probe: the RoI direction branch (`model.roi_direction.PointDirection`) trained alone on
jittered GT boxes (as they are and turned by pi, fresh world augmentation every step) of
synth-tiny train frames, then its held-out direction accuracy per class on all 200 val frames.
Uses the training loop of tests/test_heading_learning.py (one home for it). One JSON line.

    python benchmarks/heading_probes/direction_branch.py [--colour] [--lidar] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from test_heading_learning import LIDAR_ONLY, offered_rois, train_branch  # noqa: E402

from aydiv_cli.model.batch import SampleBuilder, collate  # noqa: E402
from aydiv_cli.model.detector import _sensor  # noqa: E402
from aydiv_cli.preset import loader  # noqa: E402

CLASSES = ("VEHICLE", "PEDESTRIAN", "CYCLIST")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--colour", action="store_true", help="points carry the camera's RGB")
    ap.add_argument("--lidar", action="store_true", help="the LiDAR-only model")
    ap.add_argument("--frames", type=int, default=512)
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    torch.set_num_threads(1)
    sets = [
        f"source.config.frames.train={args.frames}",
        f"model.roi_head.direction.colour={str(args.colour).lower()}",
    ] + (LIDAR_ONLY if args.lidar else [])
    loaded = loader.load("synth-tiny", sets)
    src = loaded.preset.source.create("source")
    sb = SampleBuilder.for_preset(loaded)
    train = [sb(f) for u in src.units("train") for f in src.frames("train", u.name)]
    val = [sb(f) for u in src.units("val") for f in src.frames("val", u.name)]
    branch = train_branch(loaded, [s for s in train if len(s.boxes)], args.steps)
    right: dict[int, list[torch.Tensor]] = {c: [] for c in range(len(CLASSES))}
    for i in range(0, len(val), 8):
        batch = collate(val[i : i + 8])
        rois, sample, turned, _ = offered_rois(batch)
        labels = batch.gt_labels[batch.gt_labels >= 0].repeat(2)
        with torch.no_grad():
            logit = branch(rois, sample, batch.points, _sensor(batch), batch.cameras)
        for c in right:
            right[c].append(((logit > 0) == turned)[labels == c])
    acc = {n: round(float(torch.cat(right[c]).float().mean()), 3) for c, n in enumerate(CLASSES)}
    flags = " ".join(f"--{k}" for k in ("colour", "lidar") if getattr(args, k))
    print(json.dumps({
        "figure": "direction_branch", "model": "lidar-only" if args.lidar else "full",
        "colour": args.colour, "train_frames": args.frames, "steps": args.steps,
        "val_frames": len(val), "val_direction_accuracy": acc,
        "command": f"python benchmarks/heading_probes/direction_branch.py {flags} "
        f"--frames {args.frames} --steps {args.steps}".replace("  ", " "),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
