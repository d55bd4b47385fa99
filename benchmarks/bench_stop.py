"""How fast `aydiv convert --workers 2` stops, and how long its workers outlive a kill -9
(JSON lines).

    python benchmarks/bench_stop.py --repeat 3                       # this tree
    python benchmarks/bench_stop.py --repeat 3 --compare /tmp/base/src:/tmp/base/stages \
        --compare-label "base d6b284f"                               # and another, interleaved

Each repeat starts `aydiv convert` of the tests' slow source (4 units of 5 frames x
`--seconds-per-frame`, `tests/procs_kit.py`) in its own process group, waits until both
workers have started a unit, then
- `sigterm`: SIGTERM to the group; seconds until the parent exited, its exit code, worker
  processes still alive then, temporary files left;
- `kill9`: SIGKILL to the parent only; seconds until no worker is alive (capped at
  `--watch-s`), and shard files that appeared after the kill (work nobody records).
One line per figure: median and every value.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from procs_kit import alive, children, slow_plugin, start, temp_files  # noqa: E402


def _ready(proc, markers: Path, timeout: float = 120.0) -> set[int]:
    deadline = time.time() + timeout
    while time.time() < deadline:
        pids = {int(p.name.split("-")[0]) for p in markers.iterdir()}
        if len(pids) >= 2:
            return pids
        if proc.poll() is not None:
            raise SystemExit(f"convert ended ({proc.returncode}) before its workers started")
        time.sleep(0.02)
    raise SystemExit("timed out waiting for the workers")


def _launch(work: Path, plugin: Path, seconds: float, src: str | None):
    markers = work / "markers"
    markers.mkdir(parents=True)
    env = {"SLOW_SECONDS": str(seconds), "SLOW_MARKERS": str(markers)}
    if src:
        env["PYTHONPATH"] = os.pathsep.join([str(plugin), src])
    args = ["convert", "--preset", plugin / "slow.yaml", "--split", "train",
            "--cache-dir", work / "cache", "--workers", "2"]  # fmt: skip
    proc = start(args, work / "stderr", plugin, env)
    return proc, _ready(proc, markers), work / "cache" / "slow" / "train"


def sigterm_once(work, plugin, seconds, src) -> dict:
    proc, workers, _ = _launch(work, plugin, seconds, src)
    t = time.perf_counter()
    os.killpg(proc.pid, signal.SIGTERM)
    rc = proc.wait(60)
    dt = time.perf_counter() - t
    return {"s": dt, "rc": rc, "workers_alive": sum(map(alive, workers)),
            "temp_files": len(temp_files(work / "cache"))}  # fmt: skip


def kill9_once(work, plugin, seconds, src, watch_s) -> dict:
    proc, workers, split = _launch(work, plugin, seconds, src)
    workers |= set(children(proc.pid))
    before = set(split.glob("frames-*.parquet"))
    t = time.perf_counter()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    while time.perf_counter() - t < watch_s and any(map(alive, workers)):
        time.sleep(0.01)
    dt = time.perf_counter() - t
    time.sleep(max(0.0, watch_s - dt))
    for p in workers:  # a base tree's survivors: do not leave them running
        if alive(p):
            os.kill(p, signal.SIGKILL)
    return {"s": dt, "new_shards": len(set(split.glob("frames-*.parquet")) - before)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seconds-per-frame", type=float, default=0.4)
    ap.add_argument("--watch-s", type=float, default=6.0)
    ap.add_argument("--src", help="PYTHONPATH of another aydiv tree to measure instead")
    ap.add_argument("--label", default="this tree")
    ap.add_argument("--compare", help="PYTHONPATH of a second tree, measured interleaved")
    ap.add_argument("--compare-label", default="compared tree")
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-stop-"))
    plugin = slow_plugin(root)
    trees = [(a.label, a.src)] + ([(a.compare_label, a.compare)] if a.compare else [])
    runs: dict[tuple[str, str], list[dict]] = {}
    for i in range(a.repeat):  # A B A B: the trees share the machine's load
        for t, (label, src) in enumerate(trees):
            runs.setdefault((label, "sigterm_to_exit_s"), []).append(
                sigterm_once(root / f"t{i}-{t}", plugin, a.seconds_per_frame, src)
            )
        for t, (label, src) in enumerate(trees):
            runs.setdefault((label, "kill9_to_workers_gone_s"), []).append(
                kill9_once(root / f"k{i}-{t}", plugin, a.seconds_per_frame, src, a.watch_s)
            )
    for (label, what), rows in runs.items():
        values = [round(r["s"], 3) for r in rows]
        extra = {k: [r[k] for r in rows] for k in rows[0] if k != "s"}
        doc = {"bench": "stop", "figure": what, "tree": label, "workers": 2,
               "unit_s": 5 * a.seconds_per_frame, "median": statistics.median(values)}  # fmt: skip
        print(json.dumps({**doc, "values": values, **extra}))


if __name__ == "__main__":
    main()
