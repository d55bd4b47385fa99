"""SIGTERM to the process group of `aydiv ablate` and `aydiv depth --workers 2` (slow: a
training, a larger synthetic split)."""

from __future__ import annotations

import json
import os
import signal
import sys

import pytest
from procs_kit import children, start, survivors, temp_files, wait_for
from trainkit import micro_cache, micro_preset, read_jsonl

from aydiv_cli.checkpoint import load_checkpoint

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux /proc"),
]


def _stop(proc, sig=signal.SIGTERM, timeout=120) -> int:
    try:
        os.killpg(proc.pid, sig)
        return proc.wait(timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_sigterm_to_ablate_saves_the_row_and_names_the_command(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    matrix = tmp_path / "m.yaml"
    matrix.write_text("rows:\n  lidar_only: [model.fusion.name=none]\n")
    out = tmp_path / "out"
    args = ["ablate", "--preset", preset, "--matrix", matrix, "--out", out, "--cache-dir", cache,
            "--loader-workers", "2", "--set", "train.epochs=3",
            "--set", "train.val.every=0"]  # fmt: skip
    log = out / "lidar_only" / "seed-0" / "metrics.jsonl"
    err = tmp_path / "stderr"
    proc = start(args, err)

    def steps():
        try:
            return [r for r in read_jsonl(log) if r["kind"] == "step"]
        except (OSError, ValueError):
            return []

    wait_for(lambda: len(steps()) >= 2, proc, 240, "two training steps", err)
    rc = _stop(proc)
    stderr = err.read_text()
    assert rc == 143, stderr[-2000:]
    assert "Traceback" not in stderr
    assert "Rerun the same command to continue: aydiv ablate --preset" in " ".join(stderr.split())
    ck = load_checkpoint(log.parent / "checkpoints" / "last.pt")
    assert ck["global_step"] == steps()[-1]["global_step"] >= 2
    assert json.loads((out / "ablation.json").read_text())["complete"] is False
    assert temp_files(out) == []


def test_sigterm_to_depth_with_workers_stops_cleanly(tmp_path_factory, tmp_path):
    preset = micro_preset(tmp_path_factory)
    cache = tmp_path / "cache"
    args = ["depth", "--preset", preset, "--split", "train", "--cache-dir", cache,
            "--workers", "2", "--set", "source.config.frames.train=48"]  # fmt: skip
    err = tmp_path / "stderr"
    proc = start(args, err)
    out_dirs = lambda: list((cache / "synth-micro" / "train").glob("depth-*"))  # noqa: E731
    # the frame cache is generated inline first; then the depth workers start
    wait_for(lambda: out_dirs() and len(children(proc.pid)) >= 3, proc, 240, "depth workers", err)
    workers = children(proc.pid)
    rc = _stop(proc)
    stderr = err.read_text()
    assert rc == 143, stderr[-2000:]
    assert "Traceback" not in stderr
    assert "aydiv: interrupted (SIGTERM); to continue, run: aydiv depth" in " ".join(stderr.split())
    assert survivors(workers) == []  # workers and multiprocessing's resource tracker
    assert temp_files(cache) == []
