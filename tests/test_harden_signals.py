"""Processes and signals through the CLI: `convert --workers 2` killed (-9, SIGTERM, SIGINT,
Ctrl-C while its workers start), and what the next run finds."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest
from procs_kit import alive, children, slow_plugin, start, survivors, temp_files, wait_for

from aydiv_cli import registry
from aydiv_cli.cache.manifest import Manifest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux /proc")


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    d = slow_plugin(tmp_path_factory.mktemp("procs"))
    sys.path.insert(0, str(d))  # for the in-process reruns
    registry.refresh()
    yield d
    sys.path.remove(str(d))
    registry.refresh()


def invoke(*args):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def _convert(plugin, tmp_path, workers="2"):
    return [
        "convert", "--preset", plugin / "slow.yaml", "--split", "train",
        "--cache-dir", tmp_path / "cache", "--workers", workers,
    ]  # fmt: skip


def _start(plugin, tmp_path, unit_seconds: float = 0.3):
    """`aydiv convert --workers 2` of 4 slow units; its workers mark their units."""
    (tmp_path / "markers").mkdir()
    env = {"SLOW_SECONDS": str(unit_seconds), "SLOW_MARKERS": str(tmp_path / "markers")}
    return start(_convert(plugin, tmp_path), tmp_path / "stderr", plugin, env)


def _working(markers, n=2):
    """The pids of the workers that have started a unit (at least n of them)."""
    pids = {int(p.name.split("-")[0]) for p in markers.iterdir()}
    return pids if len(pids) >= n else None


def _manifest(split):
    try:
        return Manifest.read(split)
    except (FileNotFoundError, ValueError):
        return None


def test_kill_9_of_convert_takes_its_workers_and_records_nothing_more(plugin, tmp_path):
    err = tmp_path / "stderr"
    proc = _start(plugin, tmp_path)
    split = tmp_path / "cache" / "slow" / "train"
    try:
        workers = wait_for(lambda: _working(tmp_path / "markers"), proc, 90, "2 workers", err)
        helpers = children(proc.pid)  # the workers, and multiprocessing's resource tracker
        assert workers <= set(helpers)
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, as the OOM killer does
        proc.wait(10)
        assert survivors(workers) == [], "workers outlived their parent"
        shards = sorted(p.name for p in split.glob("frames-*.parquet"))
        before = _manifest(split)
        time.sleep(2.0)  # a unit takes 1.5 s: a surviving worker would finish one by now
        assert not [p for p in helpers if alive(p)], "helpers outlived their parent"
        assert sorted(p.name for p in split.glob("frames-*.parquet")) == shards
        after = _manifest(split)
        assert (after.shards if after else {}) == (before.shards if before else {})
        assert len(shards) < 4
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize(
    "sig,code", [(signal.SIGTERM, 143), pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)]
)
def test_signal_to_the_group_stops_convert_cleanly_and_rerun_completes(plugin, tmp_path, sig, code):
    err = tmp_path / "stderr"
    proc = _start(plugin, tmp_path)
    split = tmp_path / "cache" / "slow" / "train"
    try:
        workers = wait_for(lambda: _working(tmp_path / "markers"), proc, 90, "2 workers", err)
        os.killpg(proc.pid, sig)  # SLURM / Docker / a terminal: the whole process group
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stderr = err.read_text()
    assert rc == code, stderr
    assert "Traceback" not in stderr, stderr
    name = signal.Signals(sig).name
    flat = " ".join(stderr.split())
    assert f"aydiv: interrupted ({name}); to continue, run: aydiv convert --preset" in flat
    assert survivors(workers) == []
    assert temp_files(tmp_path / "cache") == []  # the stopped units removed theirs
    m = _manifest(split)
    recorded = set(m.shards) if m else set()
    assert recorded < {"u00", "u01", "u02", "u03"}
    assert {p.name for p in split.glob("frames-*.parquet")} >= {
        m.shards[u]["file"] for u in recorded
    }

    r = invoke("--verify", "full", *_convert(plugin, tmp_path, "1"), "--json")  # same shards
    assert r.exit_code == 0, r.stderr
    out = json.loads(r.stdout)["splits"][0]
    assert out["complete"] and out["frames"] == 20
    assert out["units_already_complete"] == len(recorded)


# Under load, a SIGINT while the pool's workers spawned used to be lost (the conversion
# completed and exited 0, or went on): the mechanism and its fix, deterministically, in
# tests/test_stop_deferred.py.
def test_ctrl_c_while_workers_start_gives_no_traceback(plugin, tmp_path):
    err = tmp_path / "stderr"
    # units slow enough that the whole conversion cannot finish before the signal lands
    proc = _start(plugin, tmp_path, unit_seconds=5.0)
    try:
        wait_for(lambda: len(children(proc.pid)) >= 2, proc, 90, "worker processes", err)
        os.killpg(proc.pid, signal.SIGINT)  # while they import, before any unit started
        rc = proc.wait(30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stderr = err.read_text()
    assert rc == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert "aydiv: interrupted (SIGINT)" in stderr
