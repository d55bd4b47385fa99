"""Atomic file output: write to a temporary name beside the target, rename on success.

Every file aydiv writes for another step to read (cache shards, manifests, checkpoints,
predictions, metrics) goes through here, so an interrupted or failed write never leaves a
half-written file under the final name. The temporary name carries the writer's pid
(`stale_temps`), and the first write into a directory removes the temporary files that
killed runs left there; a worker whose parent is gone renames nothing (`procs`).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from aydiv_cli.procs import exit_if_orphaned
from aydiv_cli.stale_temps import clean_once, temp_path


def _file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


_FILE_MODE = _file_mode()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename it onto `path` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_once(path.parent)
    # named before it exists, so that an interrupt (Ctrl-C, SIGTERM) at any point from its
    # creation on still removes it
    tmp = temp_path(path.parent, path.name)
    try:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        yield tmp
        os.chmod(tmp, _FILE_MODE)  # created 0600; outputs get the usual 0666 & ~umask
        exit_if_orphaned(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
