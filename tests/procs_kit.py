"""Helpers of the process / signal tests: a slow source plugin that marks where it works,
`aydiv` started in its own process group, and the processes a parent started."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

SLOW_MODULE = '''
"""A source whose frames take time and that marks (pid, unit) when it starts a unit."""
import os, time
from pathlib import Path
import numpy as np
from aydiv_cli.frames import Boxes, Frame
from aydiv_cli.registry import StageConfig
from aydiv_cli.contracts.source import SourceStage, WorkUnit


class SlowSource(SourceStage):
    """Deterministic frames taking $SLOW_SECONDS each; touches $SLOW_MARKERS/PID-UNIT when a
    unit starts (environment, not config: the cache's identity stays the same)."""

    name = "slow"
    needs_source_dir = False

    class Config(StageConfig):
        units: int = 4
        frames_per_unit: int = 5

    def splits(self):
        return ["train"]

    def point_features(self):
        return ("x", "y", "z", "intensity")

    def units(self, split):
        return [WorkUnit(f"u{i:02d}", self.config.frames_per_unit)
                for i in range(self.config.units)]

    def frames(self, split, unit, limit=None):
        if os.environ.get("SLOW_MARKERS"):
            (Path(os.environ["SLOW_MARKERS"]) / f"{os.getpid()}-{unit}").touch()
        n = self.config.frames_per_unit if limit is None else limit
        for k in range(n):
            time.sleep(float(os.environ.get("SLOW_SECONDS", "0")))
            rng = np.random.default_rng([int(unit[1:]), k])
            pts = rng.uniform(-20, 20, (200, 4)).astype(np.float32)
            params = np.array([[1.0, 2.0, 0.0, 4.0, 2.0, 1.5, 0.1]])
            boxes = Boxes(params, ["VEHICLE"], ["car"], [10], [1], ["a"])
            ts = 1_000_000 * int(unit[1:]) + 100_000 * k
            yield Frame(f"{split}-{unit}/{ts}", f"{split}-{unit}", ts, np.eye(4), pts,
                        boxes=boxes)
'''

SLOW_PRESET = """
name: slow
description: a slow source for the process tests
dataset:
  name: slow
  classes: [VEHICLE, PEDESTRIAN]
source:
  name: slow
"""


def slow_plugin(root: Path) -> Path:
    """A plugin distribution with the `slow` source under `root`; returns its directory."""
    d = root / "slow-plugin"
    if not d.exists():
        info = d / "aydiv_slow_plugin-0.1.dist-info"
        info.mkdir(parents=True)
        (d / "aydiv_slow_plugin.py").write_text(SLOW_MODULE)
        (info / "METADATA").write_text(
            "Metadata-Version: 2.1\nName: aydiv-slow-plugin\nVersion: 0.1\n"
        )
        (info / "entry_points.txt").write_text(
            "[aydiv.stages]\nsource.slow = aydiv_slow_plugin:SlowSource\n"
        )
        (d / "slow.yaml").write_text(textwrap.dedent(SLOW_PRESET))
    return d


def _env(plugin: Path | None, extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if plugin is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(plugin), os.environ.get("PYTHONPATH", "")])
    return {**env, **(extra or {})}


def start(args, stderr_path: Path, plugin: Path | None = None, env=None) -> subprocess.Popen:
    """`python -m aydiv_cli ARGS` in a new process group (as a shell job), stderr to a file;
    `env`: extra environment."""
    return subprocess.Popen(
        [sys.executable, "-m", "aydiv_cli", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=open(stderr_path, "w"),  # noqa: SIM115 - the child owns it
        start_new_session=True,
        env=_env(plugin, env),
    )


def _stat(pid: int) -> list[str] | None:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()  # [state, ppid, ...]


def children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is `pid` (Linux /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            st = _stat(int(d.name))
            if st is not None and st[0] != "Z" and int(st[1]) == pid:
                out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] != "Z"


def survivors(pids, timeout: float = 5.0) -> list[int]:
    """The `pids` still alive after up to `timeout` seconds (reaping takes a moment)."""
    deadline = time.time() + timeout
    while time.time() < deadline and any(map(alive, pids)):
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


def wait_for(predicate, proc: subprocess.Popen, timeout: float, what: str, stderr: Path):
    """Poll `predicate()` until true; fail early if `proc` ended."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            raise AssertionError(f"ended ({proc.returncode}) before {what}: {stderr.read_text()}")
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}: {stderr.read_text()[-2000:]}")


def temp_files(*dirs: Path) -> list[Path]:
    return [p for d in dirs if d.exists() for p in d.rglob(".*.tmp")]
