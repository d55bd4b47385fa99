"""Worker processes that die with their parent; SIGINT / SIGTERM that end a command as 130 / 143.

Main process. `stop_signals()` (the CLI wraps every command in it) makes SIGTERM raise
`Terminated`, a `KeyboardInterrupt` subclass, so every Ctrl-C path (the train loop's
checkpoint, ablate's report, an atomic write dropping its temporary file, convert stopping
its workers) handles the SIGTERM of SLURM, Docker or Kubernetes the same way. `exit_code()`
is 128 + the signal that stopped the command: 130 for SIGINT, 143 for SIGTERM.

Worker processes. `worker_process(parent_pid, stoppable)`, first thing in a worker's
initializer: SIGINT is ignored (Ctrl-C to the process group is the parent's to handle), and
so is SIGTERM for DataLoader workers (the parent finishes its step, checkpoints and shuts
them down); a `stoppable` worker (convert's, depth's) instead takes SIGTERM as "stop": inside
a job (`job()`) it raises `WorkerStop` there, so its atomic writes remove their temporary
files, then the worker exits; idle, it exits at once. On Linux prctl(PR_SET_PDEATHSIG,
SIGKILL) kills a worker the moment its parent dies, kill -9 included, and everywhere a
daemon thread polls `os.getppid()` as the portable fallback. An orphaned worker never
renames a file onto its final name (`exit_if_orphaned`, checked by the atomic writer), and
only parents record work in a manifest.

Starting workers. `stop_signals_blocked()`: the parent blocks SIGINT / SIGTERM while it
spawns workers; a child inherits the mask, so a Ctrl-C while workers start never reaches a
half-started interpreter (a traceback from its imports) and is discarded by the worker's
initializer. The parent itself records the signal (`StopRequest`) and acts on it between
steps of its pool loop, never inside the pool's own code. `stop_workers` sends SIGTERM to
stoppable workers and kills those still alive after a grace period.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
ORPHAN_EXIT = 70  # an orphaned worker's exit status (nobody reads it: its parent is gone)
PR_SET_PDEATHSIG = 1
WATCH_INTERVAL_S = 0.5

_received: int | None = None  # the signal that asked this process to stop
_parent: int | None = None  # set in worker processes: the pid they work for
_in_job = False
_stop_requested = False
_terminating = False


class Terminated(KeyboardInterrupt):
    """SIGTERM in the main process: unwinds like Ctrl-C, ends the command with 143."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class WorkerStop(SystemExit):
    """Raised inside a stoppable worker's job by SIGTERM (from its parent or the group)."""


def note(signum: int) -> None:
    """Remember that `signum` asked this process to stop (for `exit_code`)."""
    global _received
    _received = signum


def exit_code(err: BaseException | None = None) -> int:
    """128 + the stopping signal: `err`'s (SIGTERM for `Terminated`, SIGINT for another
    KeyboardInterrupt), else the last one noted, else SIGINT."""
    if err is not None:
        return 128 + int(getattr(err, "signum", signal.SIGINT))
    return 128 + int(_received or signal.SIGINT)


class StopRequest:
    """SIGINT / SIGTERM -> `requested` (the signal), for a loop to honour at its next step
    boundary (checkpoint, then stop); a second SIGINT raises KeyboardInterrupt at once.

    `raise_if_requested()` turns a recorded signal into its exception (KeyboardInterrupt, or
    `Terminated` for SIGTERM) at a point the caller chose. `deferred`: a second SIGINT is
    recorded too (for a loop that checks every fraction of a second), and a signal still
    recorded when the block ends without an error is raised there, so none is lost. Why a
    caller defers rather than blocks: a signal blocked in the main thread is still taken by any
    other thread that does not block it (OpenBLAS's and OpenMP's, started at import), and
    Python then runs the handler in the main thread at its next bytecode, e.g. inside
    `concurrent.futures` while it spawns a worker, leaving the pool half-started."""

    def __init__(self, deferred: bool = False):
        self.requested: int | None = None
        self.deferred = deferred
        self._old: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):
        if self.requested is not None and signum == signal.SIGINT and not self.deferred:
            raise KeyboardInterrupt
        self.requested = signum
        note(signum)

    def raise_if_requested(self) -> None:
        if self.requested is None:
            return
        signum, self.requested = self.requested, None
        if signum == signal.SIGTERM:
            raise Terminated(signum)
        raise KeyboardInterrupt

    def __exit__(self, exc_type, *_):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        if exc_type is None and self.deferred:
            self.raise_if_requested()
        return False


