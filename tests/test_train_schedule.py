"""Schedules by steps, the --max-minutes probe and its sizing, threads and workers."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from trainkit import micro_cache, micro_preset, read_jsonl

from aydiv_cli import cpu
from aydiv_cli.console import Output
from aydiv_cli.preset import loader
from aydiv_cli.train import schedule as S
from aydiv_cli.train.config import TrainConfig
from aydiv_cli.train.engine import TrainOptions, train
from aydiv_cli.train.optim import build_optimizer

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


def test_steps_replace_epochs_with_a_partial_last_epoch():
    cfg = TrainConfig(epochs=3, steps=10)
    assert S.total_steps(cfg, 4) == 10 and S.num_epochs(cfg, 4) == 3
    assert [S.epoch_steps(cfg, 4, e) for e in range(4)] == [4, 4, 2, 0]
    plain = TrainConfig(epochs=3)
    assert S.total_steps(plain, 4) == 12 and S.num_epochs(plain, 4) == 3


def test_a_steps_run_trains_exactly_its_schedule(micro, tmp_path):
    preset, cache = micro
    loaded = loader.load(str(preset), ["train.steps=5", "train.val.every=0"])
    opts = TrainOptions(out=tmp_path / "r", cache_dir=cache, workers=0, json_mode=True)
    s = train(loaded, opts, Output(json_mode=True))
    assert (s.stopped, s.global_step, s.total_steps, s.epochs) == ("completed", 5, 5, 2)
    assert (s.epoch, s.step) == (2, 0)
    log = read_jsonl(tmp_path / "r/metrics.jsonl")
    assert [r["global_step"] for r in log if r["kind"] == "step"] == [1, 2, 3, 4, 5]
    assert [r["epoch"] for r in log if r["kind"] == "epoch"] == [1, 2]
    # the one-cycle ran to its end: the lr of the 5th step (logged after step 4) is the
    # schedule's final lr / (div * final_div), after a peak of lr
    t = loaded.preset.train
    final = t.optimizer.lr / (t.schedule.div_factor * t.schedule.final_div_factor)
    lrs = {r["global_step"]: r["lr"] for r in log if r["kind"] == "step"}
    assert lrs[4] == pytest.approx(final, rel=1e-6)
    assert max(lrs.values()) > 10 * final
    ck = torch.load(tmp_path / "r/checkpoints/last.pt", weights_only=True)
    assert ck["scheduler"]["last_epoch"] == 5 and ck["scheduler"]["total_steps"] == 5


def test_the_budget_sizes_steps_with_their_validations():
    cfg = TrainConfig(epochs=1, val={"every": 2})
    probe = S.Probe(s_per_step=0.5, infer_s_per_frame=0.25, steps_per_epoch=10, val_frames=8)
    # 0.9 * 60 s = 54 s: 88 steps = 9 epochs -> 5 validations of 2 s: 44 + 10 = 54 s;
    # 89 steps would need 54.5 s
    assert S.steps_for_budget(cfg, probe, 1.0) == 88
    assert S.steps_for_budget(TrainConfig(val={"every": 0}), probe, 1.0) == 108
    assert S.steps_for_budget(cfg, probe, 0.001) == 1


def test_the_probe_times_the_run_and_leaves_nothing_behind(micro, tmp_path, monkeypatch):
    preset, cache = micro
    loaded = loader.load(str(preset))
    opts = TrainOptions(out=tmp_path / "run", cache_dir=cache, workers=0, json_mode=True)
    found = []
    probe = S.probe
    monkeypatch.setattr(S, "probe", lambda *a: found.append(probe(*a)) or found[-1])
    sized, given = S.size_to_budget(loaded, opts, Output(json_mode=True), 0.5)
    (p,) = found
    assert given is p  # the trainer re-sizes from it once warm
    assert p.s_per_step > 0 and p.infer_s_per_frame > 0
    assert (p.steps_per_epoch, p.val_frames) == (4, 4)
    assert sized.preset.train.steps == S.steps_for_budget(loaded.preset.train, p, 0.5) >= 1
    assert sized.hash != loaded.hash and sized.preset.model == loaded.preset.model
    assert not (tmp_path / "run" / ".probe").exists()


def test_threads_and_workers_defaults(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert cpu.compute_threads(0) == cpu.usable_cores()
    assert cpu.compute_threads(3) == 3 and cpu.compute_threads(0, deterministic=True) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert cpu.compute_threads(0) == 1
    assert 1 <= cpu.loader_workers(None) <= 4 and cpu.loader_workers(0) == 0


def test_the_eager_optimizer_equals_torch_adamw():
    torch.manual_seed(0)
    a = torch.nn.Linear(5, 3)
    b = torch.nn.Linear(5, 3)
    b.load_state_dict(a.state_dict())
    cfg = TrainConfig()
    ours = build_optimizer(list(a.parameters()), cfg)
    ref = torch.optim.AdamW(list(b.parameters()), lr=cfg.optimizer.lr,
                            betas=tuple(cfg.optimizer.betas),
                            weight_decay=cfg.optimizer.weight_decay)  # fmt: skip
    x = torch.randn(16, 5)
    for _ in range(3):
        for m, o in ((a, ours), (b, ref)):
            o.zero_grad()
            m(x).square().sum().backward()
            o.step()
    assert torch.equal(a.weight, b.weight) and torch.equal(a.bias, b.bias)
    ours.load_state_dict(ref.state_dict())
    assert ours.state_dict()["state"][0]["step"] == 3


def test_the_optimizer_does_not_import_dynamo():
    code = (
        "import sys, torch\n"
        "from aydiv_cli.train.config import TrainConfig\n"
        "from aydiv_cli.train.optim import build_optimizer, build_scheduler\n"
        "m = torch.nn.Linear(2, 2); c = TrainConfig()\n"
        "o = build_optimizer(list(m.parameters()), c); s = build_scheduler(o, c, 4)\n"
        "m(torch.ones(1, 2)).sum().backward(); o.step(); s.step(); o.zero_grad()\n"
        "o.load_state_dict(o.state_dict())\n"
        "assert 'torch._dynamo' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
