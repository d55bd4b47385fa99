"""--max-minutes sizing: start-up, validation and checkpoints counted, timed with a fake clock."""

from __future__ import annotations

import contextlib
import itertools
import json
import subprocess
import sys
import time

import pytest
import torch
from trainkit import micro_cache, micro_preset, read_jsonl

from aydiv_cli.console import Bar, Output
from aydiv_cli.plain_progress import ProgressLines
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir
from aydiv_cli.train import schedule as S
from aydiv_cli.train.config import TrainConfig
from aydiv_cli.train.engine import TrainOptions, train

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_planned_seconds_count_start_up_validations_and_checkpoints():
    cfg = TrainConfig(val={"every": 2}, checkpoint={"every": 3})
    probe = S.Probe(s_per_step=0.5, infer_s_per_frame=0.25, steps_per_epoch=10, val_frames=8,
                    setup_s=4.0, checkpoint_s=0.5, elapsed_s=10.0)  # fmt: skip
    # 45 steps = 5 epochs: validations after epochs 2, 4, 5 (3 x 8 x 0.25 s = 6 s);
    # saves: 5 last.pt + epoch files after 3 and 5 + 3 best.pt + the final one = 11 x 0.5 s
    assert S.planned_seconds(cfg, probe, 45) == pytest.approx(10 + 4 + 22.5 + 6 + 5.5)
    # 25 steps and 2 epochs behind: 20 steps, the validations after epochs 4 and 5, and
    # 11 - 3 saves (last.pt after epochs 1 and 2, best.pt after 2) are left
    assert S.planned_seconds(cfg, probe, 45, 25, 2) == pytest.approx(10 + 4 + 10 + 4 + 4)


@pytest.mark.parametrize("minutes", [0.5, 2.0, 7.0])
def test_the_sized_command_is_the_longest_that_fits_the_budget(minutes):
    for s_step, elapsed, ck, every in itertools.product(
        (0.05, 0.4, 2.0), (0.0, 12.0), (0.0, 0.8), (0, 1, 3)
    ):
        cfg = TrainConfig(val={"every": every})
        probe = S.Probe(s_step, 0.1, 16, 64, setup_s=3.0, checkpoint_s=ck, elapsed_s=elapsed)
        steps = S.steps_for_budget(cfg, probe, minutes)
        budget = S.SAFETY * 60 * minutes
        if steps > 1:
            assert S.planned_seconds(cfg, probe, steps) <= budget
        assert S.planned_seconds(cfg, probe, steps + 1) > budget


class FakeClock:
    """Each call is `tick` seconds after the previous one."""

    def __init__(self, tick: float):
        self.tick, self.now = tick, 0.0

    def __call__(self) -> float:
        self.now += self.tick
        return self.now


