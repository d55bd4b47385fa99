"""The detector's data pipeline uses the preset's depth method (cached or on the fly)."""

from __future__ import annotations

import numpy as np
import pytest

from aydiv_cli.console import Output
from aydiv_cli.convert import ensure_split
from aydiv_cli.depth.build import build_depth_cache
from aydiv_cli.depth.cache import DepthCache
from aydiv_cli.depth.maps import make_stage
from aydiv_cli.depth.sparse import sparse_depth
from aydiv_cli.model.batch import SampleBuilder, image_needs, resize_depth
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

SMALL = [
    "dataset.name=synth-tiny-depthwire",
    "source.config.frames={train: 2, val: 2}",
    "source.config.frames_per_shard=2",
]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    cache_dir = tmp_path_factory.mktemp("cache")
    loaded = loader.load("synth-tiny", SMALL)
    frames = ensure_split(loaded, cache_dir, "val", Output())
    return loaded, cache_dir, frames


def test_gcfat_gets_the_preset_depth_method_on_the_fly(setup):
    loaded, cache_dir, frames = setup
    assert build_detector(loaded).image_backbone.uses_depth
    assert image_needs(loaded.preset.model) == (True, True)
    builder = SampleBuilder.for_split(loaded, cache_dir, "val")
    assert builder.depth_stage.name == "ip_basic" and builder.depth_cache is None
    frame = frames[0]
    cam = frame.cameras[0]
    sparse = sparse_depth(frame.points, cam)
    dense = make_stage(loaded).complete(sparse, cam.decode())
    sample = builder(frame)
    want = resize_depth(dense, *loaded.preset.model.image.size)
    np.testing.assert_allclose(sample.depth[0, 0], want, atol=1e-6)
    assert (sample.depth[0, 0] > 0).mean() > 2 * (resize_depth(sparse, 256, 128) > 0).mean()


def test_a_written_depth_cache_is_used(setup):
    loaded, cache_dir, frames = setup
    stage = make_stage(loaded)
    build_depth_cache(loaded, cache_dir, "val", Output(), stage)
    builder = SampleBuilder.for_split(loaded, cache_dir, "val")
    assert isinstance(builder.depth_cache, DepthCache)
    frame = frames[1]
    cached = builder.depth_cache.get(frame.frame_id, frame.cameras[0].name)
    np.testing.assert_array_equal(
        builder(frame).depth[0, 0], resize_depth(cached, *loaded.preset.model.image.size)
    )


def test_models_without_depth_get_no_depth_source(setup):
    loaded, cache_dir, _ = setup
    lidar = loader.load("synth-tiny", [*SMALL, "model.image_backbone.name=conv"])
    builder = SampleBuilder.for_split(lidar, cache_dir, "val")
    assert builder.depth_stage is None and builder.depth_cache is None
