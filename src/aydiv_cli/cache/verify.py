"""Shard integrity: a shard's bytes must still be the ones its manifest's sha256 recorded.

Modes (`aydiv --verify MODE ...` or env `AYDIV_VERIFY`, default `fast`):
- `full`: hash every shard the first time a process opens it.
- `fast`: hash a shard once (the writer's own hash counts), then trust it while its file
  is unchanged: after a successful hash the file's (size, mtime, ctime, inode) is stamped
  in `.verified.json` beside the manifest, and a shard whose stat still matches its stamp
  is not hashed again. Any write to the file (even one that keeps its size and restores
  its mtime) changes its ctime, so the next open hashes it again. Silent media corruption
  that changes no metadata is what only `full` catches.
- `off`: trust the files (sizes and frame counts are still checked when reading).

A mismatch is a DataError naming the shard and the command that rebuilds it. Stamps are a
cache of work done, written best-effort (a read-only cache is simply hashed each time).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from aydiv_cli.atomic import write_json
from aydiv_cli.cache.manifest import Manifest, sha256_file
from aydiv_cli.errors import DataError, UsageError

VERIFY_ENV = "AYDIV_VERIFY"
MODES = ("full", "fast", "off")
STAMPS = ".verified.json"
_seen: set[tuple] = set()  # (path, sha256, stat) verified by this process


class ShardChecksumError(DataError):
    """A shard whose bytes no longer match its manifest's sha256 (exit 1)."""


def verify_mode() -> str:
    mode = os.environ.get(VERIFY_ENV, "fast").strip().lower() or "fast"
    if mode not in MODES:
        raise UsageError(f"{VERIFY_ENV}={mode!r}: expected one of {', '.join(MODES)}")
    return mode


def _stat(path: Path) -> list[int]:
    st = path.stat()
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


def _read_stamps(directory: Path) -> dict[str, Any]:
    try:
        data = json.loads((directory / STAMPS).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def shard_intact(directory: Path, rec: dict[str, Any], mode: str, stamps: dict) -> bool:
    """Whether shard `rec` of `directory` holds the bytes its record's sha256 says."""
    want = rec.get("sha256")
    path = Path(directory) / rec["file"]
    if mode == "off" or not want:
        return True
    try:
        stat = _stat(path)
    except OSError:
        return False
    key = (str(path), want, tuple(stat))
    if key in _seen:
        return True
    if mode == "fast" and stamps.get(rec["file"]) == [want, *stat]:
        _seen.add(key)
        return True
    try:
        ok = sha256_file(path) == want
    except OSError:
        return False
    if ok:
        _seen.add(key)
        stamps[rec["file"]] = [want, *stat]
    return ok


def save_stamps(directory: Path, stamps: dict, before: dict) -> None:
    if stamps != before:
        with contextlib.suppress(OSError):  # a read-only cache: hash again next time
            write_json(Path(directory) / STAMPS, stamps)


def stamp_written(directory: Path, rec: dict[str, Any]) -> None:
    """Stamp a shard just written (its record's sha256 was computed from the file on disk),
    so that `fast` readers need not hash it again. Call under the manifest's lock."""
    stamps = _read_stamps(Path(directory))
    before = dict(stamps)
    with contextlib.suppress(OSError):
        stamps[rec["file"]] = [rec["sha256"], *_stat(Path(directory) / rec["file"])]
    save_stamps(directory, stamps, before)


def verify_shards(
    manifest: Manifest, rebuild: str | Callable[[], str], mode: str | None = None
) -> None:
    """Check every shard of `manifest`; DataError naming the first corrupt one.

    `rebuild` is the command that rebuilds a shard, with `{unit}` and `{file}` fields, or a
    function returning it (called only for a corrupt shard: `frame_rebuild_command` imports
    the source stage, e.g. torch for the synthetic source)."""
    mode = mode or verify_mode()
    if mode == "off":
        return
    directory = manifest.path.parent
    stamps = _read_stamps(directory)
    before = dict(stamps)
    try:
        for unit, rec in manifest.shards.items():
            if not shard_intact(directory, rec, mode, stamps):
                file = directory / rec["file"]
                rebuild = rebuild if isinstance(rebuild, str) else rebuild()
                raise ShardChecksumError(
                    f"{file}: checksum mismatch, the shard changed on disk after it was "
                    f"written (its manifest records sha256 {rec['sha256'][:16]}...); rebuild "
                    f"it with: {rebuild.format(unit=unit, file=file)}"
                )
    finally:
        save_stamps(directory, stamps, before)


def damaged_units(manifest: Manifest, units: list[str], mode: str | None = None) -> set[str]:
    """Those of `units` (recorded in `manifest`) whose shard no longer matches its sha256."""
    mode = mode or verify_mode()
    directory = manifest.path.parent
    stamps = _read_stamps(directory)
    before = dict(stamps)
    bad = {u for u in units if not shard_intact(directory, manifest.shards[u], mode, stamps)}
    save_stamps(directory, stamps, before)
    return bad


def frame_rebuild_command(manifest: Manifest) -> str:
    """The `aydiv convert` that rebuilds one shard of this frame cache split."""
    from aydiv_cli import registry

    data = manifest.data
    split_path = manifest.path.parent
    source = (data.get("source") or {}).get("name", "")
    try:
        needs_dir = getattr(registry.get("source", source), "needs_source_dir", True)
    except Exception:  # an uninstalled plugin: say it anyway
        needs_dir = True
    cmd = (
        f"aydiv convert --preset {data.get('preset', 'PRESET')} --split {split_path.name} "
        f"--segments {{unit}} --cache-dir {split_path.parent.parent}"
    )
    return cmd + (" --source-dir DIR" if needs_dir else "")