def test_the_probe_times_set_up_steps_checkpoint_and_inference(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    loaded = loader.load(str(preset))
    opts = TrainOptions(out=tmp_path / "run", cache_dir=cache, workers=0, json_mode=True)
    clock = FakeClock(0.5)
    p = S.probe(loaded, opts, None, origin=-10.0, clock=clock)
    # clock calls: start, set-up done, 4 steps x 2, checkpoint x 2, inference x 2, end
    assert (p.setup_s, p.s_per_step, p.checkpoint_s) == (0.5, 0.5, 0.5)
    k = min(loaded.preset.train.val.batch_size, p.val_frames)
    assert p.infer_s_per_frame == pytest.approx(0.5 / k)
    assert p.elapsed_s == pytest.approx(15 * 0.5 + 10.0)
    assert not (tmp_path / "run" / ".probe").exists()


def test_the_budget_stop_counts_from_the_command_origin(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    loaded = loader.load(str(preset), ["train.val.every=0"])
    spent = time.perf_counter() - 120.0  # the command started two minutes ago
    opts = TrainOptions(out=tmp_path / "r", cache_dir=cache, workers=0, json_mode=True,
                        max_minutes=1.0, budget_origin=spent)  # fmt: skip
    s = train(loaded, opts, Output(json_mode=True))
    assert (s.stopped, s.global_step) == ("budget", 0)
    fresh = TrainOptions(out=tmp_path / "f", cache_dir=cache, workers=0, json_mode=True,
                         max_minutes=1.0, max_steps=2)  # fmt: skip
    assert train(loaded, fresh, Output(json_mode=True)).global_step == 2


def test_a_fresh_process_counts_its_start_an_old_one_the_command(monkeypatch):
    age = S._process_age()
    assert age is None or 0 <= age < 1e7  # (Linux: seconds since this process started)
    monkeypatch.setattr(S, "_process_age", lambda: 5.0)
    assert time.perf_counter() - S.command_origin() == pytest.approx(5.0, abs=0.5)
    monkeypatch.setattr(S, "_process_age", lambda: S.FRESH_PROCESS_S + 1)
    assert time.perf_counter() - S.command_origin() == pytest.approx(0.0, abs=0.5)
    monkeypatch.setattr(S, "_process_age", lambda: None)
    assert time.perf_counter() - S.command_origin() == pytest.approx(0.0, abs=0.5)


@pytest.mark.parametrize("done", [1, 7, 30])
def test_a_warm_re_size_times_only_the_steps_left(done):
    """Sizing with `done` steps behind equals sizing from zero with their time unspent."""
    for s_step, every in itertools.product((0.05, 0.4, 2.0), (0, 1, 3)):
        cfg = TrainConfig(val={"every": every})
        fresh = S.Probe(s_step, 0.1, 16, 64, checkpoint_s=0.3, elapsed_s=5.0)
        warm = S.warm_probe(fresh, s_step, elapsed_s=5.0 + done * s_step)
        assert warm.setup_s == 0.0 and warm.val_frames == 64
        n = S.steps_for_budget(cfg, warm, 2.0, done)
        assert n == max(done + 1, S.steps_for_budget(cfg, fresh, 2.0))
        assert S.planned_seconds(cfg, warm, n, done) == pytest.approx(
            S.planned_seconds(cfg, fresh, n)
        )
    late = S.Probe(1.0, 0.1, 16, 0, elapsed_s=600.0)  # the budget is already spent
    assert S.steps_for_budget(TrainConfig(), late, 1.0, done) == done + 1


@pytest.fixture()
def micro_run(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


def _sized_train(micro_run, out, monkeypatch, sizes, steps=6, overrun=None, output=None, **kw):
    """A `steps`-step run (the micro cache has 4 steps an epoch) whose `--max-minutes`
    re-sizes return `sizes` in turn (then the last again), and whose plan overruns the
    budget for the schedule lengths in `overrun`; records what each re-size was asked.
    `output`: the run's Output (default: JSON mode)."""
    preset, cache = micro_run
    asked = []

    def sized(cfg, probe, minutes, done=0, epochs_done=0):
        asked.append((probe, minutes, done, epochs_done))
        return sizes[min(len(asked), len(sizes)) - 1]

    monkeypatch.setattr(S, "RESIZE_MIN_STEPS", 2)
    monkeypatch.setattr(S, "steps_for_budget", sized)
    if overrun is not None:
        monkeypatch.setattr(
            S, "planned_seconds", lambda cfg, probe, n, *a: 1e9 if n in overrun else 0.0
        )
    loaded = loader.load(str(preset), [f"train.steps={steps}", "train.val.every=0"])
    opts = TrainOptions(out=out, cache_dir=cache, workers=0, json_mode=True, max_minutes=60.0,
                        budget_probe=S.Probe(9.0, 0.1, 4, 0, setup_s=2.0), **kw)  # fmt: skip
    return train(loaded, opts, output or Output(json_mode=True)), loaded, asked


def _resizes(run) -> list[tuple]:
    log = read_jsonl(run / "metrics.jsonl")
    return [(r["reason"], r["global_step"], r["total_steps_before"], r["total_steps"])
            for r in log if r.get("event") == "resize"]  # fmt: skip


def _one_cycle_lrs(t, total: int) -> list[float]:
    """torch's one-cycle for `total` steps: the lr after each of its steps."""
    ref = torch.optim.lr_scheduler.OneCycleLR(
        torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=1.0), max_lr=t.optimizer.lr,
        total_steps=total, pct_start=t.schedule.pct_start, div_factor=t.schedule.div_factor,
        final_div_factor=t.schedule.final_div_factor, cycle_momentum=False,
    )  # fmt: skip
    out = []
    for _ in range(total - 1):
        ref.optimizer.step()
        ref.step()
        out.append(ref.get_last_lr()[0])
    return out


def test_the_run_re_sizes_its_schedule_once_from_its_own_step_times(
    micro_run, tmp_path, monkeypatch
):
    s, loaded, asked = _sized_train(micro_run, tmp_path / "r", monkeypatch, [9], max_steps=5)
    ((probe, minutes, done, epochs_done),) = asked
    # timed: steps 2 and 3 (the first warms up), so the re-size runs after step 3
    assert (minutes, done, epochs_done) == (60.0, 3, 0) and probe.setup_s == 0.0
    assert 0 < probe.s_per_step < 9.0 and probe.elapsed_s > 0
    assert _resizes(tmp_path / "r") == [("warm", 3, 6, 9)]
    (ev,) = [r for r in read_jsonl(tmp_path / "r/metrics.jsonl") if r.get("event") == "resize"]
    assert ev["timed_steps"] == 2 and ev["s_per_step"] == pytest.approx(probe.s_per_step, 1e-3)
    assert (s.stopped, s.global_step, s.total_steps, s.epochs) == ("max_steps", 5, 9, 3)
    # the run's preset and checkpoint agree on the new schedule, so --resume continues it
    run = loader.load_run(RunDir.open(tmp_path / "r"))
    assert run.preset.train.steps == 9 and run.hash != loaded.hash
    ck = torch.load(tmp_path / "r/checkpoints/last.pt", weights_only=True)
    assert ck["preset_hash"] == run.hash and ck["scheduler"]["total_steps"] == 9
    assert ck["scheduler"]["last_epoch"] == 5
    resumed = train(run, TrainOptions(out=tmp_path / "r", cache_dir=micro_run[1], workers=0,
                                      json_mode=True, resume=True, max_minutes=60.0,
                                      budget_probe=probe), Output(json_mode=True))  # fmt: skip
    assert (resumed.stopped, resumed.global_step) == ("completed", 9)
    assert len(asked) == 1  # a resumed run does not re-size again
    log = read_jsonl(tmp_path / "r/metrics.jsonl")
    t = loaded.preset.train
    final = t.optimizer.lr / (t.schedule.div_factor * t.schedule.final_div_factor)
    lrs = {r["global_step"]: r["lr"] for r in log if r["kind"] == "step"}
    assert lrs[8] == pytest.approx(final, rel=1e-6)  # the 9-step one-cycle ran to its end
    # from the re-size on, the lr is the 9-step schedule's (before it, the 6-step one's)
    assert [lrs[k] for k in range(3, 9)] == pytest.approx(_one_cycle_lrs(t, 9)[2:8], rel=1e-6)


def test_a_run_on_course_to_overrun_shortens_its_schedule(micro_run, tmp_path, monkeypatch):
    monkeypatch.setattr(S, "REFIT_EVERY", 2)
    s, loaded, asked = _sized_train(
        micro_run, tmp_path / "o", monkeypatch, [12, 9], steps=12, overrun={12}
    )
    # step 3: the warm re-size keeps 12; step 5 (epoch 2): 12 steps would overrun, so 9;
    # steps 7 and 9: 9 steps are on course, nothing asked
    assert [a[2:] for a in asked] == [(3, 0), (5, 1)]
    assert _resizes(tmp_path / "o") == [("warm", 3, 12, 12), ("overrun", 5, 12, 9)]
    assert (s.stopped, s.global_step, s.total_steps, s.epochs) == ("completed", 9, 9, 3)
    assert loader.load_run(RunDir.open(tmp_path / "o")).preset.train.steps == 9
    t = loaded.preset.train
    lrs = {r["global_step"]: r["lr"] for r in read_jsonl(tmp_path / "o/metrics.jsonl")
           if r["kind"] == "step"}  # fmt: skip
    # the lr jumps to the 9-step schedule's at step 5 and anneals to its end
    assert [lrs[k] for k in range(5, 9)] == pytest.approx(_one_cycle_lrs(t, 9)[4:8], rel=1e-6)
    assert lrs[4] == pytest.approx(_one_cycle_lrs(t, 12)[3], rel=1e-6)


def test_a_probe_without_a_budget_leaves_the_schedule_alone(micro_run, tmp_path, monkeypatch):
    monkeypatch.setattr(S, "RESIZE_MIN_STEPS", 2)  # a re-size would be due after step 3
    preset, cache = micro_run
    loaded = loader.load(str(preset), ["train.steps=6", "train.val.every=0"])
    opts = TrainOptions(out=tmp_path / "n", cache_dir=cache, workers=0, json_mode=True,
                        budget_probe=S.Probe(9.0, 0.1, 4, 0, setup_s=2.0))  # fmt: skip
    s = train(loaded, opts, Output(json_mode=True))
    assert (s.stopped, s.global_step, s.total_steps) == ("completed", 6, 6)
    assert _resizes(tmp_path / "n") == []


class _BarsOutput(Output):
    """JSON-mode output that keeps each progress bar's plain lines, to read them after."""

    def __init__(self):
        super().__init__(json_mode=True)
        self.bars: list[ProgressLines] = []

    @contextlib.contextmanager
    def progress(self, description, total, unit="it"):
        lines = ProgressLines(description, total, unit, 0.0, lambda _: None)
        self.bars.append(lines)
        yield Bar(None, lines=lines)


def test_a_shortened_schedule_re_titles_and_re_totals_its_epoch_bar(
    micro_run, tmp_path, monkeypatch
):
    """After a re-size the bar counts to the new epoch end (its ETA with it), not the old."""
    monkeypatch.setattr(S, "REFIT_EVERY", 2)
    out = _BarsOutput()
    s, loaded, _ = _sized_train(
        micro_run, tmp_path / "b", monkeypatch, [12, 6], steps=12, overrun={12}, output=out
    )
    assert _resizes(tmp_path / "b") == [("warm", 3, 12, 12), ("overrun", 5, 12, 6)]
    assert (s.stopped, s.global_step, s.epochs) == ("completed", 6, 2)
    b = loaded.preset.train.batch_size
    # epoch 1 (4 steps) opened as 1 of 3; epoch 2, cut to 2 steps at its first, ends as 2 of 2
    epochs = [x for x in out.bars if x.description.startswith("epoch")]  # (not the gt database)
    assert [(x.description, x.total, x.count) for x in epochs] == [
        ("epoch 1/3", 4 * b, 4 * b),
        ("epoch 2/2", 2 * b, 2 * b),
    ]


def test_a_re_size_within_tolerance_keeps_the_schedule(micro_run, tmp_path, monkeypatch):
    s, loaded, asked = _sized_train(micro_run, tmp_path / "k", monkeypatch, [6])
    assert len(asked) == 1 and (s.stopped, s.global_step, s.total_steps) == ("completed", 6, 6)
    assert _resizes(tmp_path / "k") == [("warm", 3, 6, 6)]
    assert loader.load_run(RunDir.open(tmp_path / "k")).hash == loaded.hash


def test_aydiv_train_max_minutes_sizes_the_run(micro_run, tmp_path):
    """The command end to end: the sized schedule lands in the run's preset, and the run
    ends by completing it or at the budget (timing on a shared machine decides which)."""
    preset, cache = micro_run
    run = tmp_path / "run"
    args = ["train", "--preset", preset, "--cache-dir", cache, "--out", run, "--json",
            "--workers", "0", "--threads", "1", "--max-minutes", "0.3",
            "--set", "train.val.every=0"]  # fmt: skip
    proc = subprocess.run([sys.executable, "-m", "aydiv_cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads(proc.stdout)
    steps = loader.load_run(RunDir.open(run)).preset.train.steps
    assert summary["total_steps"] == steps >= 1 and "train.steps=" in proc.stderr
    assert summary["stopped"] in ("completed", "budget")
    assert summary["global_step"] == steps or summary["stopped"] == "budget"
    # too short a first epoch (4 steps) to time: no warm re-size
    assert "warm" not in [r[0] for r in _resizes(run)]
