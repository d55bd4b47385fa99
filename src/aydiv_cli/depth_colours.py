"""Depth as colour, and the colour bar that reads it back in metres (OpenCV turbo).

One mapping for every picture that colours by distance (depth panels, LiDAR points drawn
into a camera image): turbo on sqrt(depth / max_depth), red = near, blue = far, so the near
range gets more colours; depth <= 0 (no depth) is black. `colour_bar` draws the same
mapping as a horizontal strip with ticks labelled in metres.
"""

from __future__ import annotations

import cv2
import numpy as np

COLORMAP = getattr(cv2, "COLORMAP_TURBO", cv2.COLORMAP_JET)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def depth_level(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Metres -> colour-map index 0..255 (255 = at the sensor, 0 = max_depth or beyond)."""
    v = np.sqrt(np.clip(np.asarray(depth, np.float32) / max_depth, 0, 1))
    return (255 * (1 - v)).astype(np.uint8)


def depth_bgr(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Any shape of metres -> the same shape + (3,) BGR uint8; depth <= 0 stays black."""
    d = np.asarray(depth, np.float32)
    bgr = cv2.applyColorMap(depth_level(d, max_depth).reshape(-1, 1), COLORMAP)
    bgr = bgr.reshape(*d.shape, 3)
    bgr[d <= 0] = 0
    return bgr


def _ticks(max_depth: float) -> np.ndarray:
    """Round tick values from 0 to max_depth, about 5 to 10 of them."""
    step = 10.0 ** np.floor(np.log10(max_depth / 5))
    step = next(m * step for m in (1, 2, 5, 10) if max_depth / (m * step) <= 10)
    return np.arange(0.0, max_depth + 1e-9, step)


def colour_bar(width: int, max_depth: float, height: int = 44) -> np.ndarray:
    """A (height, width, 3) BGR strip: the depth colours from 0 (left) to max_depth, with
    ticks every round number of metres and the label `depth (m)`."""
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, bar = 80, width - 24, max(8, height // 3)
    metres = np.linspace(0, max_depth, max(x1 - x0, 1))
    img[4 : 4 + bar, x0:x1] = depth_bgr(np.maximum(metres, 1e-6), max_depth)[None]
    cv2.putText(img, "depth (m)", (6, 4 + bar), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for t in _ticks(max_depth):  # a loop over tick labels
        x = int(round(x0 + t / max_depth * (x1 - x0 - 1)))
        cv2.line(img, (x, 4 + bar), (x, 8 + bar), (0, 0, 0), 1)
        text = f"{t:g}"
        (tw, th), _ = cv2.getTextSize(text, FONT, 0.4, 1)
        cv2.putText(img, text, (x - tw // 2, 10 + bar + th), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img
