"""`aydiv depth train`: fit the `learned` completion network (depth/network.py).

Supervision (`depth.train.supervision`): `dense` uses the source's dense ground-truth depth
(the synthetic world renders one); `holdout` hides a random share of the sparse input pixels
each step and asks the network to predict them (the only supervision real LiDAR gives
without accumulated multi-sweep maps); `auto` picks dense when every training image has it.
Target depths beyond `max_depth` are ignored.

Determinism and resuming: everything random in step `k` (which images, crops, flips, masks)
is drawn from `numpy.random.default_rng([seed, k])`, and the network is initialised from
`torch.manual_seed(seed)`, so a run resumed from a checkpoint continues exactly as the
uninterrupted run would have. Checkpoints (`<out>/checkpoints/last.pt`, atomic, loadable
with `weights_only=True`) hold the network config and weights, the Adam state, the step,
the RNG states and the training config; the learning rate is a pure function of the step
(cosine from `lr` to `lr * lr_final`), so it needs no scheduler state.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from aydiv_cli import procs
from aydiv_cli.atomic import write_text
from aydiv_cli.cache import FrameCache
from aydiv_cli.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from aydiv_cli.console import Output
from aydiv_cli.depth.config import DepthTrainConfig
from aydiv_cli.depth.network import (
    CompletionNet,
    loss_fn,
    masked_mse,
    pixel_coords,
    prefill_depth,
)
from aydiv_cli.depth.sparse import sparse_depth
from aydiv_cli.depth.weights import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    check_checkpoint,
)
from aydiv_cli.depthmap import DEPTH_SCALE, decode_depth_png
from aydiv_cli.device import resolve_device
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.preset.loader import LoadedPreset
from aydiv_cli.rundir import RunDir

#: train-config keys that may change between a run and its resumption
RESUMABLE_CHANGES = {"steps", "checkpoint_every", "log_every", "memo_mb"}


def lr_at(cfg: DepthTrainConfig, step: int) -> float:
    """Cosine decay from lr (step 0) to lr * lr_final (last step)."""
    t = min(step / max(cfg.steps - 1, 1), 1.0)
    return cfg.lr * (cfg.lr_final + (1 - cfg.lr_final) * 0.5 * (1 + math.cos(math.pi * t)))


@dataclass
class Sample:
    image: np.ndarray  # (H, W, 3) uint8
    sparse: np.ndarray  # (H, W) float32
    gt_q: np.ndarray | None  # (H, W) uint16 metres x 256 as stored, 0 = none (dense supervision)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.image, self.sparse, self.gt_q) if a is not None)

    def gt(self, max_depth: float) -> np.ndarray:
        gt = self.gt_q.astype(np.float32) / DEPTH_SCALE
        gt[gt > max_depth] = 0
        return gt


class TrainImages:
    """The training split's camera images, decoded on demand and kept up to `memo_mb`.

    Kept per image: RGB, sparse depth and the dense GT as its 16-bit values (about 4.5 bytes
    per pixel with GT); the pre-fill is recomputed per step (its input may be masked).
    """

    def __init__(self, cache: FrameCache, cfg: DepthTrainConfig):
        self.cache, self.cfg = cache, cfg
        self.index: list[tuple[int, int]] = []
        has_gt = []
        for i, frame in enumerate(cache):
            for j, cam in enumerate(frame.cameras):
                self.index.append((i, j))
                has_gt.append(cam.depth_gt is not None)
        if not self.index:
            raise DataError(f"{cache.path}: no camera images to train depth completion on")
        if cfg.supervision == "dense" and not all(has_gt):
            raise UsageError(
                f"depth.train.supervision=dense, but {has_gt.count(False)} of {len(has_gt)} "
                f"images in {cache.path} have no dense ground truth; use holdout"
            )
        self.dense = cfg.supervision == "dense" or (cfg.supervision == "auto" and all(has_gt))
        self._memo: dict[int, Sample] = {}
        self._bytes = 0

    def __len__(self) -> int:
        return len(self.index)

    def get(self, k: int) -> Sample:
        s = self._memo.get(k)
        if s is not None:
            return s
        i, j = self.index[k]
        frame = self.cache[i]
        cam = frame.cameras[j]
        sparse = sparse_depth(frame.points, cam)
        gt_q = None
        if self.dense:
            gt_q = np.rint(decode_depth_png(cam.depth_gt) * DEPTH_SCALE).astype(np.uint16)
        s = Sample(cam.decode(), sparse, gt_q)
        if self._bytes + s.nbytes <= self.cfg.memo_mb * 2**20:
            self._memo[k] = s
            self._bytes += s.nbytes
        return s


def make_batch(data: TrainImages, cfg: DepthTrainConfig, step: int, device) -> dict[str, Any]:
    """Step `step`'s batch: a pure function of (seed, step) and the data."""
    rng = np.random.default_rng([cfg.seed, step])
    picks = rng.integers(len(data), size=cfg.batch_size)
    samples = [data.get(int(k)) for k in picks]
    if cfg.crop is not None:
        ch, cw = cfg.crop
    else:
        ch = min(s.sparse.shape[0] for s in samples)
        cw = min(s.sparse.shape[1] for s in samples)
    rgb, sparse, prefill, target, offsets = [], [], [], [], []
    for s in samples:
        h, w = s.sparse.shape
        if h < ch or w < cw:
            raise UsageError(f"depth.train.crop {cfg.crop} is larger than an image ({h}x{w})")
        inp = s.sparse
        if data.dense:
            tgt = s.gt(cfg.max_depth)
        else:
            valid = inp > 0
            hide = valid & (rng.random(inp.shape) < cfg.holdout_fraction)
            tgt = np.where(hide & (inp <= cfg.max_depth), inp, 0).astype(np.float32)
            inp = np.where(hide, 0, inp).astype(np.float32)
        pre = prefill_depth(inp, cfg.network)
        image = s.image
        if cfg.hflip and rng.random() < 0.5:
            image, inp, tgt = image[:, ::-1], inp[:, ::-1], tgt[:, ::-1]
            pre = pre[:, ::-1] if pre is not None else None
        top = int(rng.integers(0, h - ch + 1))
        left = int(rng.integers(0, w - cw + 1))
        win = (slice(top, top + ch), slice(left, left + cw))
        rgb.append(image[win])
        sparse.append(inp[win])
        target.append(tgt[win])
        if pre is not None:
            prefill.append(pre[win])
        offsets.append((top, left, h, w))

    def t(arrs, chw=False):
        x = torch.from_numpy(np.ascontiguousarray(np.stack(arrs)))
        return (x.permute(0, 3, 1, 2).float() / 255 if chw else x[:, None].float()).to(device)

    off = torch.tensor(offsets, dtype=torch.float32)
    return {
        "rgb": t(rgb, chw=True),
        "sparse": t(sparse),
        "prefill": t(prefill) if prefill else None,
        "coords": pixel_coords(ch, cw, len(samples), offset=off).to(device),
        "target": t(target),
    }


