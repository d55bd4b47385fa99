"""Linear probe of the BEV features at positive vehicle anchors for their direction bin
(synth-tiny, 32 train / 16 val frames), next to a probe on the GT box's max intensity.

    python benchmarks/heading_probes/bev_linear_probe.py [CHECKPOINT]
"""

import sys

import torch

from aydiv_cli.geometry.boxes import points_in_boxes
from aydiv_cli.model import box_coder
from aydiv_cli.model.anchors import assign_anchors
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

torch.set_num_threads(1)
ckpt = sys.argv[1] if len(sys.argv) > 1 else None
loaded = loader.load("synth-tiny", ["source.config.frames.train=64", "source.config.frames.val=16"])
src = loaded.preset.source.create("source")
train = [f for s in ("00000", "00001") for f in src.frames("train", s, limit=16)]
val = list(src.frames("val", "00000", limit=16))
torch.manual_seed(0)
det = build_detector(loaded)
if ckpt:
    sd = torch.load(ckpt, weights_only=False)
    sd = sd.get("model", sd)
    print(det.load_state_dict(sd, strict=False))
det.eval()
sb = SampleBuilder.for_preset(loaded)
cfg = det.rpn.cfg


def collect(frames):
    X, H, Y = [], [], []
    with torch.no_grad():
        for i in range(0, len(frames), 4):
            batch = collate([sb(f) for f in frames[i : i + 4]])
            feats = det._features(batch)
            bev = feats["bev"]
            B, C, h, w = bev.shape
            out = det.rpn(bev)
            aset = out["anchor_set"]
            a = det.rpn.num_anchors_per_cell
            flatf = bev.permute(0, 2, 3, 1).reshape(B, h * w, C)
            for b in range(B):
                keep = batch.gt_labels[b] >= 0
                gt, gc = batch.gt_boxes[b][keep], batch.gt_labels[b][keep]
                if gt.shape[0] == 0:
                    continue
                t = assign_anchors(aset, gt, gc)
                pos = torch.nonzero(t.labels == 1).squeeze(1)  # vehicles
                yaw = gt[t.gt_index[pos]][:, 6]
                dt = box_coder.direction_target(yaw, cfg.dir_offset, cfg.num_dir_bins)
                X.append(flatf[b, pos // a])
                Y.append(dt)
                # hand feature: max intensity of points inside the GT box (enlarged 0.3m)
                pts = batch.points[batch.points[:, 0] == b][:, 1:]
                g = gt.clone()
                g[:, 3:6] += 0.3
                m = points_in_boxes(pts, g)
                mi = torch.where(m, pts[None, :, 3], torch.zeros(())).max(1).values
                H.append(
                    torch.stack([mi[t.gt_index[pos]], (mi[t.gt_index[pos]] > 0.85).float()], 1)
                )
    return torch.cat(X), torch.cat(H), torch.cat(Y)


def probe(Xtr, Ytr, Xte, Yte):
    mu, sd = Xtr.mean(0), Xtr.std(0) + 1e-6
    Xtr, Xte = (Xtr - mu) / sd, (Xte - mu) / sd
    lin = torch.nn.Linear(Xtr.shape[1], 2)
    opt = torch.optim.LBFGS(lin.parameters(), max_iter=500)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(lin(Xtr), Ytr) + 1e-3 * lin.weight.pow(2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return float((lin(Xtr).argmax(1) == Ytr).float().mean()), float(
        (lin(Xte).argmax(1) == Yte).float().mean()
    )


Xtr, Htr, Ytr = collect(train)
Xte, Hte, Yte = collect(val)
print("n", len(Ytr), len(Yte), "prior", float(Ytr.float().mean()))
print("BEV linear probe train/val", probe(Xtr, Ytr, Xte, Yte))
print("hand (max intensity) probe", probe(Htr, Ytr, Hte, Yte))
