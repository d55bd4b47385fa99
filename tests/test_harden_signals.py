"""Processes and signals through the CLI: `convert --workers 2` killed (-9, SIGTERM, SIGINT,
Ctrl-C while its workers start), and what the next run finds."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest
from procs_kit import alive, children, run, slow_plugin, start, temp_files, wait_for

from aydiv_cli.cache.manifest import Manifest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux /proc")


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    return slow_plugin(tmp_path_factory.mktemp("procs"))


def _convert(plugin, tmp_path, seconds=0.3):
    markers = tmp_path / "markers"
    markers.mkdir(exist_ok=True)
    return [
        "convert", "--preset", plugin / "slow.yaml", "--split", "train",
        "--cache-dir", tmp_path / "cache", "--workers", "2",
        "--set", f"source.config.marker_dir={markers}",
        "--set", f"source.config.seconds_per_frame={seconds}",
    ]  # fmt: skip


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
    proc = start(_convert(plugin, tmp_path), err, plugin)
    split = tmp_path / "cache" / "slow" / "train"
    try:
        workers = wait_for(lambda: _working(tmp_path / "markers"), proc, 90, "2 workers", err)
        helpers = children(proc.pid)  # the workers, and multiprocessing's resource tracker
        assert workers <= set(helpers)
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, as the OOM killer does
        proc.wait(10)
        deadline = time.time() + 5
        while time.time() < deadline and any(alive(p) for p in workers):
            time.sleep(0.05)
        assert not [p for p in workers if alive(p)], "workers outlived their parent"
        shards = sorted(p.name for p in split.glob("frames-*.parquet"))
        before = _manifest(split)
        time.sleep(2.0)  # a unit takes 1.5 s: a surviving worker would finish one by now
        assert not [p for p in helpers if alive(p)], "helpers outlived their parent"
        assert sorted(p.name for p in split.glob("frames-*.parquet")) == shards == []
        after = _manifest(split)
        assert (after.shards if after else {}) == (before.shards if before else {}) == {}
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_to_the_group_stops_convert_cleanly_and_rerun_completes(plugin, tmp_path, sig, code):
    err = tmp_path / "stderr"
    args = _convert(plugin, tmp_path)
    proc = start(args, err, plugin)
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
    assert not [p for p in workers if alive(p)]
    assert temp_files(tmp_path / "cache") == []  # the stopped units removed theirs
    m = _manifest(split)
    recorded = set(m.shards) if m else set()
    assert recorded < {"u00", "u01", "u02", "u03"}
    assert {p.name for p in split.glob("frames-*.parquet")} >= {
        m.shards[u]["file"] for u in recorded
    }

    r = run(["--verify", "full", *args, "--json"], plugin)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)["splits"][0]
    assert out["complete"] and out["frames"] == 20
    assert out["units_already_complete"] == len(recorded)


def test_ctrl_c_while_workers_start_gives_no_traceback(plugin, tmp_path):
    err = tmp_path / "stderr"
    proc = start(_convert(plugin, tmp_path), err, plugin)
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
