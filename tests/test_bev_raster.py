"""BEV rasters of the raw points (model.bev_raster): values per cell, and the detector with
them (`model.bev.raster`) trains a step with the extra BEV input channels."""

from __future__ import annotations

import math

import pytest
import torch

from aydiv_cli.errors import UsageError
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.bev_raster import bev_raster
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

RANGE = (0.0, -2.0, -1.0, 4.0, 2.0, 3.0)


def test_cells_hold_max_intensity_density_and_height():
    # batch, x, y, z, intensity: two points in cell (y=0, x=0) of sample 0, one in
    # (y=1, x=1) of sample 1, one outside the range (dropped)
    pts = torch.tensor(
        [
            [0, 0.5, -1.5, 0.0, 0.2],
            [0, 1.5, -1.0, 1.0, 0.9],
            [1, 2.5, 0.5, 2.0, 0.4],
            [1, 9.0, 0.0, 0.0, 1.0],
        ]
    )
    maps = bev_raster(
        pts, ["intensity_max", "density", "height_max"], ["x", "y", "z", "intensity"],
        RANGE, (2.0, 2.0), (2, 2, 2),
    )  # fmt: skip
    assert maps.shape == (2, 3, 2, 2)
    assert maps[0, 0, 0, 0] == pytest.approx(0.9) and maps[1, 0, 1, 1] == pytest.approx(0.4)
    assert maps[0, 1, 0, 0] == pytest.approx(math.log(3) / math.log(64))
    assert maps[0, 2, 0, 0] == pytest.approx(2.0 / 4.0) and maps[1, 2, 1, 1] == pytest.approx(0.75)
    assert int((maps[:, 1] > 0).sum()) == 2  # the outside point lands nowhere


def test_detector_with_rasters_trains_a_step():
    sets = ["model.bev.raster=[intensity_max, density, height_max]"]
    loaded = loader.load("synth-tiny", sets + ["model.image_backbone.name=none",
                         "model.fusion.name=none", "model.roi_fusion.name=none"])  # fmt: skip
    frames = list(loaded.preset.source.create("source").frames("train", "00000", limit=3))[1:]
    torch.manual_seed(0)
    det = build_detector(loaded)
    plain = build_detector(loader.load("synth-tiny", ["model.image_backbone.name=none",
                           "model.fusion.name=none", "model.roi_fusion.name=none"]))  # fmt: skip
    first = det.bev.blocks[0][1].weight
    assert first.shape[1] == plain.bev.blocks[0][1].weight.shape[1] + 3
    det.train()
    out = det(collate([SampleBuilder.for_preset(loaded)(f) for f in frames]))
    out["total"].backward()
    assert torch.isfinite(out["total"]) and first.grad[:, -3:].abs().sum() > 0


def test_intensity_raster_needs_the_intensity_feature():
    sets = ["model.bev.raster=[intensity_max]", "model.voxel.point_features=[x, y, z]"]
    with pytest.raises(UsageError, match="intensity_max needs intensity"):
        build_detector(loader.load("synth-tiny", sets))
