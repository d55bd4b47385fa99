"""Depth completion throughput and quality: prints one JSON line per figure.

    OMP_NUM_THREADS=1 python benchmarks/bench_depth.py [--cache-dir DIR] [--repeat 50] [--threads 1]
        [--checkpoint synth-tiny=PATH] [--checkpoint synth=PATH] [--train synth-tiny]

Figures:
- `ip_basic_fps` at KITTI size (1242x375, 64 beams) and a Waymo front camera's (1920x1280,
  64 beams) on one core, for the paper's full pipeline (all steps) and its reference code's
  default `fill_in_fast` (no top extension, no large fill); the input is the sparse depth of
  a synthetic-world frame rendered at that camera size (so its density is a real LiDAR's).
  The paper reports about 90 Hz (11 ms) at KITTI size on a CPU.
- `sparse_ms`: projecting the sweep into that camera (the step before completion).
- `learned_images_per_s`: the learned network (random weights; speed does not depend on
  them) at 256x128, 1242x375 and 1024x512, network alone and the whole stage (with its
  IP-Basic pre-fill), for the synth-tiny (8-64 channels) and default (16-64) widths.
- `depth_metrics`: KITTI depth metrics on a preset's val split (dense GT, scored up to the
  preset's `depth.eval.max_depth`) for `none`, nearest-neighbour fill, IP-Basic with the
  paper's kernels, IP-Basic with the preset's kernels and, given a checkpoint (or
  `--train PRESET`, which trains with the preset's own budget), `learned`, with its
  training budget.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import torch

from aydiv_cli import registry
from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.console import Output
from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.convert import ensure_split
from aydiv_cli.depth.config import IPBasicConfig, NetworkConfig
from aydiv_cli.depth.evaluate import evaluate_depth
from aydiv_cli.depth.ip_basic import ip_basic, nearest_fill
from aydiv_cli.depth.maps import make_stage
from aydiv_cli.depth.network import CompletionNet, pixel_coords
from aydiv_cli.depth.sparse import sparse_depth
from aydiv_cli.depth.train import train_depth
from aydiv_cli.preset import loader
from aydiv_cli.registry import StageConfig

CAMERAS = {
    # name: (width, height, hfov, lidar beams, vfov, azimuth steps)
    "kitti": (1242, 375, 81.0, 64, (-24.8, 2.0), 2083),
    "waymo_front": (1920, 1280, 50.4, 64, (-17.6, 2.4), 2650),
}
FAST = {"extend_to_top": False, "large_fill": False}


def emit(**fields) -> None:
    print(json.dumps(fields), flush=True)


def synth_frame(width, height, hfov, beams, vfov, steps):
    cfg = {
        "frames": {"bench": 1},
        "frames_per_shard": 1,
        "world": {"azimuth_deg": [-60.0, 60.0]},
        "lidar": {"beams": beams, "vfov_deg": list(vfov), "azimuth_steps": steps},
        "cameras": [{"name": "cam", "width": width, "height": height, "hfov_deg": hfov}],
    }
    src = registry.create("source", "synth", cfg)
    return next(iter(src.frames("bench", "00000")))


def bench_ip_basic(repeat: int) -> None:
    for name, spec in CAMERAS.items():
        frame = synth_frame(*spec)
        cam = frame.cameras[0]
        t = time.perf_counter()
        for _ in range(5):
            sparse = sparse_depth(frame.points, cam)
        sparse_ms = (time.perf_counter() - t) / 5 * 1000
        emit(
            figure="sparse_ms",
            camera=name,
            size=f"{cam.width}x{cam.height}",
            points=len(frame.points),
            ms=round(sparse_ms, 2),
            density=round(float((sparse > 0).mean()), 4),
        )
        for variant, cfg in (("paper_all_steps", {}), ("reference_fill_in_fast", FAST)):
            config = IPBasicConfig(**cfg)
            ip_basic(sparse, config)  # warm-up
            t = time.perf_counter()
            for _ in range(repeat):
                ip_basic(sparse, config)
            dt = (time.perf_counter() - t) / repeat
            emit(
                figure="ip_basic_fps",
                camera=name,
                size=f"{cam.width}x{cam.height}",
                variant=variant,
                threads=torch.get_num_threads(),
                fps=round(1 / dt, 1),
                ms=round(dt * 1000, 2),
            )


def bench_network(repeat: int) -> None:
    rng = np.random.default_rng(0)
    for width_name, channels in (("synth-tiny", [8, 16, 32, 64]), ("default", [16, 32, 64, 64])):
        torch.manual_seed(0)
        cfg = NetworkConfig(channels=channels)
        net = CompletionNet(cfg).eval()
        params = sum(p.numel() for p in net.parameters())
        for w, h in ((256, 128), (1242, 375), (1024, 512)):
            sparse = np.where(rng.random((h, w)) < 0.06, rng.uniform(2, 60, (h, w)), 0)
            sparse = sparse.astype(np.float32)
            rgb = torch.rand(1, 3, h, w)
            sp = torch.from_numpy(sparse)[None, None]
            n = max(2, repeat // (4 if w > 300 else 1) // 5)
            with torch.no_grad():
                pre = torch.from_numpy(ip_basic(sparse, cfg.prefill))[None, None]
                net(rgb, sp, pre)  # warm-up
                t = time.perf_counter()
                for _ in range(n):
                    net(rgb, sp, pre, pixel_coords(h, w))
                net_s = (time.perf_counter() - t) / n
                t = time.perf_counter()
                for _ in range(n):
                    pre = torch.from_numpy(ip_basic(sparse, cfg.prefill))[None, None]
                    net(rgb, sp, pre, pixel_coords(h, w))
                stage_s = (time.perf_counter() - t) / n
            emit(
                figure="learned_images_per_s",
                width=width_name,
                channels=channels,
                parameters=params,
                size=f"{w}x{h}",
                threads=torch.get_num_threads(),
                network_images_per_s=round(1 / net_s, 2),
                stage_images_per_s=round(1 / stage_s, 2),
            )


class NearestFill(DepthStage):
    """Baseline: every pixel takes the nearest LiDAR pixel's depth (not a registered stage)."""

    name: ClassVar[str] = "nearest"
    Config: ClassVar[type[StageConfig]] = StageConfig

    def complete(self, sparse, image=None):
        return nearest_fill(sparse)


