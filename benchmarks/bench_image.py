"""Parameters and forward latency of the image backbones and of SFFA (batch 1).

Prints one JSON line per measurement. `python benchmarks/bench_image.py [--device cuda]
[--threads N] [--repeat R] [--sizes 256x128,512x256,1920x1280] [--backbones gcfat,conv]
[--config paper|tiny|both] [--voxels 20000]`. Sizes are input width x height of one camera;
`paper` is every stage's defaults (C = 64, depths 2/2/6/2, 8 heads, window 7), `tiny` the
synth-tiny values (C = 16, depths 2/2, 2 heads, window 4, out_channels 16). Times are the
best of `--repeat` runs after a warm-up, in eval mode under `torch.inference_mode`; peak
memory is reported on CUDA. A size that runs out of memory is reported with its error.
"""

from __future__ import annotations

import argparse
import json
import math

import torch
from benchkit import best_time

from aydiv_cli import registry
from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.model.image.common import TINY_CONFIGS


def emit(**kw):
    print(json.dumps(kw), flush=True)


def n_params(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def peak_mb(device: str) -> float | None:
    if not device.startswith("cuda"):
        return None
    return round(torch.cuda.max_memory_allocated() / 2**20, 1)


def reset_peak(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def front_camera(width: int, height: int, device: str) -> CameraBatch:
    """One sample, one 90-degree front camera at the ego origin (ego x forward)."""
    f = width / 2 / math.tan(math.radians(45))
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=torch.float64)
    return CameraBatch(
        images=torch.zeros(1, 1, 3, height, width, device=device),
        depth=None,
        K=K[None, None].to(device),
        dist=torch.zeros(1, 1, 5, device=device),
        T_cam_from_ego=T[None, None].to(device),
        image_size=torch.tensor([[[width, height]]], dtype=torch.float32, device=device),
        valid=torch.ones(1, 1, dtype=torch.bool, device=device),
        T_aug_from_ego=torch.eye(4, dtype=torch.float64, device=device)[None],
    )


def bench_backbones(args, common) -> None:
    configs = ["paper", "tiny"] if args.config == "both" else [args.config]
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        for name in args.backbones.split(","):
            for which in configs:
                if which == "tiny" and w * h > 512 * 256:
                    continue
                cfg = TINY_CONFIGS[name] if which == "tiny" else {}
                torch.manual_seed(0)
                model = registry.create("image_backbone", name, cfg).build()
                model = model.to(args.device).eval()
                images = torch.randn(1, 3, h, w, device=args.device)
                depth = torch.rand(1, 1, h, w, device=args.device) * 80

                def run(model=model, images=images, depth=depth):
                    with torch.inference_mode():
                        return model(images, depth)

                rec = {"bench": "image_backbone", "name": name, "config": which, "input": size}
                reset_peak(args.device)
                try:
                    t, _ = best_time(run, args.device, args.repeat)
                    out = run()
                    rec.update(
                        params=n_params(model),
                        out_shape=list(out.shape[1:]),
                        stride=model.stride,
                        latency_ms=round(t * 1e3, 2),
                        peak_mb=peak_mb(args.device),
                    )
                except (RuntimeError, MemoryError) as e:  # out of memory at a large size
                    rec.update(params=n_params(model), error=f"{type(e).__name__}: {e}"[:200])
                emit(**rec, **common)
                del model


def bench_sffa(args, common) -> None:
    """SFFA on `--voxels` voxels in front of one camera, image features at stride 4."""
    w, h, stride, ci, cv = 1920, 1280, 4, 64, 64
    torch.manual_seed(0)
    sffa = registry.create("fusion", "sffa").build(cv, ci, stride).to(args.device).eval()
    cams = front_camera(w, h, args.device)
    n = args.voxels
    g = torch.Generator().manual_seed(0)
    x = torch.rand(n, generator=g) * 70 + 2
    xyz = torch.stack([x, (torch.rand(n, generator=g) - 0.5) * 1.6 * x, torch.rand(n) * 3 - 1.5])
    xyz = xyz.T.contiguous().to(args.device)
    batch = torch.zeros(n, dtype=torch.long, device=args.device)
    feats = torch.randn(n, cv, device=args.device)
    image = torch.randn(1, 1, ci, h // stride, w // stride, device=args.device)

    def run():
        with torch.inference_mode():
            return sffa(feats, xyz, batch, image, cams)

    reset_peak(args.device)
    t, _ = best_time(run, args.device, args.repeat)
    _, visible = run()
    emit(
        bench="sffa",
        voxels=n,
        visible=int(visible.sum()),
        cameras=1,
        image_features=[ci, h // stride, w // stride],
        neighbourhood=sffa.cfg.neighbourhood,
        params=n_params(sffa),
        latency_ms=round(t * 1e3, 2),
        peak_mb=peak_mb(args.device),
        **common,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="256x128,512x256,1920x1280")
    ap.add_argument("--backbones", default="gcfat,gcvit,swinv2,conv")
    ap.add_argument("--config", default="both", choices=["paper", "tiny", "both"])
    ap.add_argument("--voxels", type=int, default=20000)
    ap.add_argument("--skip-sffa", action="store_true")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    common = {"device": args.device, "threads": torch.get_num_threads(), "batch": 1}
    if args.sizes:
        bench_backbones(args, common)
    if not args.skip_sffa:
        bench_sffa(args, common)


if __name__ == "__main__":
    main()
