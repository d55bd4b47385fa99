"""Helpers of the train / augment / infer tests: a micro synthetic preset and its cache.

`synth-micro` is synth-tiny with 8 training and 4 validation frames and the LiDAR-only model
(fast steps); its cache is converted once per test session and shared by every test file.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import torch

from aydiv_cli.cache import FrameCache
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.checkpoints import FORMAT, stages_of
from aydiv_cli.preset import loader

MICRO = """
base: synth-tiny
description: synth-tiny cut down for tests
dataset: {name: synth-micro}
source:
  config:
    frames: {train: 8, val: 4}
    frames_per_shard: 4
model:
  image_backbone: {name: none}
  fusion: {name: none}
  roi_fusion: {name: none}
train:
  epochs: 2
  batch_size: 2
  log_every: 1
  val: {every: 1, batch_size: 2}
infer:
  tta: {views: ""}  # plain inference: the tests compare it with model.predict
"""


@contextlib.contextmanager
def one_thread():
    """Torch on one thread: spconv's CPU kernels are not deterministic with more (and on a
    shared 2-core machine much slower), and exact resume needs deterministic kernels."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def micro_preset(tmp_path_factory) -> Path:
    base = tmp_path_factory.getbasetemp() / "trainkit"
    base.mkdir(exist_ok=True)
    path = base / "synth-micro.yaml"
    if not path.exists():
        path.write_text(MICRO)
    return path


def micro_cache(tmp_path_factory) -> Path:
    """The cache root holding synth-micro/{train,val} (converted on first use)."""
    preset = micro_preset(tmp_path_factory)
    root = tmp_path_factory.getbasetemp() / "trainkit" / "cache"
    loaded = loader.load(str(preset))
    for split in ("train", "val"):
        try:
            FrameCache(root / "synth-micro" / split)
        except Exception:
            convert_split(loaded, root, split, Output(json_mode=True))
    return root


def fresh_checkpoint(loaded, path: Path, seed: int = 0) -> dict:
    """A training-format checkpoint of a freshly initialised model (no training)."""
    from aydiv_cli.checkpoint import save_checkpoint

    torch.manual_seed(seed)
    model = build_detector(loaded)
    state = {
        "format": FORMAT,
        "model": model.state_dict(),
        "epoch": 0,
        "step": 0,
        "global_step": 0,
        "preset": loaded.preset.name,
        "preset_hash": loaded.hash,
        "stages": stages_of(loaded.preset.model),
    }
    save_checkpoint(path, state)
    return state


def read_jsonl(path: Path) -> list[dict]:
    import json

    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def state_close(a: dict, b: dict, atol=1e-6) -> list[str]:
    """Names of tensors that differ between two state dicts."""
    bad = []
    for k, v in a.items():
        w = b[k]
        if isinstance(v, torch.Tensor) and (
            v.shape != w.shape or not torch.allclose(v.double(), w.double(), atol=atol)
        ):
            bad.append(k)
    return bad
