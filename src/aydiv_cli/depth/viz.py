"""Depth pictures: coloured depth maps beside the camera image (OpenCV colormap).

A picture is a 2x2 grid: camera image | sparse LiDAR depth (points dilated to 3x3 so they
are visible, the nearer point winning), completed depth | ground truth (when the source has
it; otherwise the completion's absolute error is not available and the cell shows the
image again). Colours: turbo, red = near, blue = far, on sqrt(depth / max_depth) so the near
range gets more colours; black = no depth.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from aydiv_cli.atomic import write_bytes
from aydiv_cli.safe_names import file_stem

COLORMAP = getattr(cv2, "COLORMAP_TURBO", cv2.COLORMAP_JET)


def colorize(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) BGR uint8; 0 stays black."""
    d = np.asarray(depth, np.float32)
    v = np.sqrt(np.clip(d / max_depth, 0, 1))
    bgr = cv2.applyColorMap((255 * (1 - v)).astype(np.uint8), COLORMAP)
    bgr[d <= 0] = 0
    return bgr


def dilate_nearest(sparse: np.ndarray, size: int = 3) -> np.ndarray:
    """Grow each point to size x size pixels, the nearer point winning (for display)."""
    big = float(sparse.max()) + 1.0
    inv = np.where(sparse > 0, big - sparse, 0).astype(np.float32)
    inv = cv2.dilate(inv, np.ones((size, size), np.uint8))
    return np.where(inv > 0, big - inv, 0).astype(np.float32)


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    scale = max(img.shape[1] / 640, 0.35)
    th = max(1, round(scale * 1.5))
    org = (int(6 * scale) + 2, int(22 * scale) + 2)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), th + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), th, cv2.LINE_AA)
    return img


def depth_picture(
    image_rgb: np.ndarray | None,
    sparse: np.ndarray,
    dense: np.ndarray,
    gt: np.ndarray | None,
    max_depth: float,
    method: str,
) -> np.ndarray:
    """The 2x2 BGR picture of one camera image."""
    h, w = dense.shape
    if image_rgb is None:
        image = np.zeros((h, w, 3), np.uint8)
    else:
        image = np.ascontiguousarray(image_rgb[:, :, ::-1])
    cells = [
        _label(image, "image"),
        _label(
            colorize(dilate_nearest(sparse), max_depth), f"sparse ({int((sparse > 0).sum())} px)"
        ),
        _label(colorize(dense, max_depth), method),
        _label(colorize(gt, max_depth), "ground truth")
        if gt is not None
        else _label(image, "no GT"),
    ]
    return np.vstack([np.hstack(cells[:2]), np.hstack(cells[2:])])


def picture_path(viz_dir: Path, frame_id: str, camera: str, method: str) -> Path:
    safe = file_stem(f"{frame_id}_{camera}")
    return Path(viz_dir) / f"{safe}_{method}.png"


def write_picture(path: Path, picture: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", picture)
    if not ok:
        raise ValueError("could not encode the picture as PNG")
    write_bytes(path, buf.tobytes())
