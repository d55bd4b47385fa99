"""`aydiv train` / `aydiv infer` as a user runs them: Ctrl-C, resume, errors, help."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from trainkit import micro_cache, micro_preset, one_thread, read_jsonl

from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.console import Output
from aydiv_cli.preset import loader
from aydiv_cli.train.engine import TrainOptions, train


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


def test_ctrl_c_writes_a_resumable_checkpoint(micro, tmp_path):
    preset, cache = micro
    run = tmp_path / "run"
    args = ["train", "--preset", preset, "--cache-dir", cache, "--out", run, "--workers", "1",
            "--set", "train.epochs=3", "--set", "train.val.every=0"]  # fmt: skip
    err = open(tmp_path / "stderr", "w")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "aydiv_cli", *map(str, args)],
        stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    log = run / "metrics.jsonl"
    deadline = time.time() + 180
    try:
        while time.time() < deadline:
            steps = [r for r in read_jsonl(log) if r["kind"] == "step"] if log.exists() else []
            if len(steps) >= 2:
                break
            assert proc.poll() is None, (tmp_path / "stderr").read_text()[-2000:]
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: the whole process group
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        err.close()
    stderr = (tmp_path / "stderr").read_text()
    assert rc == 130, stderr[-2000:]
    assert "Traceback" not in stderr
    flat = " ".join(stderr.replace(f"--out \n{run}", f"--out {run}").split())
    hint = (f"continue with: aydiv train --preset {preset} --out {run} --cache-dir {cache} "
            "--set train.epochs=3 --set train.val.every=0 --resume")  # fmt: skip
    assert hint in flat, flat[-600:]
    ck = load_checkpoint(run / "checkpoints/last.pt")
    done = [r["global_step"] for r in read_jsonl(log) if r["kind"] == "step"]
    k = ck["global_step"]
    assert 2 <= k < 12 and done[-1] == k and (ck["epoch"], ck["step"]) == divmod(k, 4)
    assert read_jsonl(log)[-1] == {**read_jsonl(log)[-1], "event": "stop", "reason": "interrupted"}

    with one_thread():
        loaded = loader.load(str(preset), ["train.epochs=3", "train.val.every=0"])
        opts = TrainOptions(out=run, cache_dir=cache, resume=True, workers=0,
                            max_steps=k + 1, json_mode=True)  # fmt: skip
        s = train(loaded, opts, Output(json_mode=True))
    assert s.global_step == k + 1
    steps = [r["global_step"] for r in read_jsonl(log) if r["kind"] == "step"]
    assert steps == list(range(1, k + 2))


def _invoke(*args):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    with one_thread():
        return CliRunner().invoke(app, [str(a) for a in args])


def _one_line(r, code, text):
    assert r.exit_code == code, (r.stdout, r.stderr)
    msg = r.stderr.strip()
    assert msg.startswith("aydiv: error:") and msg.count("aydiv: error:") == 1, msg
    assert "Traceback" not in r.stderr + r.stdout
    assert text in " ".join(msg.split()), msg


def test_train_errors_are_one_line(micro, tmp_path):
    preset, cache = micro
    base = ["train", "--preset", preset, "--cache-dir", cache]
    _one_line(_invoke(*base, "--out", tmp_path / "x", "--resume"), 1, "nothing to resume")
    r = _invoke(*base, "--set", "train.batch_size=64", "--out", tmp_path / "y")
    _one_line(r, 2, "train.batch_size 64 exceeds the 8 frames")
    r = _invoke(*base, "--set", "train.optimizer.name=sgd")
    _one_line(r, 2, "train.optimizer.name")
    image = ["--set", "model.image_backbone.name=conv", "--set", "model.roi_fusion.name=concat"]
    r = _invoke(*base, *image, "--set", "augment.gt_sampling.region=anywhere", "--out", tmp_path)
    _one_line(r, 2, "region anywhere would paste LiDAR objects the camera does not show")
    _one_line(_invoke("train"), 2, "give --preset")
    r = _invoke("train", "-h")
    assert r.exit_code == 0 and "Example: aydiv train --preset synth-tiny" in r.stdout
    _one_line(_invoke("infer", "--run", tmp_path / "nope"), 1, "not an aydiv run directory")


def test_train_json_document(micro, tmp_path):
    preset, cache = micro
    r = _invoke("train", "--preset", preset, "--cache-dir", cache, "--out", tmp_path / "j",
                "--max-steps", "1", "--workers", "0", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert doc["stopped"] == "max_steps" and doc["global_step"] == 1
    assert doc["preset"] == "synth-micro" and doc["world_size"] == 1
    assert "--resume" in r.stderr
    # --resume without --preset continues with the run's own preset
    r = _invoke("train", "--out", tmp_path / "j", "--resume", "--cache-dir", cache,
                "--max-steps", "2", "--workers", "0", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["global_step"] == 2
