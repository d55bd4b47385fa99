"""How often the RoI head's training sample shows it a look-alike, per sampler (JSON lines).

    python benchmarks/probe_sampler.py runs/lidar0 --frames 40
    python benchmarks/probe_sampler.py runs/full0 --checkpoint best.pt --split train

For a trained synth run (its preset.yaml and checkpoint: `--checkpoint NAME` in its
checkpoints/, default last.pt), the first `--frames` frames of the split (default train; the
frame cache, unaugmented) go through the detector in train mode, as a training step sees
them, up to the RPN's training proposals. Then the RoI sampler (`model.roi_head.sampler`)
draws its training RoIs once with `easy_bg: uniform` and once with `easy_bg: score` (the same
seed), and one line per sampler reports, per frame: the proposals lying on a look-alike (the
synthetic world's unlabelled distractors: 3D IoU >= 0.3 with one), their mean RPN score next
to that of the proposals on labelled objects, and how many of the sampled RoIs lie on a
look-alike. A look-alike overlaps no labelled box, so it is easy background: a sampler that
rarely draws it never teaches the head to reject it, whatever the camera shows.

`heads` is what the trained head does with them, in eval mode on the RPN's test proposals:
the mean RoI confidence on good proposals (3D IoU >= 0.5) of look-alikes and of labelled
objects (the confidence is IoU-guided, so both sides are held to the same box quality), and
`auc`, the chance that an object proposal gets the higher confidence than a look-alike one
(0.5: the head cannot tell them apart; LiDAR-only should read about 0.5 on synth, whose
look-alikes have the shape and reflectivity of the class they mimic).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from probe_fusion import cached_frames, open_run, run_main, run_parser, trained_detector  # noqa: E402

ON = 0.3  # 3D IoU with a box for a proposal to lie on it
GOOD = 0.5  # ... and to be a good box of it (the confidences compared)


def _r(v):
    return None if v is None else round(float(v), 4)


def on_boxes(rois, boxes, iou: float):
    """(R,) bool: the rois (R, 7) with 3D IoU >= `iou` with any of `boxes` (M, 7); all False
    when there are none."""
    import torch

    from aydiv_cli.geometry import iou3d

    if not len(boxes) or not len(rois):
        return torch.zeros(len(rois), dtype=torch.bool)
    return iou3d(rois.double(), boxes.double()).amax(1) >= iou


def batches_of(frames, builder):
    """[(collated batch of two frames, [look-alike boxes (L, 7) per frame])]: the look-alikes
    are the frames' unlabelled boxes (label None)."""
    import numpy as np
    import torch

    from aydiv_cli.model.batch import collate

    out = []
    for i in range(0, len(frames), 2):
        pair = frames[i : i + 2]
        looks = [
            torch.from_numpy(f.boxes.params[np.array([lb is None for lb in f.boxes.label], bool)])
            for f in pair
        ]
        out.append((collate([builder(f) for f in pair]), looks))
    return out


def probe(det, batches) -> dict:
    """Per sampler: look-alike proposals and sampled look-alike RoIs per frame."""
    import torch

    head = det.roi_head
    base = head.cfg
    det.train()
    counts = {m: {"sampled_on_lookalike": 0, "sampled_easy": 0} for m in ("uniform", "score")}
    n_frames = on_look = 0
    look_scores, obj_scores = [], []
    with torch.no_grad():
        for step, (batch, looks) in enumerate(batches):
            feats = det._features(batch)
            proposals = det.rpn.proposals(det.rpn(feats["bev"]), det.cfg.rpn.train)
            for i, look in enumerate(looks):
                rois = proposals["rois"][i][proposals["valid"][i]]
                scores = proposals["scores"][i][proposals["valid"][i]]
                gt = batch.gt_boxes[i][batch.gt_labels[i] >= 0]
                on_l, on_o = on_boxes(rois, look, ON), on_boxes(rois, gt, ON)
                on_look += int(on_l.sum())
                look_scores += scores[on_l].tolist()
                obj_scores += scores[on_o].tolist()
            n_frames += len(looks)
            for mode in counts:
                sampler = base.sampler.model_copy(update={"easy_bg": mode})
                head.cfg = base.model_copy(update={"sampler": sampler})
                torch.manual_seed(step)
                try:
                    t = head.sample_targets(proposals, batch.gt_boxes, batch.gt_labels)
                finally:
                    head.cfg = base
                for i, look in enumerate(looks):
                    easy = t["iou"][i] < base.sampler.hard_bg_lo
                    counts[mode]["sampled_easy"] += int(easy.sum())
                    counts[mode]["sampled_on_lookalike"] += int(
                        on_boxes(t["rois"][i], look, ON).sum()
                    )
    mean = lambda v: sum(v) / len(v) if v else None  # noqa: E731
    conf_look, conf_obj = confidences(det, batches)
    return {
        "heads": {
            "roi_conf_on_lookalikes": _r(conf_look.mean()) if len(conf_look) else None,
            "roi_conf_on_objects": _r(conf_obj.mean()) if len(conf_obj) else None,
            "auc": _r(auc(conf_obj, conf_look)),
        },
        "frames": n_frames,
        "rois_per_frame": base.sampler.rois_per_image,
        "proposals_on_lookalikes_per_frame": _r(on_look / n_frames),
        "rpn_score_on_lookalikes": _r(mean(look_scores)),
        "rpn_score_on_objects": _r(mean(obj_scores)),
        "per_sampler": {m: {k: _r(v / n_frames) for k, v in c.items()} for m, c in counts.items()},
    }


def confidences(det, batches):
    """RoI confidences (eval mode, test proposals) on look-alike and on object proposals."""
    import torch

    det.eval()
    look, obj = [], []
    with torch.no_grad():
        for batch, looks in batches:
            feats = det._features(batch)
            proposals = det.rpn.proposals(det.rpn(feats["bev"]), det.cfg.rpn.test)
            cls, _, _ = det.roi_head(
                proposals["rois"], feats["levels"], feats["sffa"], feats["image"], batch.cameras
            )
            conf = torch.sigmoid(cls.float()).reshape(cls.shape[0], -1)
            for i, la in enumerate(looks):
                v = proposals["valid"][i]
                rois, c = proposals["rois"][i][v], conf[i][v]
                gt = batch.gt_boxes[i][batch.gt_labels[i] >= 0]
                look.append(c[on_boxes(rois, la, GOOD)])
                obj.append(c[on_boxes(rois, gt, GOOD)])
    return torch.cat(look), torch.cat(obj)


def auc(pos, neg):
    """P(a positive outscores a negative), ties half (Mann-Whitney), or None when empty."""
    if not len(pos) or not len(neg):
        return None
    p, n = pos.double()[:, None], neg.double()[None, :]
    return float(((p > n).double() + 0.5 * (p == n).double()).mean())


def probe_run(run: Path, args) -> dict:
    loaded, cache_dir = open_run(run, args.cache_dir)
    batches = batches_of(*cached_frames(loaded, cache_dir, args.split, args.frames))
    path, ckpt, det = trained_detector(run, args.checkpoint, loaded)
    rec = {"bench": "probe-sampler", "run": str(run), "checkpoint": str(path)}
    return rec | {"step": ckpt.get("global_step"), "split": args.split, **probe(det, batches)}


def main(argv: list[str] | None = None) -> None:
    ap = run_parser(__doc__, "train", "cache split (default train)", 40)
    run_main("probe_sampler", ap, argv, probe_run)


if __name__ == "__main__":
    main()
