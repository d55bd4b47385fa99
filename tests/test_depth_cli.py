"""`aydiv depth`, `depth train`, `depth eval` in a shell: results, exit codes, one-line errors."""

from __future__ import annotations

import json
import os
import sys

import pytest
from test_depth import TEST_PRESET
from typer.testing import CliRunner

from aydiv_cli import registry
from aydiv_cli.cli import app

REALISH_MODULE = '''
"""A source that needs a dataset directory (like kitti / av2 / waymo)."""
from aydiv_cli.contracts.source import SourceStage, WorkUnit


class RealishSource(SourceStage):
    """Stands in for a real dataset's source."""

    name = "realish"

    def splits(self):
        return ["train", "val"]

    def point_features(self):
        return ("x", "y", "z", "intensity")

    def units(self, split):
        return [WorkUnit("u0", 1)]

    def frames(self, split, unit, limit=None):
        return iter(())
'''

REALISH_PRESET = """
description: a real-data-like preset
dataset: {name: realish, classes: [VEHICLE]}
source: {name: realish}
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory, plugin_dir):
    """Presets, a second plugin (realish) and the PYTHONPATH that shows both plugins."""
    d = tmp_path_factory.mktemp("depth-cli")
    (d / "aydiv_test_realish.py").write_text(REALISH_MODULE)
    info = d / "aydiv_test_realish-0.1.dist-info"
    info.mkdir()
    meta = "Metadata-Version: 2.1\nName: aydiv-test-realish\nVersion: 0.1\n"
    (info / "METADATA").write_text(meta)
    (info / "entry_points.txt").write_text(
        "[aydiv.stages]\nsource.realish = aydiv_test_realish:RealishSource\n"
    )
    (d / "realish.yaml").write_text(REALISH_PRESET)
    (d / "depth-test.yaml").write_text(TEST_PRESET)
    path = os.pathsep.join([str(d), str(plugin_dir), os.environ.get("PYTHONPATH", "")])
    sys.path.insert(0, str(d))
    registry.refresh()
    yield {"dir": d, "preset": d / "depth-test.yaml", "env": {"PYTHONPATH": path}}
    sys.path.remove(str(d))
    registry.refresh()


class Run:
    def __init__(self, result):
        self.returncode = result.exit_code
        self.stdout, self.stderr = result.stdout, result.stderr
        self.exception = result.exception


def run(*args) -> Run:
    """`aydiv ARGS` in this process (no interpreter start-up: the shared machine is slow)."""
    r = Run(CliRunner().invoke(app, [str(a) for a in args]))
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r


def one_error_line(r) -> str:
    """The one `aydiv: error:` line, however long."""
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("aydiv: error: "), r.stderr
    return lines[0]


def test_depth_writes_cache_with_pictures_and_json(cli, env, tmp_path):
    cache = tmp_path / "cache"
    r = cli("depth", "--preset", env["preset"], "--cache-dir", cache, "--split", "val",
            "--viz", tmp_path / "viz", "--viz-frames", "2", "--json", env=env["env"])  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    (s,) = doc["splits"]
    assert doc["method"] == "ip_basic" and s["complete"] and s["frames"] == 4
    assert s["images"] == 4 and s["dense_density"] > 0.99 and s["units_written"] == 1
    assert len(list((tmp_path / "viz").glob("*.png"))) == 2
    # eval on the same data: KITTI metrics overall and by band, dense GT from the synth world
    r = run("depth", "eval", "--preset", env["preset"], "--cache-dir", cache, "--json")
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    assert ev["gt"] == "dense" and ev["images"] == 4 and ev["method"] == "ip_basic"
    assert 300 < ev["overall"]["rmse_mm"] < 3000 and ev["overall"]["coverage"] == 1.0
    assert list(ev["bands"]) == ["[0,10)", "[10,30)", "[30,50)", "[50,inf)"]
    r = run("depth", "eval", "--preset", env["preset"], "--cache-dir", cache, "--json",
            "--method", "none", "--gt", "lidar")  # fmt: skip
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    assert ev["gt"] == "lidar" and ev["overall"]["coverage"] == 0.0  # nothing held out is given


def test_bad_input_is_one_line_and_an_exit_code(env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cache = tmp_path / "cache"
    r = run("depth", "--preset", env["preset"], "--method", "nope", "--cache-dir", cache)
    assert r.returncode == 2
    assert "depth.method.name: unknown depth stage 'nope'" in one_error_line(r)
    r = run("depth", "eval", "--preset", env["preset"], "--method", "learned", "--cache-dir",
            cache)  # fmt: skip
    assert r.returncode == 1
    line = one_error_line(r)
    assert "aydiv-data/runs/depth-depth-test/checkpoints/last.pt: no such checkpoint" in line
    assert f"aydiv depth train --preset {env['preset']}" in line
    r = run("depth", "--preset", env["dir"] / "realish.yaml", "--cache-dir", cache)  # fmt: skip
    assert r.returncode == 1
    assert (
        f"aydiv convert --preset {env['dir'] / 'realish.yaml'} --split train --source-dir DIR "
        f"--cache-dir {cache}" in one_error_line(r)
    )
    r = run("depth")
    assert r.returncode == 2 and "needs --preset" in one_error_line(r)
    r = run("depth", "train", "--preset", env["preset"], "--out", tmp_path / "run", "--resume",
            "--cache-dir", cache)  # fmt: skip
    assert r.returncode == 1 and "no checkpoint to resume from" in one_error_line(r)


def test_frames_without_cameras_warn_and_get_empty_entries(env, plugin_dir, tmp_path):
    cache = tmp_path / "cache"
    r = run("convert", "--preset", plugin_dir / "counting.yaml", "--cache-dir", cache,
            "--split", "train",)  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = run(
        "depth",
        "--preset",
        plugin_dir / "counting.yaml",
        "--cache-dir",
        cache,
        "--split",
        "train",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    (s,) = json.loads(r.stdout)["splits"]
    assert s["frames"] == 15 and s["images"] == 0 and s["frames_without_cameras"] == 15
    assert s["complete"] and r.stderr.count("no camera images, so no depth maps") == 15


def test_depth_train_and_resume(env, tmp_path):
    cache, run_dir = tmp_path / "cache", tmp_path / "run"
    small = ["--set", "depth.train.batch_size=1", "--set", "depth.train.crop=[32,64]",
             "--set", "depth.train.network.channels=[4,8]"]  # fmt: skip
    base = ["depth", "train", "--preset", env["preset"], "--out", run_dir, "--cache-dir", cache,
            "--device", "cpu", *small]  # fmt: skip
    r = run(*base, "--set", "depth.train.steps=2", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["step"] == 2 and doc["complete"] and (run_dir / "preset.yaml").is_file()
    r = run(*base, "--set", "depth.train.steps=2")
    assert r.returncode == 2 and "pass --resume" in one_error_line(r)
    r = run(*base, "--set", "depth.train.steps=3", "--resume", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert (doc["start_step"], doc["step"]) == (2, 3)
    ckpt = run_dir / "checkpoints" / "last.pt"
    r = run(
        "depth",
        "eval",
        "--preset",
        env["preset"],
        "--cache-dir",
        cache,
        "--method",
        "learned",
        "--set",
        f"depth.method.config.checkpoint={ckpt}",
        "--json",
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["overall"]["rmse_mm"] > 0
    # the learned stage writes its own cache, keyed by the checkpoint's content
    learned = ["--method", "learned", "--set", f"depth.method.config.checkpoint={ckpt}"]
    r = run("depth", "--preset", env["preset"], "--cache-dir", cache, *learned, "--split", "val",
            "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    (s,) = json.loads(r.stdout)["splits"]
    assert s["complete"] and s["images"] == 4 and "depth-learned-" in s["path"]
