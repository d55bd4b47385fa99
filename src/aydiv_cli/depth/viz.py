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

from aydiv_cli.depth_colours import colour_bar, depth_bgr
from aydiv_cli.safe_names import file_stem

MIN_WIDTH = 1024  # the 2x2 grid is enlarged to at least this width


def colorize(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) BGR uint8; 0 stays black."""
    return depth_bgr(depth, max_depth)


def _enlarge(img: np.ndarray, factor: int) -> np.ndarray:
    if factor == 1:
        return img
    return cv2.resize(img, None, fx=factor, fy=factor, interpolation=cv2.INTER_NEAREST)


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
    """The 2x2 BGR picture of one camera image, with its colour bar in metres underneath."""
    h, w = dense.shape
    if image_rgb is None:
        image = np.zeros((h, w, 3), np.uint8)
    else:
        image = np.ascontiguousarray(image_rgb[:, :, ::-1])
    k = max(1, -(-MIN_WIDTH // (2 * w)))  # ceil: two cells side by side reach MIN_WIDTH
    image = _enlarge(image, k)
    cells = [
        _label(image, "image"),
        _label(
            _enlarge(colorize(dilate_nearest(sparse), max_depth), k),
            f"sparse ({int((sparse > 0).sum())} px)",
        ),
        _label(_enlarge(colorize(dense, max_depth), k), method),
        _label(_enlarge(colorize(gt, max_depth), k), "ground truth")
        if gt is not None
        else _label(image, "no GT"),
    ]
    grid = np.vstack([np.hstack(cells[:2]), np.hstack(cells[2:])])
    return np.vstack([grid, colour_bar(grid.shape[1], max_depth)])


def picture_path(viz_dir: Path, frame_id: str, camera: str, method: str) -> Path:
    safe = file_stem(f"{frame_id}_{camera}")
    return Path(viz_dir) / f"{safe}_{method}.png"
