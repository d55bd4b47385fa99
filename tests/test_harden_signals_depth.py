"""SIGTERM during `depth train`: a checkpoint at the step boundary, and a resume that
continues exactly as if the run had not stopped."""

from __future__ import annotations

import os
import signal

import pytest
import torch
from test_depth import make_depth_data

from aydiv_cli import procs
from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.console import Output
from aydiv_cli.depth import train as depth_train
from aydiv_cli.preset import loader

BASE = [
    "depth.train.steps=6",
    "depth.train.batch_size=2",
    "depth.train.crop=[32,64]",
    "depth.train.network.channels=[4,8]",
    "depth.train.checkpoint_every=4",
    "depth.train.log_every=1",
]


@pytest.mark.slow
def test_sigterm_checkpoints_depth_training_at_the_step_and_resume_is_exact(tmp_path, monkeypatch):
    data = make_depth_data(tmp_path / "data")
    loaded = loader.load(str(data["preset"]), BASE)
    frames = data["cache"]["train"]

    def run(out, resume=False):
        return depth_train.train_depth(loaded, frames, out, Output(True), "cpu", resume=resume)

    straight = run(tmp_path / "a")
    log = depth_train._log

    def log_then_sigterm(path, done, *args):
        log(path, done, *args)
        if done == 3:  # between two checkpoints (every 4 steps)
            os.kill(os.getpid(), signal.SIGTERM)

    with monkeypatch.context() as m:
        m.setattr(depth_train, "_log", log_then_sigterm)
        m.setattr(procs, "_received", None)
        part = run(tmp_path / "b")
        assert procs.exit_code() == 143
    assert part["interrupted"] and part["step"] == 3 and not part["complete"]
    assert load_checkpoint(tmp_path / "b/checkpoints/last.pt")["step"] == 3
    rest = run(tmp_path / "b", resume=True)
    assert (rest["start_step"], rest["step"], rest["interrupted"]) == (3, 6, False)
    a = load_checkpoint(tmp_path / "a/checkpoints/last.pt")["model"]
    b = load_checkpoint(tmp_path / "b/checkpoints/last.pt")["model"]
    assert straight["complete"] and a.keys() == b.keys()
    for k, v in a.items():
        assert torch.allclose(v, b[k], atol=1e-6), k
