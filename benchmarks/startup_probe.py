"""Run `aydiv ARGS...` and record when its first training step starts and ends (JSON file).

    python benchmarks/startup_probe.py OUT.json train --preset synth-tiny --max-steps 1 ...

Used by `bench_speed.py --startup`. The step is `Trainer._train_step` (forward, backward,
clipping, optimiser step) of whichever tree is on the path; it is wrapped the moment
`aydiv_cli.train.engine` is imported (an import hook), so nothing is imported earlier or in
another order than `python -m aydiv_cli` would. OUT.json gets, at the first call's entry
and exit, `time.time()` (the parent compares it with its own clock before the spawn) and
`time.process_time()` (this process's CPU seconds since it started, all threads), and at
its entry the cyclic garbage collector's passes and seconds so far (`gc.callbacks`).
"""

from __future__ import annotations

import gc
import importlib.abc
import importlib.machinery
import json
import runpy
import sys
import time

ENGINE = "aydiv_cli.train.engine"


def _wrap_step(module, out_path: str) -> None:
    trainer = module.Trainer
    step = trainer._train_step
    marks: dict[str, float] = {}

    def first_step(self, batch):
        if marks:
            return step(self, batch)
        marks.update(start_time=time.time(), start_cpu_s=time.process_time(),
                     gc_passes=GC["passes"], gc_full_passes=GC["full"], gc_s=GC["s"])  # fmt: skip
        try:
            return step(self, batch)
        finally:
            marks.update(end_time=time.time(), end_cpu_s=time.process_time())
            with open(out_path, "w") as fh:
                json.dump(marks, fh)

    trainer._train_step = first_step


GC = {"passes": 0, "full": 0, "s": 0.0, "t": 0.0}


def _count_gc(phase: str, info: dict) -> None:
    if phase == "start":
        GC["t"] = time.perf_counter()
        return
    GC["passes"] += 1
    GC["full"] += info["generation"] == 2
    GC["s"] += time.perf_counter() - GC["t"]


class _EngineHook(importlib.abc.MetaPathFinder):
    def __init__(self, out_path: str):
        self.out_path = out_path

    def find_spec(self, name, path=None, target=None):
        if name != ENGINE:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return None
        exec_module, out_path = spec.loader.exec_module, self.out_path

        def patched(module):
            exec_module(module)
            _wrap_step(module, out_path)

        spec.loader.exec_module = patched
        return spec


def main() -> None:
    out_path, *args = sys.argv[1:]
    sys.meta_path.insert(0, _EngineHook(out_path))
    gc.callbacks.append(_count_gc)
    sys.argv = ["aydiv", *args]
    runpy.run_module("aydiv_cli", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
