"""`--set train.epochs=N` on a preset that sets `train.steps`: one clear line, not a schedule
that silently stays as it was."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader


@pytest.fixture
def steps_preset(tmp_path):
    path = tmp_path / "by-steps.yaml"
    path.write_text("base: synth-tiny\ntrain: {steps: 40}\n")
    return path


def test_epochs_override_under_a_steps_preset_is_an_error(steps_preset):
    with pytest.raises(UsageError) as e:
        loader.load(str(steps_preset), ["train.epochs=3"])
    assert "train.steps=40" in str(e.value) and "--set train.steps=null" in str(e.value)


def test_epochs_override_with_steps_cleared_or_steps_override_is_fine(steps_preset):
    p = loader.load(str(steps_preset), ["train.epochs=3", "train.steps=null"]).preset
    assert (p.train.epochs, p.train.steps) == (3, None)
    p = loader.load(str(steps_preset), ["train.epochs=3", "train.steps=80"]).preset
    assert p.train.steps == 80
    assert loader.load(str(steps_preset)).preset.train.steps == 40
    # an epochs preset takes the override as before
    assert loader.load("synth-tiny", ["train.epochs=3"]).preset.train.epochs == 3


def test_cli_names_the_keys_and_exits_2(steps_preset):
    r = CliRunner().invoke(app, ["presets", "show", str(steps_preset), "--set", "train.epochs=3"])
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert "train.epochs has no effect" in r.output and "train.steps=40" in r.output
