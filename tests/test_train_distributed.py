"""Two gloo processes under torchrun on CPU: disjoint frames per step, identical weights."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap

import torch
from trainkit import micro_cache, micro_preset, state_close

from aydiv_cli.cache import FrameCache
from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.data.dataset import EpochBatchSampler

WORKER = textwrap.dedent(
    """
    import json, os, sys
    from pathlib import Path
    import torch
    from aydiv_cli.preset import loader
    from aydiv_cli.console import Output
    from aydiv_cli.train import engine

    preset, cache, out, record = sys.argv[1:5]
    rank = int(os.environ["RANK"])
    seen = {}

    def on_batch(r, step, frames):
        seen[step] = frames

    captured = {}
    orig = engine.Trainer._finish

    def finish(self, *a, **k):
        captured["params"] = {n: p.detach().clone() for n, p in self.module.named_parameters()}
        return orig(self, *a, **k)

    engine.Trainer._finish = finish
    opts = engine.TrainOptions(out=Path(out), cache_dir=Path(cache), workers=1, json_mode=True,
                               max_steps=4, on_batch=on_batch)
    s = engine.train(loader.load(preset), opts, Output(json_mode=True))
    Path(record, f"rank{rank}.json").write_text(json.dumps({"seen": seen, "world": s.world_size}))
    torch.save(captured["params"], Path(record, f"rank{rank}.pt"))
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_gloo_processes(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
        str(script), str(preset), str(cache), str(tmp_path / "run"), str(tmp_path),
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rec = [json.loads((tmp_path / f"rank{i}.json").read_text()) for i in (0, 1)]
    assert rec[0]["world"] == rec[1]["world"] == 2
    ids = FrameCache(cache / "synth-micro" / "train").frame_ids
    sampler = EpochBatchSampler(len(ids), 2, 0, 0)  # train.batch_size 2, seed 0, epoch 0
    steps = sorted(int(s) for s in rec[0]["seen"])
    assert steps == [0, 1, 2, 3]
    union = []
    for g in steps:
        a, b = rec[0]["seen"][str(g)], rec[1]["seen"][str(g)]
        assert len(a) == len(b) == 1 and not set(a) & set(b)
        assert a + b == [ids[i] for i in sampler.global_batch_indices(g)]
        union += a + b
    assert sorted(union) == sorted(ids)  # one epoch: every frame once
    p0, p1 = (torch.load(tmp_path / f"rank{i}.pt", weights_only=True) for i in (0, 1))
    assert state_close(p0, p1, atol=0) == []
    ck = load_checkpoint(tmp_path / "run/checkpoints/last.pt")
    assert ck["world_size"] == 2 and ck["global_step"] == 4
    assert state_close(p0, {k: ck["model"][k] for k in p0}, atol=0) == []
    assert [f.name for f in (tmp_path / "run").iterdir()].count("metrics.jsonl") == 1
