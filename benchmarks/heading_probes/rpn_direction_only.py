"""RPN direction probe: train (dir-only or all losses), measure dir accuracy on positive anchors
of held-out frames.

    python benchmarks/heading_probes/rpn_direction_only.py dir|all STEPS [--set-style overrides]
    env: NTRAIN (train frames of the 2 first shards, default 32), NORM (per-feature input
    scale, e.g. 0.125,0.1,1,10)
"""

import os
import sys
import time

import torch
from probe_data import probe_setup

from aydiv_cli.data.augment import world_transform
from aydiv_cli.model import box_coder
from aydiv_cli.model.anchors import assign_anchors
from aydiv_cli.model.batch import collate

mode = sys.argv[1]  # dir | all

if os.environ.get("NORM"):
    import aydiv_cli.model.detector as D

    _vox = D.voxelize

    def vox(*a, **k):
        v = _vox(*a, **k)
        sc = torch.tensor([float(x) for x in os.environ["NORM"].split(",")])
        v.features.mul_(sc)
        return v

    D.voxelize = vox
steps = int(sys.argv[2])
extra = sys.argv[3:]
loaded, det, tr_s, va_s, rng, world = probe_setup(extra, 64, int(os.environ.get("NTRAIN", 32)))
opt = torch.optim.AdamW(det.parameters(), lr=3e-3, weight_decay=0.01)
sched = torch.optim.lr_scheduler.OneCycleLR(opt, 3e-3, total_steps=steps, pct_start=0.4)
cfg = det.rpn.cfg


def dir_acc(samples, cls_filter=(0, 2)):
    det.eval()
    right = tot = 0
    with torch.no_grad():
        for i in range(0, len(samples), 4):
            batch = collate(samples[i : i + 4])
            feats = det._features(batch)
            out = det.rpn(feats["bev"])
            aset = out["anchor_set"]
            for b in range(batch.batch_size):
                keep = batch.gt_labels[b] >= 0
                gt, gc = batch.gt_boxes[b][keep], batch.gt_labels[b][keep]
                if gt.shape[0] == 0:
                    continue
                t = assign_anchors(aset, gt, gc)
                pos = (t.labels > 0) & torch.isin(t.labels - 1, torch.tensor(cls_filter))
                yaw = gt[t.gt_index][:, 6]
                dt = box_coder.direction_target(yaw, cfg.dir_offset, cfg.num_dir_bins)
                pred = out["dir"][b].argmax(-1)
                right += int(((pred == dt) & pos).sum())
                tot += int(pos.sum())
    det.train()
    return right / max(tot, 1), tot


t0 = time.time()
for step in range(steps):
    idx = rng.choice(len(tr_s), min(2, len(tr_s)), replace=False)
    batch = collate([tr_s[i].augmented(world_transform(world, rng)) for i in idx])
    if mode == "dir":
        feats = det._features(batch)
        out = det.rpn(feats["bev"])
        losses, _ = det.rpn.loss(out, batch.gt_boxes, batch.gt_labels)
        loss = losses["rpn_dir"] + 0 * losses["rpn_cls"]
    else:
        loss = det(batch)["total"]
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(det.parameters(), 10.0)
    opt.step()
    sched.step()
    if (step + 1) % 50 == 0:
        print(
            step + 1,
            f"{time.time() - t0:.0f}s",
            "loss",
            float(losses["rpn_dir"]) if mode == "dir" else 0,
            "train",
            dir_acc(tr_s[:16]),
            "val",
            dir_acc(va_s),
            flush=True,
        )
