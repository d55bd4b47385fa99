"""Is a trained run's camera path alive? What the image features and F^SFFA carry per frame.

    python benchmarks/probe_fusion.py runs/full0 runs/full1 --frames 8 --init
    python benchmarks/probe_fusion.py runs/full0 --split val --out benchmarks/results/probe.jsonl

For each run (its preset.yaml and checkpoint: `--checkpoint NAME` in its checkpoints/, default
last.pt) the first `--frames` frames of the split (default: the preset's eval split, read from
the frame cache; `aydiv convert` it first) go through the detector's feature stages in eval
mode, and one JSON line reports:

- `image`: how much the image backbone's output map varies over the image: the standard
  deviation across positions (per channel, RMS over channels) over the map's RMS. About 1
  for a map that describes the picture; near 0 for a map that is the same vector everywhere
  (a camera path that carries nothing: the rest of the model sees a constant).
- `sffa` (models with SFFA): visible voxels, the share whose attention is exactly zero
  (every ReLU weight 0: no image information and no gradient), and for the others how much
  F^SFFA (W_o's output) varies between voxels: the same ratio as above and the median
  cosine to the mean vector.
- with `--init`, the same of a freshly initialised model (seed `train.seed`), for contrast;
  with `--gradient`, that fresh model's gradient at step 0 (train mode, one forward and
  backward of the first two frames): RMS of the loss's gradient at the image backbone's
  output map and over the backbone's parameters.

A run whose image ratio or F^SFFA ratio is below about 0.05 is fusing a constant: its full
model cannot beat LiDAR-only however long it trains.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

FIELDS = ("image_variation", "sffa_dead_share", "sffa_variation", "sffa_cosine_to_mean")


def variation(x):
    """(N, C) -> std across the N rows (RMS over channels) / RMS of x; None for N < 2."""
    if x.shape[0] < 2:
        return None
    rms = x.pow(2).mean().sqrt()
    return float(x.std(0).pow(2).mean().sqrt() / rms) if rms > 0 else 0.0


def probe_model(det, batches) -> dict:
    """The figures of one detector over `batches` (model.batch.Batch), eval mode, no grad."""
    import torch

    seen: dict[str, list] = {"attended": [], "fused": []}
    hooks = []
    if det.fusion is not None:
        hooks.append(det.fusion.norm.register_forward_hook(
            lambda m, i, o: seen["attended"].append(i[0])))  # fmt: skip
        hooks.append(det.fusion.out.register_forward_hook(
            lambda m, i, o: seen["fused"].append(o)))  # fmt: skip
    maps = []
    det.eval()
    try:
        with torch.no_grad():
            for batch in batches:
                feats = det._features(batch)
                if feats["image"] is not None:  # (B, cameras, C, h, w) -> positions x C
                    im = feats["image"][batch.cameras.valid]  # not the padded camera slots
                    maps.append(im.permute(0, 2, 3, 1).reshape(-1, im.shape[1]))
    finally:
        for h in hooks:
            h.remove()
    out: dict = dict.fromkeys(FIELDS)
    if maps:
        out["image_variation"] = _r(variation(torch.cat(maps)))
    if det.fusion is not None:
        visible = sum(a.shape[0] for a in seen["attended"])
        out["sffa_visible_voxels"] = visible
        if visible:
            attended, fused = torch.cat(seen["attended"]), torch.cat(seen["fused"])
            alive = attended.abs().sum(-1) > 0
            out["sffa_dead_share"] = _r(1.0 - float(alive.float().mean()))
            z = fused[alive]
            out["sffa_variation"] = _r(variation(z))
            if z.shape[0]:
                cos = torch.nn.functional.cosine_similarity(z, z.mean(0)[None], dim=-1)
                out["sffa_cosine_to_mean"] = _r(float(cos.median()))
    return out


def gradient_at_image(det, batch) -> dict:
    """Step 0 of a training: RMS gradient of the total loss at the image map and over the
    image backbone's parameters (None for a model without an image backbone)."""
    import torch

    if det.image_backbone is None:
        return {"image_map_grad_rms": None, "image_params_grad_rms": None}
    kept = {}

    def keep(module, inputs, output):
        output.retain_grad()
        kept["map"] = output

    hook = det.image_backbone.register_forward_hook(keep)
    det.train()
    try:
        det(batch)["total"].backward()
    finally:
        hook.remove()
    grads = [p.grad.flatten() for p in det.image_backbone.parameters() if p.grad is not None]
    rms = lambda t: float(t.pow(2).mean().sqrt())  # noqa: E731
    return {"image_map_grad_rms": float(f"{rms(kept['map'].grad):.4g}"),
            "image_params_grad_rms": float(f"{rms(torch.cat(grads)):.4g}")}  # fmt: skip


def _r(v):
    return None if v is None else round(v, 4)


