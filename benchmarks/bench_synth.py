"""Synthetic world throughput: prints one JSON line per figure.

    OMP_NUM_THREADS=1 python benchmarks/bench_synth.py [--frames 100] [--tiny-frames 200]

Figures: `synth_frames` (the `source: synth` stage end to end at the default operating point:
64 beams x 2048 azimuth steps, one 1024x512 camera, 75 m), `synth_parts` (the same frames
split into scene sampling, LiDAR ray casting, num_points counting, camera rendering, and
JPEG + depth PNG encoding; seconds in total) and `synth_tiny_frames` (the synth-tiny point).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from aydiv_cli import registry
from aydiv_cli.geometry.boxes import count_points_in_boxes
from aydiv_cli.preset import loader
from aydiv_cli.synth import SynthConfig, SynthWorld
from aydiv_cli.synth.lidar import scan
from aydiv_cli.synth.render import render
from aydiv_cli.synth.scene import sample_scene
from aydiv_cli.synth.world import STREAM_CAMERA, STREAM_LIDAR, STREAM_SCENE


def run_stage(config: dict, n: int) -> tuple[float, dict]:
    cfg = {**config, "frames": {"bench": n}, "frames_per_shard": n}
    src = registry.create("source", "synth", cfg)
    t0 = time.perf_counter()
    frames = list(src.frames("bench", "00000"))
    seconds = time.perf_counter() - t0
    stats = {
        "points_per_frame": float(np.mean([len(f.points) for f in frames])),
        "boxes_per_frame": float(np.mean([len(f.boxes) for f in frames])),
        "jpeg_kb_per_frame": float(np.mean([len(f.cameras[0].image) for f in frames]) / 1024),
    }
    return seconds, stats


def run_parts(config: SynthConfig, n: int) -> dict:
    world = SynthWorld(config)
    parts = dict.fromkeys(("scene", "lidar", "num_points", "cameras", "encode"), 0.0)
    for i in range(n):
        t = time.perf_counter()
        scene = sample_scene(world.rng("bench", i, STREAM_SCENE), config.world)
        t1 = time.perf_counter()
        parts["scene"] += t1 - t
        sweep = scan(world.rng("bench", i, STREAM_LIDAR), scene, config.lidar)
        t2 = time.perf_counter()
        parts["lidar"] += t2 - t1
        count_points_in_boxes(
            torch.from_numpy(sweep.points[:, :3]), torch.from_numpy(world.label_params(scene))
        )
        t3 = time.perf_counter()
        parts["num_points"] += t3 - t2
        for k, model in enumerate(world.camera_models):
            render(world.rng("bench", i, STREAM_CAMERA + k), scene, model, config.image_noise)
        t4 = time.perf_counter()
        parts["cameras"] += t4 - t3
    # Encoding on its own: time to_frame on pre-generated samples.
    samples = [world.sample("bench", i) for i in range(min(n, 20))]
    t = time.perf_counter()
    for s in samples:
        world.to_frame(s, "bench", 0)
    parts["encode"] = (time.perf_counter() - t) * n / len(samples)
    return parts


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--tiny-frames", type=int, default=200)
    args = ap.parse_args()
    torch.set_num_threads(1)

    seconds, stats = run_stage({}, args.frames)
    print(
        json.dumps(
            {
                "bench": "synth_frames",
                "frames": args.frames,
                "beams": 64,
                "azimuth_steps": 2048,
                "camera": "1024x512",
                "seconds": round(seconds, 3),
                "frames_per_s": round(args.frames / seconds, 2),
                **{k: round(v, 1) for k, v in stats.items()},
            }
        )
    )
    parts = run_parts(SynthConfig(), args.frames)
    print(
        json.dumps(
            {"bench": "synth_parts", "frames": args.frames}
            | {f"{k}_s": round(v, 3) for k, v in parts.items()}
        )
    )
    tiny = loader.load("synth-tiny").resolved["source"]["config"]
    seconds, stats = run_stage(tiny, args.tiny_frames)
    print(
        json.dumps(
            {
                "bench": "synth_tiny_frames",
                "frames": args.tiny_frames,
                "beams": 32,
                "azimuth_steps": 512,
                "camera": "256x128",
                "seconds": round(seconds, 3),
                "frames_per_s": round(args.tiny_frames / seconds, 2),
                **{k: round(v, 1) for k, v in stats.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
