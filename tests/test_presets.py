"""Presets: base inheritance, --set overrides, validation messages, schema, hashing."""

from __future__ import annotations

import json

import pytest

from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_plugin_preset_validates_stage_config(plugin_dir):
    loaded = loader.load(str(plugin_dir / "counting.yaml"))
    cfg = loaded.preset.source.config
    assert type(cfg).__name__ == "Config" and cfg.units == 3 and cfg.points == 100
    assert loaded.resolved["source"]["config"]["points"] == 100  # defaults filled in
    assert len(loaded.hash) == 16


def test_base_merge_and_overrides(plugin_dir, tmp_path):
    child = write(
        tmp_path,
        "child.yaml",
        f"base: {plugin_dir / 'counting.yaml'}\nsource:\n  config:\n    points: 7\n",
    )
    loaded = loader.load(str(child), ["source.config.units=5", "dataset.classes=[A, B, C]"])
    assert loaded.preset.name == "child"
    assert loaded.preset.source.config.points == 7  # from child
    assert loaded.preset.source.config.frames_per_unit == 5  # from base
    assert loaded.preset.source.config.units == 5  # from --set, typed to int
    assert loaded.preset.dataset.classes == ["A", "B", "C"]
    other = loader.load(str(child), ["source.config.units=6"])
    assert other.hash != loaded.hash


def test_switching_stage_name_drops_old_config():
    merged = loader.merge(
        {"fusion": {"name": "sffa", "config": {"heads": 1}}}, {"fusion": {"name": "none"}}
    )
    assert merged == {"fusion": {"name": "none"}}
    data = {"fusion": {"name": "sffa", "config": {"heads": 1}}}
    loader.apply_override(data, "fusion.name=none")
    assert data == {"fusion": {"name": "none"}}


def test_problems_are_one_line_each_naming_the_key(plugin_dir, tmp_path):
    bad = write(
        tmp_path,
        "bad.yaml",
        f"base: {plugin_dir / 'counting.yaml'}\n"
        "colour: red\n"
        "dataset:\n  classes: []\n"
        "source:\n  config:\n    units: many\n    bogus: 1\n",
    )
    with pytest.raises(UsageError) as e:
        loader.load(str(bad))
    lines = str(e.value).splitlines()
    assert e.value.exit_code == 2
    assert any(line.endswith("colour: unknown key") for line in lines)
    assert any("dataset.classes: List should have at least 1 item" in line for line in lines)
    assert len(lines) == 2  # stage configs are checked once the structure is valid
    fixed = write(
        tmp_path,
        "fixed.yaml",
        bad.read_text().replace("colour: red\n", "").replace("dataset:\n  classes: []\n", ""),
    )
    with pytest.raises(UsageError) as e:
        loader.load(str(fixed))
    lines = str(e.value).splitlines()
    assert len(lines) == 2
    assert any("source.config.units: Input should be a valid integer" in x for x in lines)
    assert any(x.endswith("source.config.bogus: unknown key") for x in lines)


def test_unknown_stage_and_unknown_preset(plugin_dir, tmp_path):
    p = write(tmp_path, "p.yaml", "dataset: {name: d, classes: [A]}\nsource: {name: countng}\n")
    with pytest.raises(UsageError, match=r"source.name: unknown source stage 'countng'.*counting"):
        loader.load(str(p))
    with pytest.raises(UsageError, match="unknown preset 'synht'.*did you mean 'synth'"):
        loader.load("synht")
    with pytest.raises(UsageError, match="does not exist"):
        loader.load(str(tmp_path / "missing.yaml"))


def test_bad_yaml_and_bad_override(tmp_path):
    p = write(tmp_path, "broken.yaml", "dataset: [unclosed\n")
    with pytest.raises(UsageError, match="not valid YAML"):
        loader.load(str(p))
    with pytest.raises(UsageError, match="expected dotted.key=value"):
        loader.apply_override({}, "novalue")


def test_base_cycle_is_reported(tmp_path):
    write(tmp_path, "a.yaml", "base: b.yaml\n")
    write(tmp_path, "b.yaml", "base: a.yaml\n")
    with pytest.raises(UsageError, match="cycle"):
        loader.load(str(tmp_path / "a.yaml"))


def test_builtin_presets_all_validate():
    names = loader.builtin_names()
    assert {"synth", "synth-tiny", "kitti", "av2", "waymo"} <= set(names)
    for name in names:
        loaded = loader.load(name)
        assert loaded.preset.name == name


def test_schema_lists_stage_options(plugin_dir):
    schema = loader.json_schema()
    src = schema["properties"]["source"]["oneOf"]
    names = {o["properties"]["name"]["const"] for o in src}
    assert {"synth", "counting"} <= names
    assert "source.counting" in schema["$defs"]
    json.dumps(schema)


def test_cli_bad_override_exits_2_without_traceback(cli):
    r = cli("presets", "show", "synth-tiny", "--set", "dataset.classes=5")
    assert r.returncode == 2
    assert "dataset.classes" in r.stderr and "Traceback" not in r.stderr
    r = cli("presets", "show", "synth-tiny", "--resolved", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["name"] == "synth-tiny" and len(doc["hash"]) == 16
