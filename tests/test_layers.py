"""Layers import only downward (docs/ARCHITECTURE.md): checked on the source of the tree."""

from __future__ import annotations

from pathlib import Path

from layering import LAYERS, check_module, check_tree, component, imports

REPO = Path(__file__).resolve().parents[1]


def test_the_tree_imports_only_downward():
    found = check_tree(REPO)
    assert not found, "upward imports:\n" + "\n".join(map(str, found))


def test_every_framework_module_is_placed_in_a_layer():
    modules = [
        p.relative_to(REPO / "src").with_suffix("").as_posix().replace("/", ".")
        for p in (REPO / "src" / "aydiv_cli").rglob("*.py")
    ]
    assert len(modules) > 100
    unplaced = [m for m in (m.removesuffix(".__init__") for m in modules) if component(m) is None]
    assert unplaced == []


def test_function_level_and_name_imports_are_seen():
    src = (
        "import os\n"
        "from aydiv_cli.cache import FrameCache\n"
        "def f():\n"
        "    from aydiv_cli import infer\n"
        "if TYPE_CHECKING:\n"
        "    from aydiv_cli.preset.loader import LoadedPreset\n"
    )
    seen = {m for m, _ in imports(src)}
    assert {"aydiv_cli.cache", "aydiv_cli.cache.FrameCache", "aydiv_cli", "aydiv_cli.infer"} <= seen
    assert "os" not in seen and "aydiv_cli.preset.loader" not in seen  # annotation-only


def test_upward_sideways_and_stage_imports_are_violations():
    train_imports_infer = "def f():\n    from aydiv_cli.infer import infer_run\n"
    assert [v.line for v in check_module("aydiv_cli.train.engine", train_imports_infer)] == [2, 2]
    assert check_module("aydiv_cli.infer", "from aydiv_cli.predict import predict_cache\n") == []
    cache_imports_preset = "from aydiv_cli.preset import loader\n"
    (v, *_) = check_module("aydiv_cli.cache.reader", cache_imports_preset)
    assert v.why == "layer 'cache and value checks' -> 'preset'"
    stage = "from aydiv_stages.roi_fusion.vga import VGA\n"
    assert check_module("aydiv_cli.model.roi_head", stage)[0].why == "the framework imports a stage"
    sideways = "from aydiv_cli.metrics.waymo import evaluate_waymo\n"  # peers in one layer
    assert check_module("aydiv_cli.model.rpn", sideways)
    assert [name for name, _ in LAYERS][0] == "base" and LAYERS[-1][0] == "entry point"
