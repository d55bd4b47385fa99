"""Declared stage capabilities agree with what the stages build, and core code reads them
from the classes (the builder's usage errors come without building anything)."""

from __future__ import annotations

import pytest
import torch

from aydiv_cli import registry
from aydiv_cli.errors import UsageError
from aydiv_cli.model.batch import image_needs
from aydiv_cli.model.build import check_composition
from aydiv_cli.model.image.common import TINY_CONFIGS
from aydiv_cli.preset import loader


@pytest.mark.parametrize("name", registry.names("image_backbone"))
def test_image_backbones_declare_what_they_build(name):
    cls = registry.get("image_backbone", name)
    module = registry.create("image_backbone", name, TINY_CONFIGS.get(name, {})).build()
    assert (module is not None) == cls.provides_features
    if module is not None:
        assert module.uses_depth == cls.uses_depth
        images = torch.zeros(1, 3, 64, 64)
        depth = torch.ones(1, 1, 64, 64) if cls.uses_depth else None
        with torch.no_grad():
            out = module(images, depth)
        assert out.shape == (1, module.out_channels, 64 // module.stride, 64 // module.stride)


@pytest.mark.parametrize("name", registry.names("fusion"))
def test_fusion_stages_declare_whether_they_add_features(name):
    cls = registry.get("fusion", name)
    module = registry.create("fusion", name).build(16, 8, 4)
    assert (module is not None) == cls.adds_features
    assert cls.uses_image == cls.adds_features  # both built-ins: features from the image


def test_roi_fusion_and_depth_capabilities():
    uses = {n: registry.get("roi_fusion", n).uses_image for n in registry.names("roi_fusion")}
    assert uses == {"concat": True, "none": False, "vga": True}
    trained = {n: registry.get("depth", n).needs_training for n in registry.names("depth")}
    assert trained == {"ip_basic": False, "learned": True, "none": False}


def test_image_needs_and_composition_from_the_classes(monkeypatch):
    def no_build(self, *a, **k):
        raise AssertionError("a capability was read by building a module")

    for kind in ("image_backbone", "fusion", "roi_fusion"):
        for name in registry.names(kind):
            monkeypatch.setattr(registry.get(kind, name), "build", no_build)
    full = loader.load("synth-tiny").preset
    assert image_needs(full.model) == (True, True)
    check_composition(full.model, full.dataset.classes)
    gcvit = loader.load("synth-tiny", ["model.image_backbone.name=gcvit"]).preset.model
    assert image_needs(gcvit) == (True, False)
    lidar = ["model.image_backbone.name=none", "model.fusion.name=none"]
    only = loader.load("synth-tiny", [*lidar, "model.roi_fusion.name=none"]).preset
    assert image_needs(only.model) == (False, False)
    with pytest.raises(UsageError, match="roi_fusion vga needs an image_backbone"):
        check_composition(loader.load("synth-tiny", lidar).preset.model, full.dataset.classes)
    unused = ["model.fusion.name=none", "model.roi_fusion.name=none"]
    with pytest.raises(UsageError, match="image_backbone gcfat is unused"):
        check_composition(loader.load("synth-tiny", unused).preset.model, full.dataset.classes)
