"""Every stage defined under `stages/` is registered (pyproject entry point and registry), one
stage per file, named after its file: the house rule of CONTRIBUTING.md."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import pytest

from aydiv_cli import registry

tomllib = pytest.importorskip("tomllib")

REPO = Path(__file__).resolve().parents[1]


def declared_entry_points() -> dict[str, str]:
    """`kind.name` -> `module:Class` of pyproject.toml's `aydiv.stages` group."""
    doc = tomllib.loads((REPO / "pyproject.toml").read_text())
    return dict(doc["project"]["entry-points"]["aydiv.stages"])


def stage_classes() -> dict[str, list[type[registry.Stage]]]:
    """module -> the stage classes it defines (a class that sets its own `name`)."""
    out = {}
    for path in sorted((REPO / "stages").rglob("*.py")):
        if path.name == "__init__.py":
            continue
        rel = path.relative_to(REPO / "stages").with_suffix("").parts
        module = importlib.import_module(".".join(["aydiv_stages", *rel]))
        out[module.__name__] = [
            cls
            for _, cls in inspect.getmembers(module, inspect.isclass)
            if issubclass(cls, registry.Stage)
            and cls.__module__ == module.__name__
            and "name" in vars(cls)
        ]
    return out


def unregistered(classes: dict[str, list[type]], entry_points: dict[str, str]) -> list[str]:
    """Stage classes without an entry point `kind.name = "module:Class"`."""
    return [
        f"{module}:{cls.__name__} ({cls.kind}.{cls.name})"
        for module, found in classes.items()
        for cls in found
        if entry_points.get(f"{cls.kind}.{cls.name}") != f"{module}:{cls.__name__}"
    ]


def test_every_stage_under_stages_is_registered():
    classes = stage_classes()
    assert sum(len(c) for c in classes.values()) == 20
    declared = declared_entry_points()
    assert unregistered(classes, declared) == []
    for key, value in declared.items():  # and the installed registry resolves it to that class
        kind, name = key.split(".")
        module, cls_name = value.split(":")
        assert registry.get(kind, name) is getattr(importlib.import_module(module), cls_name)


def test_one_stage_per_file_named_after_it():
    for module, found in stage_classes().items():
        assert len(found) == 1, f"{module} defines {len(found)} stages"
        assert module.rsplit(".", 1)[1] == found[0].name


def test_an_unregistered_stage_is_reported():
    class Extra(registry.Stage):
        kind = "fusion"
        name = "extra"

    classes = {"aydiv_stages.fusion.extra": [Extra]}
    assert unregistered(classes, declared_entry_points()) == [
        "aydiv_stages.fusion.extra:Extra (fusion.extra)"
    ]
    declared = {"fusion.extra": "aydiv_stages.fusion.extra:Extra"}
    assert unregistered(classes, declared) == []
