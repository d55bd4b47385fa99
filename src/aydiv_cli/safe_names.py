"""Names taken from input data become paths only through here.

Split names (ImageSets file names, dataset folders), work units (KITTI index ranges, Waymo
segments, AV2 logs), ImageSets entries and frame ids come from files a user did not write
by hand. `path_component` is the one gate by which such a name becomes a file or folder
name: it *rejects* (never rewrites) anything that is not a plain name, because rewriting
could make two different inputs collide on one cache file. `file_stem` is the lossy
variant for pictures, whose names are for people (a frame id holds a `/`). `inside`
checks, as the last guard before a write, that a path stays under its root.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from aydiv_cli.errors import DataError

#: A plain name: letters, digits and `_ . + = -`, not starting with `.` or `-` (so never
#: `.`, `..`, a hidden file or an option), at most 200 characters.
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+=-]{0,199}")


class UnsafeName(DataError):
    """A name from input data that cannot be a path component (exit 1)."""


def path_component(name: object, what: str, where: str | os.PathLike | None = None) -> str:
    """`name` unchanged when it is a plain name, else UnsafeName naming `what` and `where`."""
    text = name if isinstance(name, str) else str(name)
    if PLAIN_NAME.fullmatch(text):
        return text
    if text in ("", ".", ".."):
        why = "is empty" if not text else "names a folder, not an entry"
    elif "/" in text or "\\" in text:
        why = "contains a path separator"
    elif text[0] in ".-":
        why = f"starts with {text[0]!r}"
    elif len(text) > 200:
        why = "is longer than 200 characters"
    else:
        bad = next(c for c in text if not re.fullmatch(r"[A-Za-z0-9_.+=-]", c))
        why = f"contains the character {bad!r}"
    prefix = f"{where}: " if where is not None else ""
    raise UnsafeName(
        f"{prefix}{what} {text!r} {why}; names from the data become file names, so only "
        "letters, digits and _ . + = - are allowed"
    )


def file_stem(name: str, fallback: str = "frame") -> str:
    """A readable file stem for `name` (a frame id, a camera): other characters become `_`."""
    stem = re.sub(r"[^A-Za-z0-9_.+=-]+", "_", name).strip("_.-")
    return stem if PLAIN_NAME.fullmatch(stem) else fallback


def inside(root: str | os.PathLike, path: str | os.PathLike) -> Path:
    """`path` when it resolves to a place under `root`; DataError otherwise."""
    root_r, path_r = Path(root).resolve(), Path(path).resolve()
    if path_r != root_r and root_r not in path_r.parents:
        raise DataError(f"{path}: refusing to write outside {root}")
    return Path(path)
