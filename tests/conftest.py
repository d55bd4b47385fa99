"""Shared test fixtures: a throw-away plugin distribution, CLI runners, shared-data paths."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from aydiv_cli import registry

torch.set_num_threads(min(2, torch.get_num_threads()))

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
FIXTURES = SHARED / "fixtures"
REFERENCE = SHARED / "reference"

PLUGIN_MODULE = '''
"""A third-party plugin: a source stage that writes small deterministic frames."""
import time
import numpy as np
from aydiv_cli.frames import Boxes, Frame
from aydiv_cli.registry import StageConfig
from aydiv_cli.contracts.source import SourceStage, WorkUnit


class CountingSource(SourceStage):
    """Deterministic random frames for tests of the framework."""

    name = "counting"
    needs_source_dir = False

    class Config(StageConfig):
        units: int = 3
        frames_per_unit: int = 5
        points: int = 100
        seconds_per_frame: float = 0.0
        nan_points: int = 0

    def splits(self):
        return ["train", "val"]

    def point_features(self):
        return ("x", "y", "z", "intensity")

    def units(self, split):
        per_unit = self.config.frames_per_unit
        return [WorkUnit(f"u{i:02d}", per_unit) for i in range(self.config.units)]

    def frames(self, split, unit, limit=None):
        n = self.config.frames_per_unit
        n = n if limit is None else min(limit, n)
        for k in range(n):
            rng = np.random.default_rng([len(split), int(unit[1:]), k])
            time.sleep(self.config.seconds_per_frame)
            pts = rng.uniform(-20, 20, (self.config.points, 4)).astype(np.float32)
            pts[:, 3] = rng.uniform(0, 1, self.config.points)
            pts[: self.config.nan_points, 0] = np.nan
            params = np.c_[rng.uniform(-10, 10, (2, 3)), [[4, 2, 1.5], [0.8, 0.8, 1.7]], [0.1, -2]]
            boxes = Boxes(params, ["VEHICLE", None], ["car", "post"], [10, 0], [1, 2], ["a", "b"])
            ts = 1_000_000 * int(unit[1:]) + 100_000 * k
            yield Frame(f"{split}-{unit}/{ts}", f"{split}-{unit}", ts, np.eye(4), pts, boxes=boxes)
'''

PLUGIN_PRESET = """
name: counting
description: a preset of the test plugin
dataset:
  name: counting
  classes: [VEHICLE, PEDESTRIAN]
source:
  name: counting
  config:
    units: 3
    frames_per_unit: 5
"""


@pytest.fixture(scope="session")
def plugin_dir(tmp_path_factory) -> Path:
    """A plugin distribution (module + dist-info with entry points) put on sys.path."""
    d = tmp_path_factory.mktemp("plugin")
    (d / "aydiv_test_plugin.py").write_text(PLUGIN_MODULE)
    info = d / "aydiv_test_plugin-0.3.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: aydiv-test-plugin\nVersion: 0.3\n")
    (info / "entry_points.txt").write_text(
        "[aydiv.stages]\nsource.counting = aydiv_test_plugin:CountingSource\n"
    )
    (d / "counting.yaml").write_text(textwrap.dedent(PLUGIN_PRESET))
    sys.path.insert(0, str(d))
    registry.refresh()
    yield d
    sys.path.remove(str(d))
    registry.refresh()


def run_aydiv(*args, env_extra=None, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    """Run the installed `aydiv` in a subprocess (as a user's shell would)."""
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run(
        [sys.executable, "-m", "aydiv_cli", *map(str, args)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )


@pytest.fixture
def cli(plugin_dir):
    """`cli(*args)` runs aydiv in a subprocess that also sees the test plugin."""

    def run(*args, **kw):
        env = {"PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
        return run_aydiv(*args, env_extra={**env, **kw.pop("env", {})}, **kw)

    return run


@pytest.fixture
def one_torch_thread():
    """Torch on one thread for the test (`trainkit.one_thread`); use with
    `pytestmark = pytest.mark.usefixtures("one_torch_thread")`."""
    from trainkit import one_thread

    with one_thread():
        yield
