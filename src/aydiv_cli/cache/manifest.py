"""`manifest.json` of a cache split: what produced it and which shards are complete.

Layout: `<cache>/<dataset>/<split>/frames-<shard>.parquet` + `manifest.json`. The manifest
holds the schema version, the producing stage and its config, the preset name and hash,
the list of work units (shards) the split must have, and per finished shard its frame
count, byte size and sha256, and for a unit converted under `--on-error skip` with problems
the `skipped` files and reasons (such a unit is retried by the next conversion). A shard
appears in `shards` only after its file was renamed
into place; `state` is `complete` once every expected unit has a shard. Updates take an
exclusive lock on `manifest.lock`, so parallel workers and several machines sharing a
filesystem (`--shard i/n`) can fill one split.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aydiv_cli.atomic import write_json
from aydiv_cli.cache.schema import SCHEMA_VERSION
from aydiv_cli.errors import DataError

MANIFEST = "manifest.json"


def shard_file(unit: str) -> str:
    return f"frames-{unit}.parquet"


def sha256_file(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


@dataclass
class Manifest:
    path: Path
    data: dict[str, Any]

    @property
    def shards(self) -> dict[str, dict[str, Any]]:
        return self.data.setdefault("shards", {})

    @property
    def units(self) -> list[str]:
        return self.data.get("units", [])

    @property
    def complete(self) -> bool:
        return self.data.get("state") == "complete"

    @property
    def num_frames(self) -> int:
        return sum(s["frames"] for s in self.shards.values())

    @property
    def skipped_units(self) -> dict[str, list[dict[str, str]]]:
        """Units converted with something skipped (`--on-error skip`): their (file, reason)s."""
        return {u: rec["skipped"] for u, rec in self.shards.items() if rec.get("skipped")}

    def shard_ok(self, unit: str) -> bool:
        """The unit is recorded, nothing of it was skipped, and its file is present with the
        recorded size."""
        rec = self.shards.get(unit)
        if rec is None or rec.get("skipped"):
            return False
        path = self.path.parent / rec["file"]
        return path.exists() and path.stat().st_size == rec["bytes"]

    def missing_units(self) -> list[str]:
        return [u for u in self.units if u not in self.shards]

    @classmethod
    def read(cls, split_dir: Path) -> Manifest:
        path = Path(split_dir) / MANIFEST
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise
        except (OSError, ValueError) as e:  # JSONDecodeError, UnicodeDecodeError
            raise DataError(f"{path}: unreadable cache manifest ({e})") from None
        if not isinstance(data, dict):
            raise DataError(f"{path}: cache manifest is not a JSON object")
        version = data.get("schema_version")
        if version != SCHEMA_VERSION:
            raise DataError(
                f"{path}: cache schema version {version!r}, this aydiv reads version "
                f"{SCHEMA_VERSION}; convert the data again into a new cache directory"
            )
        return cls(path, data)


@contextlib.contextmanager
def locked_manifest(split_dir: Path, init: dict[str, Any]) -> Iterator[Manifest]:
    """Read-modify-write the manifest under an exclusive lock.

    `init` seeds a new manifest; for an existing one its `units` are merged in (in the order
    of `init["unit_order"]`, the source's full unit list) and its identity keys (source,
    source_hash) must agree, so two different sources can never fill one split.
    """
    split_dir = Path(split_dir)
    split_dir.mkdir(parents=True, exist_ok=True)
    with open(split_dir / "manifest.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            manifest = Manifest.read(split_dir)
        except FileNotFoundError:
            manifest = Manifest(split_dir / MANIFEST, {"schema_version": SCHEMA_VERSION})
            manifest.data.update(init)
            manifest.data["created"] = time.time()
        else:
            ours, theirs = init.get("source_hash"), manifest.data.get("source_hash")
            if ours and theirs and ours != theirs:
                raise DataError(
                    f"{manifest.path}: this cache was written by source "
                    f"{manifest.data.get('source', {}).get('name')!r} with another config "
                    f"(hash {theirs}, now {ours}); use another --cache-dir or delete "
                    f"{split_dir} to convert again"
                )
            units = list(manifest.units)
            units += [u for u in init.get("units", []) if u not in set(units)]
            # keep the source's own unit order, so a split filled piecewise (--segments,
            # --shard) lists its frames in the same order as one converted in one go
            rank = {u: i for i, u in enumerate(init.get("unit_order", []))}
            manifest.data["units"] = sorted(units, key=lambda u: rank.get(u, len(rank)))
        yield manifest
        manifest.data["state"] = "complete" if not manifest.missing_units() else "incomplete"
        manifest.data["updated"] = time.time()
        write_json(manifest.path, manifest.data)
