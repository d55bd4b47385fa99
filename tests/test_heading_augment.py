"""The LiDAR heading cue survives every augmentation: after world flips (x and y), rotation and
scaling, per-object noise and ground-truth sampling from the database, the retro-reflective
front face of vehicles and cyclists (intensity > 0.85; their bodies return at most 0.7) still
lies on the +x face of the box, the face the box's yaw points to."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trainkit import micro_cache, micro_preset

from aydiv_cli.cache import FrameCache
from aydiv_cli.data.augment import Augmenter
from aydiv_cli.data.dataset import TrainDataset
from aydiv_cli.data.gtdb import ensure_database
from aydiv_cli.preset import loader

pytestmark = pytest.mark.usefixtures("one_torch_thread")

BRIGHT = 0.85
FACE = 0.15  # metres from the end face that count as on it (surface points lie on it)
STRONG_WORLD = [
    "augment.world.flip_x=0.5",
    "augment.world.flip_y=0.5",
    f"augment.world.rotation=[{-math.pi},{math.pi}]",
    "augment.world.scale=[0.8,1.2]",
]
ONLY = {
    "world": ["augment.gt_sampling.enabled=false", "augment.object_noise.enabled=false"],
    "object_noise": [
        "augment.gt_sampling.enabled=false",
        "augment.world.flip_y=0",
        "augment.world.rotation=[0,0]",
        "augment.world.scale=[1,1]",
        f"augment.object_noise.rotation=[{-math.pi},{math.pi}]",
    ],
    "gt_sampling": [
        "augment.object_noise.enabled=false",
        "augment.world.flip_y=0",
        "augment.world.rotation=[0,0]",
        "augment.world.scale=[1,1]",
    ],
    "all": [],
}


def end_face_counts(points: np.ndarray, boxes: np.ndarray):
    """Per box: bright points on its +x end face and on its -x end face (M,), (M,)."""
    d = points[None, :, :3].astype(np.float64) - boxes[:, None, :3]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = c * d[..., 0] + s * d[..., 1]
    y = -s * d[..., 0] + c * d[..., 1]
    half = boxes[:, None, 3:6] / 2 + 0.05
    inside = (np.abs(x) <= half[..., 0]) & (np.abs(y) <= half[..., 1])
    inside &= np.abs(d[..., 2]) <= half[..., 2]
    bright = inside & (points[None, :, 3] > BRIGHT)
    front = bright & (x > half[..., 0] - 0.05 - FACE)
    back = bright & (x < -(half[..., 0] - 0.05 - FACE))
    return front.sum(1), back.sum(1)


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


@pytest.mark.parametrize("which", list(ONLY))
def test_front_face_stays_on_the_heading_side(micro, which):
    preset, root = micro
    loaded = loader.load(str(preset), STRONG_WORLD + ONLY[which])
    p = loaded.preset
    cache = FrameCache(root / "synth-micro" / "train")
    classes = p.dataset.classes
    aug = Augmenter(p.augment, classes, p.model.voxel.point_range, ensure_database(cache))
    from aydiv_cli.model.batch import SampleBuilder

    builder = SampleBuilder(classes, p.model, False, False)
    ds = TrainDataset(cache, builder, aug, 0, p.model.voxel.point_range)
    cued = [classes.index("VEHICLE"), classes.index("CYCLIST")]
    front = back = boxes = 0
    pasted = moved = 0
    for epoch in range(4):
        for i in range(len(cache)):
            frame, stats = aug.frame(cache[i], ds.rngs(epoch, i)[:2])
            pasted, moved = pasted + stats["pasted"], moved + stats["moved"]
            s = ds[(epoch, i)]
            keep = np.isin(s.labels, cued)
            f, b = end_face_counts(s.points, s.boxes[keep])
            front, back, boxes = front + f.sum(), back + b.sum(), boxes + int((f > 0).sum())
    assert boxes >= 10 and front >= 3 * boxes
    assert back == 0, f"{back} bright points on the back faces ({front} on the front ones)"
    if which in ("gt_sampling", "all"):
        assert pasted > 20
    if which in ("object_noise", "all"):
        assert moved > 0
