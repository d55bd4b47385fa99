"""Detector benchmark: parameters per part, forward (predict) latency and peak memory.

Prints one JSON line per measurement:

- for each ablation variant (image_backbone x fusion x roi_fusion) of a preset (default
  `synth`): parameters per part and the latency of `Detector.predict` on one synth frame
  (batch 1), with one thread (OMP_NUM_THREADS=1) and with the default thread count;
- one frame at Waymo sizes (the `waymo` preset's model: 150 m range, 0.1 m voxels, five
  1920x1280 cameras resized to its input size), if memory allows.

Each measurement runs in its own subprocess so that the thread count is fixed before torch
starts and the peak memory (`ru_maxrss`, or `torch.cuda.max_memory_allocated` on CUDA) is
that variant's own. Latency: the best and the median of `--repeat` runs after one warm-up.
Published anchor: Voxel R-CNN runs at about 40 ms per KITTI frame on an RTX 2080 Ti.

    python benchmarks/bench_model.py [--device cpu|cuda] [--preset synth] [--repeat 3]
        [--variants gcfat-sffa-vga,none-none-none] [--skip-waymo] [--threads 1,default]
        [--amp] [--train-batch N]

`--amp` runs under the device's mixed-precision policy (`train.amp: true`: CUDA float16,
CPU bfloat16); `--train-batch N` also times one training step (forward, backward, optimiser
step, with the GradScaler on CUDA) on N copies of the frame and reports its peak memory, e.g.
the waymo preset's per-GPU batch (32 frames over 8 GPUs: 4).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

VARIANTS = [
    "gcfat-sffa-vga",  # AYDIV
    "none-none-none",  # Voxel R-CNN (LiDAR only)
    "gcvit-sffa-vga",
    "swinv2-sffa-vga",
    "conv-sffa-vga",  # without GCFAT
    "gcfat-none-vga",  # without SFFA
    "gcfat-sffa-concat",  # without VGA
    "gcfat-sffa-none",
]


def overrides_for(preset: str, variant: str) -> list[str]:
    """Stage choices of a variant; another image backbone keeps the preset's backbone sizes
    (every config key the two stages share, e.g. embed_dim, depths, heads, window), so the
    ablation rows differ only in the stage."""
    from aydiv_cli import registry
    from aydiv_cli.preset import loader

    ib, fu, rf = variant.split("-")
    out = [
        f"model.image_backbone.name={ib}",
        f"model.fusion.name={fu}",
        f"model.roi_fusion.name={rf}",
    ]
    spec = loader.load_raw(preset).get("model", {}).get("image_backbone", {})
    if ib != "none" and spec.get("name") not in (None, ib):
        fields = registry.get("image_backbone", ib).Config.model_fields
        for k, v in (spec.get("config") or {}).items():
            if k in fields:
                out.append(f"model.image_backbone.config.{k}={json.dumps(v)}")
    return out


def waymo_like_frame(points_frame, image_size=(1920, 1280), cameras=5):
    """A frame with the LiDAR of `points_frame` and five Waymo-like cameras (noise images)."""
    import cv2
    import numpy as np

    from aydiv_cli.frames import CameraImage, Frame

    w, h = image_size
    rng = np.random.default_rng(0)
    small = rng.integers(0, 255, (h // 16, w // 16, 3), dtype=np.uint8)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    data = cv2.imencode(".jpg", img)[1].tobytes()
    K = np.array([[2000.0, 0, (w - 1) / 2], [0, 2000.0, (h - 1) / 2], [0, 0, 1]])
    cam_from_ego_axes = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)
    cams = []
    for i, yaw in enumerate(np.deg2rad([0, 45, -45, 90, -90][:cameras])):
        c, s = np.cos(yaw), np.sin(yaw)
        R_ego_from_cam_body = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = cam_from_ego_axes @ R_ego_from_cam_body.T
        T[:3, 3] = -T[:3, :3] @ np.array([1.5, 0.0, 2.0])
        cams.append(CameraImage(f"cam{i}", data, "jpeg", w, h, K, np.zeros(5), T))
    return Frame(
        "waymo-like/0",
        "waymo-like",
        0,
        np.eye(4),
        points_frame.points,
        cameras=cams,
        boxes=points_frame.boxes,
    )


def measure(args) -> dict:
    """Runs inside the subprocess: build, one warm-up, `repeat` timed predicts."""
    import torch

    from aydiv_cli.config.stage_spec import stage_values
    from aydiv_cli.model.batch import SampleBuilder, collate, image_needs
    from aydiv_cli.model.build import build_detector, build_model
    from aydiv_cli.model.config import ModelConfig
    from aydiv_cli.preset import loader

    torch.manual_seed(0)
    dev = torch.device(args.device)
    synth = loader.load("synth")
    src = synth.preset.source.create("source")
    frame = next(iter(src.frames("val", "00000", limit=1)))
    if args.waymo:
        from aydiv_cli import registry

        raw = loader.load_raw("waymo")["model"]
        cfg = ModelConfig.model_validate(raw)
        for _, kind, spec in stage_values(cfg):
            spec.config = registry.get(kind, spec.name).Config.model_validate(spec.config)
        classes = ["VEHICLE", "PEDESTRIAN", "CYCLIST"]
        det = build_model(cfg, classes)
        builder = SampleBuilder(classes, cfg, *image_needs(cfg))
        frame = waymo_like_frame(frame)
        label = "waymo-sizes gcfat-sffa-vga"
    else:
        loaded = loader.load(args.preset, overrides_for(args.preset, args.variant))
        det = build_detector(loaded)
        builder = SampleBuilder.for_preset(loaded)
        label = args.variant
    t = time.perf_counter()
    sample = builder(frame)
    prep_ms = (time.perf_counter() - t) * 1000
    batch = collate([sample]).to(dev)
    det.to(dev).eval()

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    from aydiv_cli.model.amp import amp_policy

    policy = amp_policy(args.amp, dev)

    def peak_mb() -> float:
        if dev.type == "cuda":
            return torch.cuda.max_memory_allocated() / 2**20
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    with torch.no_grad(), policy.autocast():
        det.predict(batch)
        sync()
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            preds = det.predict(batch)
            sync()
            times.append((time.perf_counter() - t) * 1000)
    peak = peak_mb()
    train = {}
    if args.train_batch:
        train = train_step(det, sample, args.train_batch, policy, dev, sync, peak_mb)
    return {
        "bench": "model",
        "preset": "waymo" if args.waymo else args.preset,
        "variant": label,
        "device": args.device,
        "threads": torch.get_num_threads(),
        "points": int(batch.points.shape[0]),
        "cameras": 0 if batch.cameras is None else int(batch.cameras.valid.sum()),
        "image_input": None
        if batch.cameras is None
        else list(batch.cameras.images.shape[-2:][::-1]),
        "params": det.parameter_counts(),
        "latency_ms_best": round(min(times), 1),
        "latency_ms_median": round(statistics.median(times), 1),
        "repeat": args.repeat,
        "sample_prep_ms": round(prep_ms, 1),
        "detections": int(preds[0]["boxes"].shape[0]),
        "peak_mem_mb": round(peak, 1),
        "peak_mem_kind": "cuda_max_allocated" if dev.type == "cuda" else "process_max_rss",
        "precision": policy.name,
        **train,
    }


def train_step(det, sample, n, policy, dev, sync, peak_mb) -> dict:
    """One warm-up and one timed training step on n copies of `sample`; its peak memory."""
    import benchkit
    import torch

    from aydiv_cli.model.batch import collate

    batch = collate([sample] * n).to(dev)
    det.train()
    opt = torch.optim.AdamW(det.parameters(), lr=1e-4)
    scaler = policy.grad_scaler()
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    ms = []
    for _ in range(2):
        t = time.perf_counter()
        benchkit.train_step(det, batch, opt, policy, scaler)
        sync()
        ms.append((time.perf_counter() - t) * 1000)
    return {"train_batch": n, "train_step_ms": round(ms[-1], 1),
            "train_peak_mem_mb": round(peak_mb(), 1)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--preset", default="synth")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--threads", default="1,default", help="comma list: numbers or 'default'")
    ap.add_argument("--skip-waymo", action="store_true")
    ap.add_argument("--amp", action="store_true", help="the device's mixed precision")
    ap.add_argument("--train-batch", type=int, default=0, help="also time a training step")
    ap.add_argument("--timeout", type=float, default=1800, help="seconds per measurement")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--variant", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--waymo", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(measure(args)), flush=True)
        return

    def fail(extra, threads, **kw) -> None:
        print(json.dumps({"bench": "model", "args": extra, "threads": threads, **kw}), flush=True)

    def run(extra: list[str], threads: str) -> None:
        env = dict(os.environ)
        if threads != "default":
            env["OMP_NUM_THREADS"] = threads
            env["MKL_NUM_THREADS"] = threads
        cmd = [sys.executable, __file__, "--worker", "--device", args.device,
               "--preset", args.preset, "--repeat", str(args.repeat),
               "--train-batch", str(args.train_batch), *(["--amp"] if args.amp else []),
               *extra]  # fmt: skip
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.timeout)
        except subprocess.TimeoutExpired:
            fail(extra, threads, error=f"timed out after {args.timeout} s")
            return
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode != 0 or not lines:
            err = (p.stderr.strip().splitlines() or ["?"])[-1]
            fail(extra, threads, error=err, returncode=p.returncode)
            return
        print(lines[-1], flush=True)

    thread_opts = [t.strip() for t in args.threads.split(",") if t.strip()]
    for v in [v for v in args.variants.split(",") if v]:
        for th in thread_opts:
            run(["--variant", v], th)
    if not args.skip_waymo:
        run(["--waymo"], thread_opts[-1])


if __name__ == "__main__":
    main()
