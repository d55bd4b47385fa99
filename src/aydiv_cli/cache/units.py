"""Run one job per work unit (a cache shard), inline or in spawned worker processes.

Used by every step that fills a cache split shard by shard (`convert`, `depth`). Each
worker builds its own state once (`init(*init_args)`, e.g. a source stage) and then runs
`job(state, unit, tick)` for the units it is handed; `tick(n)` reports progress through a
managed queue to the parent's bar, and each finished unit's result goes to `record` in the
parent (which updates the manifest under its lock). An error in any unit cancels the
units not yet started and propagates.

Workers are stoppable `procs` workers: they die with the parent (kill -9 included), leave
Ctrl-C to it, stop cleanly on SIGTERM, and are started with those signals held back; the
parent acts on a stop signal between the steps of its loop (`procs.StopRequest`). When
the parent stops (Ctrl-C, SIGTERM, an error) it stops the running units too
(`procs.stop_workers`: their temporary files are removed) and records nothing more.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aydiv_cli import procs, stale_temps
from aydiv_cli.cache.manifest import Manifest, locked_manifest

_state: dict[str, Any] = {}


@dataclass
class UnitResult:
    """What one work unit produced: its manifest record and what to tell about it."""

    unit: str
    record: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (file, reason), skipped input
    nonfinite_points: int = 0


class SplitFill:
    """Filling one split directory shard by shard, resumably (what `convert` and `depth` share):
    the units its manifest does not hold yet (and those `recheck(manifest, done)` finds damaged),
    and each finished unit recorded under the lock (then `stamp(out_dir, record)`).

        fill = SplitFill(out_dir, init, units)          # init: the manifest's identity
        for unit in fill.todo: fill.record(job(unit), out)
        manifest = fill.manifest()                      # for the split's totals
    """

    def __init__(
        self,
        out_dir: Path,
        init: dict[str, Any],
        units: Sequence[str],
        recheck: Callable[[Manifest, list[str]], set[str]] | None = None,
        stamp: Callable[[Path, dict[str, Any]], None] | None = None,
    ):
        self.out_dir, self.init, self.stamp = out_dir, init, stamp
        with locked_manifest(out_dir, init) as manifest:
            todo = [u for u in units if not manifest.shard_ok(u)]
        if recheck is not None:  # complete shards whose files are damaged are rebuilt
            damaged = recheck(manifest, [u for u in units if u not in todo])
            todo = [u for u in units if u in todo or u in damaged]  # in source order
        self.todo = todo
        self.units_already_complete = len(units) - len(self.todo)
        self.units_done = 0

    def record(self, result: UnitResult, out) -> None:
        for w in result.warnings:
            out.warn(w)
        with locked_manifest(self.out_dir, self.init) as m:
            m.shards[result.unit] = result.record
            if self.stamp is not None:
                self.stamp(self.out_dir, result.record)
        self.units_done += 1

    def manifest(self) -> Manifest:
        with locked_manifest(self.out_dir, self.init) as manifest:
            return manifest


def _init(init: Callable, init_args: tuple, queue, parent_pid: int) -> None:
    procs.worker_process(parent_pid, stoppable=True)
    stale_temps.disable()
    _state["state"] = init(*init_args)
    _state["queue"] = queue


def _run(job: Callable, unit: Any):
    with procs.job():
        return job(_state["state"], unit, _state["queue"].put)


def run_units(
    units: Sequence[Any],
    job: Callable,
    init: Callable,
    init_args: tuple,
    workers: int,
    bar,
    record: Callable,
) -> None:
    """`record(job(state, unit, tick))` for every unit; `workers` > 1 uses processes."""
    if workers <= 1 or len(units) <= 1:
        state = init(*init_args)
        for unit in units:
            record(job(state, unit, bar.advance))
        return
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    with ProcessPoolExecutor(
        max_workers=min(workers, len(units)),
        mp_context=ctx,
        initializer=_init,
        initargs=(init, init_args, queue, os.getpid()),
    ) as pool:
        try:
            # a stop signal is acted on between the loop's steps, never inside the pool's code
            with procs.StopRequest(deferred=True) as stop:
                with procs.stop_signals_blocked():  # the workers spawn here
                    pending = {pool.submit(_run, job, u) for u in units}
                while pending:
                    finished, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                    stop.raise_if_requested()  # before the results: a stopped worker's fail
                    while not queue.empty():
                        bar.advance(queue.get())
                    for fut in finished:
                        record(fut.result())
        except BaseException:
            # stopping the workers breaks the pool, which fails the units not started (no
            # cancel(): Python 3.11's broken-pool path raises on a cancelled future)
            procs.stop_workers(list((getattr(pool, "_processes", None) or {}).values()))
            raise
        while not queue.empty():
            bar.advance(queue.get())
