"""What the heading probes share: the LiDAR-only synth-tiny detector of the world the probes
were measured on (64 train / 16 val frames of world seed 0, the former synth-tiny sizes, or
`ntrain` train frames), its samples and the world augmentation."""

from __future__ import annotations

import numpy as np
import torch

from aydiv_cli.model.batch import SampleBuilder
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

LIDAR = ["model.image_backbone.name=none", "model.fusion.name=none", "model.roi_fusion.name=none"]


def probe_setup(extra: list[str], ntrain: int = 64, first: int | None = None):
    """(loaded, detector, train samples, val samples, rng, world augmentation config): all
    `ntrain` train frames (or the `first` of them) and the 16 val frames, seed 0."""
    sets = [f"source.config.frames.train={ntrain}", "source.config.frames.val=16"]
    loaded = loader.load("synth-tiny", LIDAR + sets + extra)
    src = loaded.preset.source.create("source")
    train = [f for u in src.units("train") for f in src.frames("train", u.name)][:first]
    val = list(src.frames("val", "00000", limit=16))
    torch.set_num_threads(1)
    torch.manual_seed(0)
    det = build_detector(loaded)
    sb = SampleBuilder.for_preset(loaded)
    samples = [sb(f) for f in train], [sb(f) for f in val]
    return loaded, det, *samples, np.random.default_rng(0), loaded.preset.augment.world
