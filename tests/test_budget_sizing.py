"""--max-minutes sizing: start-up, validation and checkpoints counted, timed with a fake clock."""

from __future__ import annotations

import itertools
import time

import pytest
from trainkit import micro_cache, micro_preset

from aydiv_cli.console import Output
from aydiv_cli.preset import loader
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
