"""What every dataset source needs: bad-file errors, label tables, image headers, counts.

Error handling: readers raise `BadFile(path, message)`; a source stage catches it where the
damage ends (a frame for a per-frame file, the whole unit for a per-log/segment file) and
hands it to `SourceStage.problem`, which fails or records-and-skips per `--on-error`.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import cached_property
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from aydiv_cli.contracts.source import WorkUnit
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import BASE_POINT_FEATURES
from aydiv_cli.geometry.boxes import count_points_in_boxes


class BadFile(Exception):
    """A dataset file that cannot be used: `path` names it, `message` says why (one line)."""

    def __init__(self, path: str | Path, message: str):
        super().__init__(f"{path}: {message}")
        self.path = str(path)
        self.message = message


def map_labels(categories: np.ndarray, table: dict[str, str | None]) -> np.ndarray:
    """Preset class per dataset category (None when the table has no class for it)."""
    categories = np.asarray(categories, dtype=object)
    if len(categories) == 0:
        return np.zeros(0, dtype=object)
    uniq, inverse = np.unique(categories.astype(str), return_inverse=True)
    return np.array([table.get(c) for c in uniq], dtype=object)[inverse.reshape(-1)]


def count_points(points: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Points inside each box (the cache's definition) as int32."""
    if len(params) == 0:
        return np.zeros(0, np.int32)
    n = count_points_in_boxes(
        torch.from_numpy(np.ascontiguousarray(points[:, :3], dtype=np.float64)),
        torch.from_numpy(np.ascontiguousarray(params, dtype=np.float64)),
    )
    return n.numpy().astype(np.int32)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers carry the size; C4 (DHT), C8 (JPG) and CC (DAC) do not.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size(data: bytes, fmt: str, path: str | Path) -> tuple[int, int]:
    """(width, height) from a PNG or JPEG header, without decoding the image."""
    if fmt == "png":
        if data[:8] != _PNG_SIGNATURE or data[12:16] != b"IHDR":
            raise BadFile(path, "not a PNG file (bad signature)")
        return struct.unpack(">II", data[16:24])
    if fmt == "jpeg":
        if data[:2] != b"\xff\xd8":
            raise BadFile(path, "not a JPEG file (no SOI marker)")
        i = 2
        while i + 9 <= len(data):
            if data[i] != 0xFF:
                raise BadFile(path, f"corrupt JPEG header (no marker at byte {i})")
            marker = data[i + 1]
            if marker == 0xFF:  # fill byte
                i += 1
                continue
            if marker in _JPEG_SOF:
                h, w = struct.unpack(">HH", data[i + 5 : i + 9])
                return w, h
            if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
                i += 2
                continue
            (length,) = struct.unpack(">H", data[i + 2 : i + 4])
            i += 2 + length
        raise BadFile(path, "corrupt JPEG (no frame header with the image size)")
    raise ValueError(f"unknown image format {fmt!r}")


def read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise BadFile(path, "missing file") from None
    except OSError as e:
        raise BadFile(path, f"cannot read ({e.strerror or e})") from None


def require_columns(table: pa.Table | pa.Schema, names: Sequence[str], path) -> None:
    """BadFile naming the first missing column."""
    have = set(table.names if isinstance(table, pa.Schema) else table.column_names)
    for name in names:
        if name not in have:
            raise BadFile(path, f"missing column {name!r}")


def require_numeric(table: pa.Table | pa.Schema, names: Sequence[str], path) -> None:
    """BadFile naming the first of `names` whose column does not hold numbers (a mistyped
    column would otherwise fail deep inside a conversion)."""
    schema = table if isinstance(table, pa.Schema) else table.schema

    def numeric(t) -> bool:  # numbers, or lists of numbers (a transform, a range image)
        if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
            return numeric(t.value_type)
        return pa.types.is_integer(t) or pa.types.is_floating(t)

    for name in names:
        t = schema.field(name).type
        if not numeric(t):
            raise BadFile(path, f"column {name!r} holds {t}, not numbers")


def chunk_units(items: Sequence[str], per_unit: int) -> list[tuple[WorkUnit, list[str]]]:
    """Consecutive chunks of `per_unit` items, each named '<first>-<last>'."""
    out = []
    for k in range(0, len(items), per_unit):
        chunk = list(items[k : k + per_unit])
        out.append((WorkUnit(f"{chunk[0]}-{chunk[-1]}", len(chunk)), chunk))
    return out


class FolderSplits:
    """Mixin for sources whose splits are the data-holding sub-folders of `source_dir`.

    Subclasses say what a split folder looks like (`is_split_dir`); the extra point features
    come from their config's `extra_features`.
    """

    def is_split_dir(self, d: Path) -> bool:
        raise NotImplementedError

    @cached_property
    def _split_dirs(self) -> dict[str, Path]:
        dirs = sorted(p for p in self.source_dir.iterdir() if p.is_dir())
        return {d.name: d for d in dirs if self.is_split_dir(d)}

    def splits(self) -> list[str]:
        return list(self._split_dirs)

    def point_features(self) -> tuple[str, ...]:
        return BASE_POINT_FEATURES + tuple(self.config.extra_features)

    def _split(self, split: str) -> Path:
        if split not in self._split_dirs:
            have = ", ".join(self._split_dirs) or "none"
            raise UsageError(f"{self.name} has no split {split!r} (it has: {have})")
        return self._split_dirs[split]