def check_run_dir(out_dir: Path, resume: bool) -> None:
    """Fail early: --resume needs a checkpoint, a fresh run must not overwrite one."""
    ckpt_path = RunDir(Path(out_dir)).last_checkpoint
    if resume and not ckpt_path.is_file():
        raise DataError(f"{ckpt_path}: no checkpoint to resume from (drop --resume to start)")
    if not resume and ckpt_path.exists():
        raise UsageError(
            f"{ckpt_path} exists: pass --resume to continue that run, or choose another --out"
        )


def _comparable(train: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in train.items() if k not in RESUMABLE_CHANGES}


def train_depth(
    loaded: LoadedPreset,
    cache: FrameCache,
    out_dir: Path,
    out: Output,
    device: str = "auto",
    resume: bool = False,
    stop_at: int | None = None,
) -> dict[str, Any]:
    """Train (or resume) the learned network; returns a summary dict."""
    cfg = loaded.preset.depth.train
    train_dump = cfg.model_dump(mode="json")
    dev = resolve_device(device)
    run = RunDir(Path(out_dir))
    ckpt_path = run.last_checkpoint
    torch.manual_seed(cfg.seed)
    net = CompletionNet(cfg.network).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = 0
    check_run_dir(run.path, resume)
    if resume:
        state = load_checkpoint(ckpt_path, map_location=dev)
        check_checkpoint(state, ckpt_path)
        if _comparable(state["train"]) != _comparable(train_dump):
            diff = sorted(
                k
                for k in set(state["train"]) | set(train_dump)
                if k not in RESUMABLE_CHANGES and state["train"].get(k) != train_dump.get(k)
            )
            raise UsageError(
                f"{ckpt_path}: was trained with another depth.train config ({', '.join(diff)} "
                "differ); resume with the same preset and overrides, or use another --out"
            )
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        set_rng_state(state["rng"])
        start = int(state["step"])
    stop = max(start, cfg.steps if stop_at is None else min(stop_at, cfg.steps))
    if stop_at is not None and stop_at <= start:
        raise UsageError(f"--stop-at {stop_at}: the run is already at step {start}")
    run.path.mkdir(parents=True, exist_ok=True)
    run.write_preset(loaded)
    _trim_log(run.log_file, start)

    data = TrainImages(cache, cfg)
    out.info(
        f"training depth completion on {len(data)} images of {cache.path} "
        f"({'dense GT' if data.dense else 'held-out LiDAR'} supervision, {dev}), "
        f"steps {start} -> {stop} of {cfg.steps}"
    )
    net.train()
    t0 = time.perf_counter()
    window: list[float] = []
    last_loss = float("nan")
    rmse_window: list[float] = []
    halt = procs.StopRequest()  # Ctrl-C / SIGTERM: checkpoint at the step boundary, stop
    with halt, out.progress("depth train", stop - start, unit="steps") as bar:
        for step in range(start, stop):
            lr = lr_at(cfg, step)
            for group in opt.param_groups:
                group["lr"] = lr
            batch = make_batch(data, cfg, step, dev)
            pred = net(batch["rgb"], batch["sparse"], batch["prefill"], batch["coords"])
            loss = loss_fn(pred, batch["target"], cfg.aux_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            last_loss = float(loss.detach())
            if not math.isfinite(last_loss):
                raise DataError(
                    f"depth training diverged at step {step} (loss {last_loss}); the last good "
                    f"checkpoint is {ckpt_path}; try a lower depth.train.lr"
                )
            window.append(last_loss)
            rmse_window.append(
                math.sqrt(float(masked_mse(pred["depth"].detach(), batch["target"])))
            )
            done = step + 1
            bar.advance(1, status=f"loss {last_loss:.3f}")
            if done % cfg.log_every == 0 or done == stop:
                _log(run.log_file, done, window, rmse_window, lr, time.perf_counter() - t0)
                window, rmse_window = [], []
            if done % cfg.checkpoint_every == 0 or done == stop or halt.requested:
                save_checkpoint(ckpt_path, checkpoint_state(net, opt, done, cfg, loaded))
            if halt.requested:
                stop = done
                break
    seconds = time.perf_counter() - t0
    return {
        "out": str(run.path),
        "checkpoint": str(ckpt_path),
        "start_step": start,
        "step": stop,
        "steps": cfg.steps,
        "complete": stop >= cfg.steps,
        "interrupted": halt.requested is not None,
        "images": len(data),
        "supervision": "dense" if data.dense else "holdout",
        "device": str(dev),
        "seconds": round(seconds, 3),
        "steps_per_s": round((stop - start) / seconds, 3) if seconds > 0 else None,
        "last_loss": last_loss,
        "parameters": sum(p.numel() for p in net.parameters()),
    }


def checkpoint_state(net, opt, step: int, cfg: DepthTrainConfig, loaded: LoadedPreset) -> dict:
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "network": cfg.network.model_dump(mode="json"),
        "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "optimizer": opt.state_dict(),
        "step": step,
        "rng": rng_state(),
        "train": cfg.model_dump(mode="json"),
        "preset": loaded.preset.name,
        "preset_hash": loaded.hash,
    }


def _log(path: Path, step: int, losses, rmses, lr: float, seconds: float) -> None:
    line = {
        "step": step,
        "loss": float(np.mean(losses)),
        "rmse_m": float(np.mean(rmses)),
        "lr": lr,
        "seconds": round(seconds, 3),
    }
    with open(path, "a") as fh:
        fh.write(json.dumps(line) + "\n")


def _trim_log(path: Path, step: int) -> None:
    """Keep only log lines up to `step` (a resumed run rewrites what came after)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line).get("step", 0) <= step:
                keep.append(line)
        except json.JSONDecodeError:
            continue
    write_text(path, "".join(f"{x}\n" for x in keep))
