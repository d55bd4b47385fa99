"""The one temporary-name convention of aydiv's writers, and cleaning what killed runs left.

`temp_path` names `DIR/.NAME.PID-HOST.XXXXXXXX.tmp` (PID the writer's, HOST six hex digits
of its machine's name, XXXXXXXX eight random hex digits): the atomic writer's temporary
file (`atomic.atomic_path`, renamed onto `DIR/NAME`), and the other writers' too, e.g. the
ground-truth database's folder (`data.gtdb`) and the run log's rewrite (`train.logging`).
A run killed by SIGKILL, the OOM killer or a power cut leaves it behind. The first time a
process writes into a directory, `clean_once` removes there every entry that (1) matches
that pattern (a file also the older one without PID-HOST, `.NAME.XXXXXXXX.tmp`), (2) was
last modified before this process started, (3) was written on this machine (another
machine sharing the file system cleans its own: its clock and its processes are not ours
to judge) and (4) whose PID is no running process. A file is unlinked; a directory (only of
the PID-HOST form) is removed as a tree with `shutil.rmtree`, which never follows a link
inside it. Nothing else is touched: not other names, not links (to a file or a directory),
not an entry another process may still be writing. Worker processes do not clean
(`disable()`): their parent cleans the directories it writes to.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import socket
import stat
import threading
import time
from pathlib import Path

SUFFIX = ".tmp"
TEMP_NAME = re.compile(
    r"^\.(?P<target>.+?)\.(?:(?P<pid>\d+)-(?P<host>[0-9a-f]{6})\.)?[a-z0-9_]{8}\.tmp$"
)
HOST = hashlib.sha1(socket.gethostname().encode()).hexdigest()[:6]

_cleaned: set[str] = set()
_lock = threading.Lock()
_enabled = True


def prefix(target: str) -> str:
    """mkstemp's prefix for a temporary file of `target` written by this process."""
    return f".{target}.{os.getpid()}-{HOST}."


def temp_path(directory: Path, target: str) -> Path:
    """A fresh temporary name (file or folder) for `target` in `directory` (pid, host and 32
    random bits: only this process could have made it, so the writer may remove it on any
    failure)."""
    return directory / f"{prefix(target)}{os.urandom(4).hex()}{SUFFIX}"


def _process_start() -> float:
    """When this process started (wall clock): /proc on Linux, else the time of this import."""
    try:
        stat = Path("/proc/self/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, starttime
        with open("/proc/stat") as fh:
            boot = next(int(line.split()[1]) for line in fh if line.startswith("btime "))
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return time.time()


STARTED = min(_process_start(), time.time())


def disable() -> None:
    """This process is a worker: leave cleaning to its parent."""
    global _enabled
    _enabled = False


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True  # exists (another user's), or not a pid we can judge: keep the file
    return True


def is_stale(path: Path, started: float = STARTED) -> bool:
    """`path` is a temporary file or folder of ours left by a run that is gone (see module
    docstring); never a link."""
    m = TEMP_NAME.match(path.name)
    if m is None:
        return False
    try:
        st = path.lstat()
    except OSError:
        return False
    folder = stat.S_ISDIR(st.st_mode)
    if not (stat.S_ISREG(st.st_mode) or folder) or st.st_mtime >= started:
        return False
    if m["pid"] is None:  # an older aydiv's file name: age is all there is to judge
        return not folder
    return m["host"] == HOST and not _running(int(m["pid"]))


def _remove(path: Path) -> None:
    """Unlink a file; remove a folder's tree (rmtree refuses a link, follows none inside)."""
    if stat.S_ISDIR(path.lstat().st_mode):
        shutil.rmtree(path)
    else:
        path.unlink()


def clean_stale(directory: str | os.PathLike, started: float = STARTED) -> list[Path]:
    """Remove the stale temporary files and folders in `directory` (not below it); return
    them."""
    removed: list[Path] = []
    try:
        candidates = [p for p in Path(directory).iterdir() if p.name.endswith(SUFFIX)]
    except OSError:
        return removed
    for p in candidates:
        if is_stale(p, started):
            with contextlib.suppress(OSError):
                _remove(p)
                removed.append(p)
    return removed


def clean_once(directory: str | os.PathLike) -> None:
    """`clean_stale(directory)` the first time this process writes there."""
    if not _enabled:
        return
    key = os.path.abspath(directory)
    with _lock:
        if key in _cleaned:
            return
        _cleaned.add(key)
    clean_stale(key)
