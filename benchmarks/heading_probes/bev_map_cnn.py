"""Dir-only: a tiny 2D CNN on BEV max-intensity/count maps -> RPN dir logits.

NTRAIN=512 [NOAUG=1] [VIEW=1] python benchmarks/heading_probes/bev_map_cnn.py STEPS
VIEW=1: direction bins of the yaw relative to the anchor's bearing from the sensor
"""

import math
import os
import sys
import time

import torch
from probe_data import probe_setup
from torch import nn

from aydiv_cli.data.augment import world_transform
from aydiv_cli.model import box_coder
from aydiv_cli.model.anchors import assign_anchors
from aydiv_cli.model.batch import collate

steps = int(sys.argv[1])
NT = int(os.environ.get("NTRAIN", 64))
loaded, det, tr_s, va_s, rng, world = probe_setup([], NT)
print("train frames", len(tr_s), flush=True)
pr = loaded.preset.model.voxel.point_range
H, W, cell = 64, 40, 0.8


def maps(batch):
    p = batch.points
    b = p[:, 0].long()
    ix = ((p[:, 1] - pr[0]) / cell).floor().long()
    iy = ((p[:, 2] - pr[1]) / cell).floor().long()
    ok = (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H) & (p[:, 3] > 0.2)
    flat = (b * H + iy) * W + ix
    B = batch.batch_size
    mx = torch.zeros(B * H * W).scatter_reduce(0, flat[ok], p[ok, 4], "amax", include_self=True)
    cnt = torch.zeros(B * H * W).index_add(0, flat[ok], torch.ones(int(ok.sum())))
    return torch.stack([mx.view(B, H, W), torch.log1p(cnt).view(B, H, W)], 1)


A = det.rpn.num_anchors_per_cell


def blk(i, o, d=1):
    return [nn.Conv2d(i, o, 3, padding=d, dilation=d, bias=False), nn.BatchNorm2d(o), nn.ReLU()]


net = nn.Sequential(
    *blk(2, 32), *blk(32, 32, 2), *blk(32, 32, 2), *blk(32, 32), nn.Conv2d(32, A * 2, 1)
)
cfg = det.rpn.cfg


def dir_logits(batch):
    x = net(maps(batch))
    B = x.shape[0]
    return x.permute(0, 2, 3, 1).reshape(B, H * W * A, 2)


aset = det.rpn.anchor_gen(H, W, torch.device("cpu"))


def targets(batch):
    out = []
    for b in range(batch.batch_size):
        keep = batch.gt_labels[b] >= 0
        gt, gc = batch.gt_boxes[b][keep], batch.gt_labels[b][keep]
        if gt.shape[0] == 0:
            out.append(
                (
                    torch.zeros(len(aset["anchors"]), dtype=torch.long),
                    torch.zeros(len(aset["anchors"]), dtype=torch.bool),
                )
            )
            continue
        t = assign_anchors(aset, gt, gc)
        pos = (t.labels > 0) & torch.isin(t.labels - 1, torch.tensor([0, 2]))
        if os.environ.get("VIEW"):
            bearing = torch.atan2(aset["anchors"][:, 1], aset["anchors"][:, 0])
            dt = box_coder.direction_target(gt[t.gt_index][:, 6] - bearing, -math.pi / 2, 2)
        else:
            dt = box_coder.direction_target(gt[t.gt_index][:, 6], cfg.dir_offset, cfg.num_dir_bins)
        out.append((dt, pos))
    return out


def acc(samples):
    net.eval()
    r = n = 0
    with torch.no_grad():
        for i in range(0, len(samples), 4):
            batch = collate(samples[i : i + 4])
            lg = dir_logits(batch)
            for b, (dt, pos) in enumerate(targets(batch)):
                r += int(((lg[b].argmax(-1) == dt) & pos).sum())
                n += int(pos.sum())
    net.train()
    return round(r / max(n, 1), 3), n


opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
sched = torch.optim.lr_scheduler.OneCycleLR(opt, 3e-3, total_steps=steps, pct_start=0.4)
t0 = time.time()
for step in range(steps):
    idx = rng.choice(len(tr_s), 2, replace=False)
    batch = (
        collate([tr_s[i] for i in idx])
        if os.environ.get("NOAUG")
        else collate([tr_s[i].augmented(world_transform(world, rng)) for i in idx])
    )
    lg = dir_logits(batch)
    loss = 0
    for b, (dt, pos) in enumerate(targets(batch)):
        loss = loss + (
            torch.nn.functional.cross_entropy(lg[b], dt, reduction="none") * pos
        ).sum() / pos.sum().clamp(min=1)
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    if (step + 1) % 50 == 0:
        print(
            step + 1,
            f"{time.time() - t0:.0f}s loss {float(loss):.3f}",
            "train",
            acc(tr_s[:16]),
            "val",
            acc(va_s),
            flush=True,
        )
