"""SIGTERM to the process group of `aydiv train` with DataLoader workers (what SLURM, Docker
and Kubernetes send): exit 143, a resumable checkpoint, the resume command, no traceback."""

from __future__ import annotations

import os
import signal
import sys

import pytest
from procs_kit import children, start, survivors, temp_files, wait_for
from trainkit import micro_cache, micro_preset, one_thread, read_jsonl

from aydiv_cli.checkpoint import load_checkpoint

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux /proc")


def _steps(log):
    return [r for r in read_jsonl(log) if r["kind"] == "step"] if log.exists() else []


def test_sigterm_to_train_with_loader_workers_checkpoints_and_resumes(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    run = tmp_path / "run"
    overrides = ["--set", "train.epochs=3", "--set", "train.val.every=0"]
    args = ["train", "--preset", preset, "--cache-dir", cache, "--out", run,
            "--loader-workers", "2", "--threads", "1", *overrides]  # fmt: skip
    err = tmp_path / "stderr"
    proc = start(args, err)
    log = run / "metrics.jsonl"
    try:
        wait_for(lambda: len(_steps(log)) >= 2, proc, 180, "two training steps", err)
        loader_workers = children(proc.pid)
        assert len(loader_workers) >= 2
        os.killpg(proc.pid, signal.SIGTERM)
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    stderr = err.read_text()
    assert rc == 143, stderr[-2000:]
    assert "Traceback" not in stderr, stderr[-2000:]
    flat = " ".join(stderr.replace(f"--out \n{run}", f"--out {run}").split())
    hint = (f"continue with: aydiv train --preset {preset} --out {run} --cache-dir {cache} "
            "--set train.epochs=3 --set train.val.every=0 --resume")  # fmt: skip
    assert hint in flat, flat[-1500:]
    assert survivors(loader_workers) == []
    assert temp_files(run) == []
    ck = load_checkpoint(run / "checkpoints/last.pt")
    k = ck["global_step"]
    assert 2 <= k < 12 and _steps(log)[-1]["global_step"] == k
    assert read_jsonl(log)[-1] == {**read_jsonl(log)[-1], "event": "stop", "reason": "interrupted"}

    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    resume = ["train", "--out", run, "--resume", "--cache-dir", cache, "--loader-workers", "0",
              "--max-steps", k + 1, "--json"]  # fmt: skip
    with one_thread():
        r = CliRunner().invoke(app, [str(a) for a in resume])
    assert r.exit_code == 0, r.stderr
    assert [s["global_step"] for s in _steps(log)] == list(range(1, k + 2))
    assert load_checkpoint(run / "checkpoints/last.pt")["global_step"] == k + 1