def bench_metrics(preset: str, cache_dir: Path, checkpoint: str | None) -> None:
    out = Output(True)
    loaded = loader.load(preset)
    methods: list[tuple[str, DepthStage, dict]] = [
        ("none", registry.create("depth", "none"), {}),
        ("nearest", NearestFill(), {}),
        ("ip_basic(paper kernels)", registry.create("depth", "ip_basic"), {}),
        ("ip_basic(preset)", make_stage(loaded), {}),
    ]
    if checkpoint is not None:
        state = load_checkpoint(checkpoint)
        t = state["train"]
        budget = {
            "steps": state["step"],
            "batch_size": t["batch_size"],
            "crop": t["crop"],
            "channels": state["network"]["channels"],
            "train_images": len(
                ensure_split(loaded, cache_dir, loaded.preset.dataset.splits.train, out)
            ),
        }
        learned = loader.load(
            preset,
            ["depth.method.name=learned", f"depth.method.config.checkpoint={checkpoint}"],
        )
        methods.append(("learned", make_stage(learned), budget))
    for name, stage, budget in methods:
        r = evaluate_depth(loaded, cache_dir, loaded.preset.dataset.splits.val, out, stage)
        o = r["overall"]
        emit(
            figure="depth_metrics",
            preset=preset,
            split=r["split"],
            method=name,
            images=r["images"],
            max_depth=r["max_depth"],
            mae_mm=round(o["mae_mm"], 1),
            rmse_mm=round(o["rmse_mm"], 1),
            imae_1km=round(o["imae_1km"], 3),
            irmse_1km=round(o["irmse_1km"], 3),
            rmse_mm_by_band={
                b: (None if v["rmse_mm"] is None else round(v["rmse_mm"], 1))
                for b, v in r["bands"].items()
            },
            ms_per_image=r["ms_per_image"],
            **({"training": budget} if budget else {}),
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache-dir", type=Path, default=Path("aydiv-data/cache"))
    ap.add_argument("--repeat", type=int, default=50)
    ap.add_argument("--metrics", nargs="*", default=["synth-tiny"], help="presets to score")
    ap.add_argument("--checkpoint", action="append", default=[], help="PRESET=PATH")
    ap.add_argument("--train", action="append", default=[], help="train PRESET's network first")
    ap.add_argument("--runs-dir", type=Path, default=Path("aydiv-data/runs/bench-depth"))
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    checkpoints = dict(c.split("=", 1) for c in args.checkpoint)
    if not args.skip_speed:
        bench_ip_basic(args.repeat)
        bench_network(args.repeat)
    for preset in args.metrics:
        if preset in args.train and preset not in checkpoints:
            loaded = loader.load(preset)
            out = Output(True)
            frames = ensure_split(loaded, args.cache_dir, loaded.preset.dataset.splits.train, out)
            t = time.perf_counter()
            s = train_depth(loaded, frames, args.runs_dir / preset, out, "cpu")
            emit(
                figure="learned_training",
                preset=preset,
                seconds=round(time.perf_counter() - t, 1),
                steps=s["step"],
                threads=torch.get_num_threads(),
                last_loss=s["last_loss"],
            )
            checkpoints[preset] = s["checkpoint"]
        bench_metrics(preset, args.cache_dir, checkpoints.get(preset))


if __name__ == "__main__":
    main()
