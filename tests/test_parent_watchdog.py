"""The parent-pid watchdog (`procs._watch_parent`), the portable fallback of Linux's
PR_SET_PDEATHSIG: with the death signal left unarmed, a worker whose parent is killed with
SIGKILL still exits, with ORPHAN_EXIT, by the watchdog alone.

Processes: this test -> keeper (a child subreaper, so that the orphaned worker becomes its
child and its exit status can be read) -> parent -> worker. The test kills the parent."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time

import pytest
from procs_kit import alive

from aydiv_cli.procs import ORPHAN_EXIT

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux prctl")

KEEPER = """
import ctypes, json, os, subprocess, sys
assert ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2], sys.argv[3]])
codes = {}
while True:  # the parent, then the worker once it is ours
    try:
        pid, status = os.waitpid(-1, 0)
    except ChildProcessError:
        break
    codes[pid] = os.waitstatus_to_exitcode(status)
print(json.dumps(codes), flush=True)
"""

PARENT = """
import subprocess, sys, time
subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]])
time.sleep(600)
"""

WORKER = """
import os, sys, time
from aydiv_cli import procs
procs.worker_process(os.getppid(), death_signal=sys.argv[1] == "armed", interval=0.1)
print(os.getppid(), os.getpid(), flush=True)
while True:
    time.sleep(1)  # only the parent's death ends this process
"""


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "the worker did not start"
    return proc.stdout.readline()


@pytest.mark.parametrize(("death_signal", "code"), [("unarmed", ORPHAN_EXIT), ("armed", -9)])
def test_a_worker_exits_when_its_parent_is_killed(death_signal, code):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    keeper = subprocess.Popen(
        [sys.executable, "-c", KEEPER, PARENT, WORKER, death_signal],
        stdout=subprocess.PIPE, text=True, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        parent, worker = map(int, _read_line(keeper, 60).split())
        time.sleep(0.5)  # five looks of the watchdog: it leaves a worker with a parent alone
        assert alive(worker)
        os.kill(parent, signal.SIGKILL)
        out, _ = keeper.communicate(timeout=20)  # generous: the watchdog looks every 0.1 s
        assert json.loads(out) == {str(parent): -signal.SIGKILL, str(worker): code}
    finally:
        if keeper.poll() is None:  # the group this test started: keeper, parent, worker
            os.killpg(keeper.pid, signal.SIGKILL)
            keeper.wait()
