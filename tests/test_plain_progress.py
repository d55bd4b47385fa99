"""Plain progress lines (off a terminal): when they come and what they say."""

from __future__ import annotations

import pytest

from aydiv_cli.errors import UsageError
from aydiv_cli.plain_progress import DEFAULT_PERIOD, PERIOD_ENV, ProgressLines, period


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_line_every_period_then_a_closing_line():
    clock, out = Clock(), []
    p = ProgressLines("convert val", 400, "frames", 30.0, out.append, clock)
    for step in range(1, 11):  # 40 frames every 10 s
        clock.t += 10
        p.advance(40 * step, status="loss 0.5" if step == 6 else None)
    p.finish()
    assert out == [
        "convert val: 120/400 frames (30%), 30 s, 4.0 frames/s, ETA 70 s",
        "convert val: 240/400 frames (60%), 60 s, 4.0 frames/s, ETA 40 s, loss 0.5",
        "convert val: 360/400 frames (90%), 90 s, 4.0 frames/s, ETA 10 s, loss 0.5",
        "convert val: 400/400 frames (100%) done, 100 s, 4.0 frames/s, loss 0.5",
    ]


def test_short_loops_and_period_zero_print_nothing():
    clock, out = Clock(), []
    p = ProgressLines("infer val", None, "frames", 30.0, out.append, clock)
    clock.t += 29
    p.advance(7)
    p.finish()
    q = ProgressLines("infer val", 10, "frames", 0.0, out.append, clock)
    clock.t += 1000
    q.advance(10)
    q.finish()
    assert out == []
    r = ProgressLines("train", None, "steps", 5.0, out.append, clock)
    clock.t += 300
    r.advance(12)
    assert out == ["train: 12 steps, 5.0 min, 0.040 steps/s"]


def test_period_from_the_environment(monkeypatch):
    monkeypatch.delenv(PERIOD_ENV, raising=False)
    assert period() == DEFAULT_PERIOD == 30.0
    monkeypatch.setenv(PERIOD_ENV, "2.5")
    assert period() == 2.5
    for bad in ("-1", "nan", "soon"):
        monkeypatch.setenv(PERIOD_ENV, bad)
        with pytest.raises(UsageError, match=PERIOD_ENV):
            period()


def test_console_progress_off_a_terminal_logs_lines(monkeypatch, capsys):
    """`Output.progress` and an ablation row's progress (labelled) write the lines to stderr."""
    from aydiv_cli.ablate.runner import RunResult, _RowOutput
    from aydiv_cli.console import Output

    monkeypatch.setenv(PERIOD_ENV, "0.000001")
    for out in (Output(json_mode=True), _RowOutput(False, RunResult(), "full/seed-0")):
        with out.progress("epoch 1/2", 4, "frames") as bar:
            bar.advance(2, status="loss 0.700")
            bar.advance(2)
    err = " ".join(capsys.readouterr().err.split())
    assert "epoch 1/2: 2/4 frames (50%)" in err and "loss 0.700" in err
    assert "[full/seed-0] epoch 1/2: 2/4 frames (50%)" in err
    assert err.count("epoch 1/2: 4/4 frames (100%) done") == 2
    monkeypatch.setenv(PERIOD_ENV, "0")
    with Output().progress("quiet", 3, "frames") as bar:
        bar.advance(3)
    assert capsys.readouterr().err == ""
