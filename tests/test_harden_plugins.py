"""A broken plugin is listed as broken with its reason and never affects other commands."""

from __future__ import annotations

import json
import sys

import pytest
from typer.testing import CliRunner

from aydiv_cli import registry
from aydiv_cli.cli import app

MODULE = """
class NotAStage:
    pass

def boom():
    raise RuntimeError("plugin bug")
"""
ENTRY_POINTS = """[aydiv.stages]
nodot = aydiv_broken_plugin:NotAStage
source.notastage = aydiv_broken_plugin:NotAStage
source.afunction = aydiv_broken_plugin:boom
metric.missing = aydiv_broken_plugin_gone:Thing
"""


@pytest.fixture
def broken_plugin(tmp_path):
    (tmp_path / "aydiv_broken_plugin.py").write_text(MODULE)
    info = tmp_path / "aydiv_broken_plugin-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: aydiv-broken-plugin\nVersion: 1.0\n"
    )
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    sys.path.insert(0, str(tmp_path))
    registry.refresh()
    yield
    sys.path.remove(str(tmp_path))
    sys.modules.pop("aydiv_broken_plugin", None)
    registry.refresh()


def invoke(*args):
    return CliRunner().invoke(app, list(args))


def test_broken_entry_points_are_listed_with_their_reasons(broken_plugin):
    r = invoke("stages", "list", "--json")
    assert r.exit_code == 0, r.stderr
    rows = {(s["kind"], s["name"]): s for s in json.loads(r.stdout)["stages"]}
    origin = "aydiv-broken-plugin 1.0"
    assert rows[("?", "nodot")]["error"] == (
        f"entry point 'nodot' from {origin} must be named <kind>.<name>"
    )
    assert rows[("source", "notastage")]["error"].endswith("is not an aydiv Stage class")
    assert "is not an aydiv Stage class" in rows[("source", "afunction")]["error"]
    assert "failed to import: ModuleNotFoundError" in rows[("metric", "missing")]["error"]
    assert "error" not in rows[("source", "kitti")]  # the good ones are still there
    assert invoke("stages", "list").exit_code == 0


def test_a_broken_plugin_does_not_affect_other_commands(broken_plugin):
    r = invoke("presets", "list", "--json")
    assert r.exit_code == 0 and "synth-tiny" in r.stdout
    r = invoke("stages", "list", "--kind", "source", "--json")
    assert r.exit_code == 0
    assert {s["name"] for s in json.loads(r.stdout)["stages"]} >= {"kitti", "notastage"}
    r = invoke("presets", "show", "kitti", "--resolved", "--set", "source.name=notastage")
    assert r.exit_code == 1 and "is not an aydiv Stage class" in r.stderr
    assert "Traceback" not in r.stderr