def rerun_command() -> str:
    """This command line, as the user can paste it to continue."""
    return shlex.join(["aydiv", *sys.argv[1:]])


def _raise_terminated(signum, _frame):
    global _terminating
    note(signum)
    if not _terminating:  # once: a second SIGTERM must not break the unwinding's cleanup
        _terminating = True
        raise Terminated(signum)


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """SIGTERM raises `Terminated` (main thread only; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _terminating
    _terminating = False
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """SIGINT / SIGTERM held back (and inherited blocked by children) for the block's duration."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a held-back signal is delivered now


def _set_parent_death_signal() -> bool:
    """prctl(PR_SET_PDEATHSIG, SIGKILL) on Linux; False where it is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, interval: float) -> None:
    """The portable fallback of the death signal: exit (ORPHAN_EXIT) once the parent is gone."""
    while True:
        time.sleep(interval)
        if os.getppid() != parent_pid:
            os._exit(ORPHAN_EXIT)


def _on_worker_stop(_signum, _frame):
    global _stop_requested
    if _stop_requested:  # the group's SIGTERM and the parent's: stop once, clean up in peace
        return
    _stop_requested = True
    if _in_job:
        raise WorkerStop(0)
    os._exit(0)


def worker_process(
    parent_pid: int,
    stoppable: bool = False,
    interval: float = WATCH_INTERVAL_S,
    death_signal: bool = True,
) -> None:
    """Make this process a worker of `parent_pid`: see the module docstring. `interval`:
    seconds between the watchdog's looks at the parent; `death_signal=False` leaves the
    death signal unarmed, so that a test sees the watchdog alone (every caller keeps it)."""
    global _parent
    _parent = parent_pid
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # also discards one held back while starting
    signal.signal(signal.SIGTERM, _on_worker_stop if stoppable else signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    if death_signal:
        _set_parent_death_signal()
    exit_if_orphaned()  # the parent may have died before the death signal was armed
    threading.Thread(
        target=_watch_parent, args=(parent_pid, interval), name="aydiv-parent-watch", daemon=True
    ).start()


def exit_if_orphaned(*leftovers: os.PathLike) -> None:
    """In a worker whose parent is gone: remove `leftovers` and exit now, recording and
    renaming nothing."""
    if _parent is not None and os.getppid() != _parent:
        for path in leftovers:
            with contextlib.suppress(OSError):
                os.unlink(path)
        os._exit(ORPHAN_EXIT)


@contextlib.contextmanager
def job() -> Iterator[None]:
    """A worker's unit of work: SIGTERM raises `WorkerStop` inside it; the worker exits after."""
    global _in_job
    _in_job = True
    try:
        yield
    finally:
        _in_job = False
        if _stop_requested:
            os._exit(0)


def stop_workers(processes: Iterable, grace: float = 10.0) -> None:
    """SIGTERM to stoppable workers (multiprocessing.Process); kill those still alive after
    `grace` seconds. Waits on their sentinels (the pool's own thread reaps them)."""
    from multiprocessing.connection import wait

    alive = [p for p in processes if p.exitcode is None]
    for p in alive:
        with contextlib.suppress(OSError, ValueError):
            p.terminate()
    deadline = time.monotonic() + grace
    waiting = {p.sentinel: p for p in alive}
    while waiting and time.monotonic() < deadline:
        for ready in wait(list(waiting), max(0.0, deadline - time.monotonic())):
            waiting.pop(ready, None)
    for p in waiting.values():
        with contextlib.suppress(OSError, ValueError):
            p.kill()
