"""`aydiv depth eval`: score a depth method on a split with the KITTI depth metrics.

Ground truth (`depth.eval.gt`): `dense` is the source's dense depth (the synthetic world
renders one per camera) and the method completes the sparse depth of all points; `lidar`
holds out `holdout_fraction` of each sweep's points (a deterministic function of seed and
frame id, `depth/sparse.py: holdout_depth`), the method completes the others and is scored
at the held-out points' pixels it was not given; `auto` is dense when the split's first
frame has dense depth for every camera. GT deeper than `max_depth` is not scored. Metrics
and distance bands: depth/metrics.py. Depth is computed on the fly (the held-out split
needs inputs the depth cache does not hold), so eval never reads a stale cache.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from aydiv_cli.console import Output
from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.convert import ensure_split
from aydiv_cli.depth.metrics import DepthMetrics
from aydiv_cli.depth.sparse import holdout_depth, sparse_depth
from aydiv_cli.depth.viz import depth_picture, picture_path
from aydiv_cli.depthmap import decode_depth_png
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.png import write_png
from aydiv_cli.preset.loader import LoadedPreset


def evaluate_depth(
    loaded: LoadedPreset,
    cache_dir: Path,
    split: str,
    out: Output,
    stage: DepthStage,
    gt: str | None = None,
    viz_dir: Path | None = None,
    viz_frames: int = 0,
    preset_ref: str | None = None,
) -> dict[str, Any]:
    ecfg = loaded.preset.depth.eval
    mode = gt or ecfg.gt
    if mode not in ("auto", "dense", "lidar"):
        raise UsageError(f"--gt {mode!r}: expected auto, dense or lidar")
    frames = ensure_split(loaded, cache_dir, split, out, preset_ref)
    n = len(frames) if ecfg.frames is None else min(ecfg.frames, len(frames))
    if n == 0:
        raise DataError(f"{frames.path}: the split has no frames to evaluate")
    if mode == "auto":
        first = frames[0]
        dense = bool(first.cameras) and all(c.depth_gt is not None for c in first.cameras)
        mode = "dense" if dense else "lidar"
    metrics = DepthMetrics(ecfg.bands, ecfg.max_depth)
    images = skipped = pictures = 0
    complete_s = 0.0
    t0 = time.perf_counter()
    with out.progress(f"depth eval {split} ({stage.name})", n, unit="frames") as bar:
        for i, frame in enumerate(frames):  # sequential: one row group decoded at a time
            if i >= n:
                break
            bar.advance(1)
            if not frame.cameras or len(frame.points) == 0:
                what = "camera images" if not frame.cameras else "LiDAR points"
                out.warn(f"frame {frame.frame_id}: no {what}, not scored")
                skipped += 1
                continue
            inputs, targets = [], []
            for cam in frame.cameras:
                if mode == "dense":
                    if cam.depth_gt is None:
                        raise DataError(
                            f"{frames.path}: frame {frame.frame_id} camera {cam.name} has no "
                            "dense ground truth; evaluate with --gt lidar"
                        )
                    inputs.append(sparse_depth(frame.points, cam))
                    targets.append(decode_depth_png(cam.depth_gt))
                else:
                    inp, tgt = holdout_depth(
                        frame.points, cam, ecfg.holdout_fraction, frame.frame_id, ecfg.seed
                    )
                    inputs.append(inp)
                    targets.append(tgt)
            imgs = [c.decode() for c in frame.cameras] if stage.needs_image or viz_dir else None
            tc = time.perf_counter()
            preds = stage.complete_batch(inputs, imgs if stage.needs_image else None)
            complete_s += time.perf_counter() - tc
            for pred, tgt in zip(preds, targets, strict=True):
                metrics.add(pred, tgt)
                images += 1
            if viz_dir is not None and i < viz_frames:
                for k, cam in enumerate(frame.cameras):
                    pic = depth_picture(
                        imgs[k],
                        inputs[k],
                        preds[k],
                        targets[k] if mode == "dense" else None,
                        ecfg.max_depth,
                        stage.name,
                    )
                    write_png(picture_path(viz_dir, frame.frame_id, cam.name, stage.name), pic)
                    pictures += 1
    res = metrics.result()
    return {
        "preset": loaded.preset.name,
        "method": stage.name,
        "split": split,
        "gt": mode,
        "max_depth": ecfg.max_depth,
        "frames": n - skipped,
        "frames_skipped": skipped,
        "images": images,
        **res,
        "ms_per_image": round(1000 * complete_s / images, 3) if images else None,
        "seconds": round(time.perf_counter() - t0, 3),
        "pictures": pictures,
    }