def cached_frames(loaded, cache_dir: Path, split: str | None, frames: int):
    """The first `frames` frames of the run's cached split (a split or role; None: the eval
    split) and the SampleBuilder for that split."""
    from aydiv_cli import evaluate as M
    from aydiv_cli.cache.reader import open_split
    from aydiv_cli.errors import UsageError
    from aydiv_cli.model.batch import SampleBuilder

    p = loaded.preset
    cache_split = M.resolve_split(loaded, split or p.eval.split)
    cache = open_split(cache_dir, p.dataset.name, cache_split)
    if cache is None or len(cache) == 0:
        raise UsageError(
            f"split {cache_split} of {p.dataset.name} is not in the cache {cache_dir} "
            f"(aydiv convert --preset {p.name} --split {cache_split})"
        )
    builder = SampleBuilder.for_split(loaded, cache_dir, cache_split)
    return [cache[i] for i in range(min(frames, len(cache)))], builder


def run_batches(loaded, cache_dir: Path, split: str | None, frames: int):
    """Collated batches of two frames: the first `frames` of the run's cached split."""
    from aydiv_cli.model.batch import collate

    got, builder = cached_frames(loaded, cache_dir, split, frames)
    samples = [builder(f) for f in got]
    return [collate(samples[i : i + 2]) for i in range(0, len(samples), 2)]


def open_run(run: Path, cache_dir: str | None):
    """A run's (preset, frame cache root): the root `aydiv infer --run` finds unless given."""
    from aydiv_cli.cli.run_cache import run_cache_dir
    from aydiv_cli.console import Output
    from aydiv_cli.preset import loader
    from aydiv_cli.rundir import RunDir

    rundir = RunDir.open(run)
    given = Path(cache_dir) if cache_dir else None
    return loader.load_run(rundir), run_cache_dir(rundir, given, Output(json_mode=True))


def trained_detector(run: Path, checkpoint: str, loaded):
    """(checkpoint path, checkpoint, the run's detector with those weights)."""
    from aydiv_cli.model import checkpoints as C
    from aydiv_cli.model.build import build_detector

    path = run / "checkpoints" / checkpoint
    ckpt = C.read(path)
    det = build_detector(loaded)
    C.load_model_state(det, ckpt, path, loaded.preset, loaded.preset.model)
    return path, ckpt, det


def emit(name: str, args, probe_one) -> None:
    """Print `probe_one(run)` per run as a JSON line (one line on stderr and the error's exit
    code for a user mistake); with `args.out`, append the lines there (atomically)."""
    from aydiv_cli.errors import AydivError

    lines = []
    try:
        for run in args.runs:
            rec = probe_one(run)
            print(json.dumps(rec), flush=True)
            lines.append(rec)
    except AydivError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        raise SystemExit(e.exit_code) from None
    if args.out:
        from aydiv_cli.atomic import write_text

        out = Path(args.out)
        old = out.read_text() if out.is_file() else ""
        write_text(out, old + "".join(json.dumps(r) + "\n" for r in lines))


def probe_run(run: Path, args) -> dict:
    import torch

    from aydiv_cli.model.build import build_detector

    loaded, cache_dir = open_run(run, args.cache_dir)
    batches = run_batches(loaded, cache_dir, args.split, args.frames)
    path, ckpt, det = trained_detector(run, args.checkpoint, loaded)
    rec = {"bench": "probe-fusion", "run": str(run), "checkpoint": str(path),
           "step": ckpt.get("global_step"), "frames": sum(b.gt_boxes.shape[0] for b in batches),
           **probe_model(det, batches)}  # fmt: skip
    if args.init:
        torch.manual_seed(loaded.preset.train.seed)
        rec["init"] = probe_model(build_detector(loaded), batches)
    if args.gradient:
        torch.manual_seed(loaded.preset.train.seed)
        rec["init_gradient"] = gradient_at_image(build_detector(loaded), batches[0])
    return rec


def run_parser(doc: str, split: str | None, split_help: str, frames: int):
    """The arguments every run probe takes: runs, checkpoint, split, frames, cache, threads,
    out."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (aydiv train --out)")
    ap.add_argument("--checkpoint", default="last.pt", help="file in RUN/checkpoints/")
    ap.add_argument("--split", default=split, help=split_help)
    ap.add_argument("--frames", type=int, default=frames,
                    help=f"frames to probe (default {frames})")  # fmt: skip
    ap.add_argument("--cache-dir", default=None,
                    help="frame cache root (default: the one the run trained on, as aydiv "
                    "infer --run reads it)")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=None, help="also append the lines to this JSONL file")
    return ap


def run_main(name: str, ap, argv, probe_run) -> None:
    """Parse, check, and `emit` `probe_run(run, args)` for every run."""
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error("--frames must be at least 1")
    import torch

    torch.set_num_threads(args.threads)
    emit(name, args, lambda run: probe_run(run, args))


def main(argv: list[str] | None = None) -> None:
    ap = run_parser(__doc__, None, "split or role (default: the eval split)", 8)
    ap.add_argument("--init", action="store_true", help="also a freshly initialised model")
    ap.add_argument("--gradient", action="store_true",
                    help="also the fresh model's step-0 gradient at the image map")  # fmt: skip
    run_main("probe_fusion", ap, argv, probe_run)


if __name__ == "__main__":
    main()
