"""Pictures as PNG files: the one writer of every picture aydiv draws (a frame's BEV and
camera views, depth grids, PR curves, breakdown and ablation charts).

OpenCV's default PNG parameters (`cv2.imencode(".png", img)`), so a file's bytes depend on
its pixels only; written atomically (`atomic.write_bytes`). A picture OpenCV cannot encode
(an empty one, one of 2 or more than 4 channels) is a `DataError` naming the file, and
nothing is written, under its name or a temporary one. (The depth cache's 16-bit PNGs are
bytes inside the cache, `depthmap.encode_depth_png`, not files of this kind.)
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from aydiv_cli.atomic import write_bytes
from aydiv_cli.errors import DataError


def write_png(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Encode a BGR (or grey) picture as PNG and write it to `path` atomically; returns it."""
    try:
        ok, buf = cv2.imencode(".png", img)
    except cv2.error:
        ok = False
    if not ok:
        shape = "x".join(map(str, np.shape(img)))
        raise DataError(f"{path}: cannot encode a {shape} picture as PNG")
    write_bytes(path, buf.tobytes())
    return Path(path)
