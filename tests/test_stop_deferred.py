"""A stop signal during a worker pool's start is acted on between the parent's loop steps,
never inside `concurrent.futures` (the race that made `convert --workers N` sometimes lose a
Ctrl-C under load: the signal, blocked in the main thread, was taken by another thread and
Python raised KeyboardInterrupt in the main thread halfway through spawning a worker)."""

from __future__ import annotations

import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import pytest

from aydiv_cli import procs
from aydiv_cli.cache import units as units_mod


def _init():
    return None


def _job(_state, unit, tick):
    time.sleep(0.3)
    tick(1)
    return unit


class _Bar:
    def advance(self, n=1):
        pass


def test_deferred_request_raises_where_asked_sigint_then_sigterm():
    with procs.StopRequest(deferred=True) as stop:
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C is deferred too
        time.sleep(0.01)
        assert stop.requested == signal.SIGINT
        with pytest.raises(KeyboardInterrupt) as err:
            stop.raise_if_requested()
        assert not isinstance(err.value, procs.Terminated)
        stop.raise_if_requested()  # nothing left
    with pytest.raises(procs.Terminated) as err, procs.StopRequest(deferred=True):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
    assert err.value.signum == signal.SIGTERM  # recorded at the very end: raised at exit
    assert procs.exit_code(err.value) == 143


def test_signal_taken_by_another_thread_while_spawning_stops_between_steps(monkeypatch):
    """A helper thread (mask not blocked, like OpenBLAS's) takes SIGINT while the parent is
    inside `submit`: every submit returns, then run_units raises KeyboardInterrupt, having
    recorded fewer units than it was given, and its workers are gone."""
    fire, done = threading.Event(), threading.Event()

    def taker():
        fire.wait(30)
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)
        done.set()

    helper = threading.Thread(target=taker, daemon=True)
    helper.start()
    submitted, pools = [], []
    original = ProcessPoolExecutor.submit

    def submit(self, fn, *args):
        pools.append(self)
        if not fire.is_set():
            fire.set()
            done.wait(30)
            time.sleep(0.05)  # the main thread runs Python code here: a handler would fire
        future = original(self, fn, *args)
        submitted.append(args)
        return future

    monkeypatch.setattr(ProcessPoolExecutor, "submit", submit)
    recorded = []
    with pytest.raises(KeyboardInterrupt):
        units_mod.run_units(list(range(6)), _job, _init, (), 2, _Bar(), recorded.append)
    assert len(submitted) == 6  # the interrupt never landed inside the pool's code
    assert len(recorded) < 6
    workers = list((getattr(pools[0], "_processes", None) or {}).values())
    assert all(not p.is_alive() for p in workers)
