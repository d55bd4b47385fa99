"""Charts drawn with OpenCV (no plotting library needed): PR curves, grouped bar charts."""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from aydiv_cli.contracts.metric import Curve
from aydiv_cli.png import write_png

W, H = 720, 540
LEFT, RIGHT, TOP, BOTTOM = 70, 20, 50, 60
# BGR, matplotlib's tab10 order.
COLOURS = [
    (180, 119, 31),
    (14, 127, 255),
    (44, 160, 44),
    (40, 39, 214),
    (189, 103, 148),
    (75, 86, 140),
    (194, 119, 227),
    (127, 127, 127),
]
FONT = cv2.FONT_HERSHEY_SIMPLEX
MARK_COLOUR = (205, 240, 255)  # BGR light amber: the band behind a marked group


def _xy(r: np.ndarray, p: np.ndarray) -> np.ndarray:
    x = LEFT + np.clip(r, 0, 1) * (W - LEFT - RIGHT)
    y = H - BOTTOM - np.clip(p, 0, 1) * (H - TOP - BOTTOM)
    return np.stack([x, y], 1).round().astype(np.int32)


def render(curve: Curve) -> np.ndarray:
    """A (H, W, 3) BGR picture: axes 0..1, grid, one polyline per series, legend (each
    series with its AP when the curve carries it), on a white box over the curves."""
    img = np.full((H, W, 3), 255, np.uint8)
    for t in np.linspace(0, 1, 11):
        (x0, y0), (x1, y1) = _xy(np.array([t, t]), np.array([0.0, 1.0]))
        cv2.line(img, (x0, y0), (x1, y1), (230, 230, 230), 1)
        (x0, y0), (x1, y1) = _xy(np.array([0.0, 1.0]), np.array([t, t]))
        cv2.line(img, (x0, y0), (x1, y1), (230, 230, 230), 1)
        x, y = _xy(np.array([t]), np.array([0.0]))[0]
        cv2.putText(img, f"{t:.1f}", (x - 12, y + 20), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
        x, y = _xy(np.array([0.0]), np.array([t]))[0]
        cv2.putText(img, f"{t:.1f}", (x - 35, y + 4), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    corners = _xy(np.array([0.0, 1.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0, 1.0]))
    cv2.polylines(img, [corners], True, (0, 0, 0), 1)
    cv2.putText(img, curve.title, (LEFT, 30), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "recall", (W // 2 - 20, H - 15), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "precision", (5, TOP - 10), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, p) in enumerate(curve.precision.items()):
        r = np.asarray(curve.recall[name], np.float64)
        p = np.asarray(p, np.float64)
        colour = COLOURS[i % len(COLOURS)]
        if len(r):  # points in the order given (cutoff / rank order traces the curve)
            cv2.polylines(img, [_xy(r, p)], False, colour, 2, cv2.LINE_AA)
    texts = [f"{n}  {curve.ap[n]}" if n in curve.ap else n for n in curve.precision]
    width = max([cv2.getTextSize(t, FONT, 0.45, 1)[0][0] for t in texts], default=0)
    x0 = W - RIGHT - width - 45
    if texts:
        box = ((x0 - 6, TOP + 4), (W - RIGHT - 4, TOP + 26 + 20 * (len(texts) - 1)))
        cv2.rectangle(img, *box, (255, 255, 255), -1)
        cv2.rectangle(img, *box, (160, 160, 160), 1)
    for i, text in enumerate(texts):  # the legend
        ly, colour = TOP + 20 + 20 * i, COLOURS[i % len(COLOURS)]
        cv2.line(img, (x0, ly - 4), (x0 + 25, ly - 4), colour, 2)
        cv2.putText(img, text, (x0 + 32, ly), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def safe_stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "curve"


def write_plots(curves: dict[str, Curve], out_dir: str | os.PathLike) -> list[Path]:
    """One PNG per curve, `<out_dir>/pr_<key>.png`, written atomically; returns the paths."""
    out_dir = Path(out_dir)
    return [
        write_png(out_dir / f"pr_{safe_stem(key)}.png", render(curve))
        for key, curve in curves.items()
    ]


def _nice_top(v: float) -> float:
    """The smallest 1, 2 or 5 times a power of ten at or above v (v > 0)."""
    exp = 10.0 ** np.floor(np.log10(v))
    return float(next(m * exp for m in (1, 2, 5, 10) if m * exp >= v * (1 - 1e-9)))


def render_bars(
    title: str,
    groups: list[str],
    series: list[str],
    values: np.ndarray,
    errors: np.ndarray | None = None,
    y_label: str = "",
    value_format: str | None = None,
    marked: int | None = None,
    marked_as: str = "reference",
) -> np.ndarray:
    """A grouped bar chart: one group per `groups` entry, one bar per series, (G, S) values
    (NaN: no bar), optional symmetric error bars; y from 0 to a round number above the top.
    `value_format` (e.g. "{:.1f}"): each visible bar's value written above it. `marked`: the
    index of a group drawn on a shaded band, its name in bold with `marked_as` under it."""
    values = np.asarray(values, np.float64).reshape(len(groups), len(series))
    errors = None if errors is None else np.asarray(errors, np.float64).reshape(values.shape)
    gap = 26
    w = max(W, LEFT + RIGHT + (18 * len(series) + gap) * len(groups) + gap)
    h = H
    group_w = (w - LEFT - RIGHT - gap) // max(1, len(groups))  # the groups fill the width
    bar_w = min(40, (group_w - gap) // max(1, len(series)))
    img = np.full((h, w, 3), 255, np.uint8)
    tops = values + (np.nan_to_num(errors) if errors is not None else 0)
    finite = tops[np.isfinite(tops)]
    top = _nice_top(float(finite.max())) if finite.size and finite.max() > 0 else 1.0
    plot_h = h - TOP - BOTTOM - 20

    def y_of(v):
        return int(round(h - BOTTOM - np.clip(v / top, 0, 1) * plot_h))

    for t in np.linspace(0, top, 6):
        y = y_of(t)
        cv2.line(img, (LEFT, y), (w - RIGHT, y), (230, 230, 230), 1)
        cv2.putText(img, f"{t:.3g}", (8, y + 4), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.line(img, (LEFT, h - BOTTOM), (w - RIGHT, h - BOTTOM), (0, 0, 0), 1)
    cv2.line(img, (LEFT, TOP + 20), (LEFT, h - BOTTOM), (0, 0, 0), 1)
    cv2.putText(img, title, (LEFT, 30), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    if y_label:
        cv2.putText(img, y_label, (5, TOP + 10), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if marked is not None:
        xm = LEFT + gap // 2 + marked * group_w
        cv2.rectangle(img, (xm, TOP + 20), (xm + group_w, h - BOTTOM - 1), MARK_COLOUR, -1)
    for g, name in enumerate(groups):
        x0 = LEFT + gap + g * group_w + (group_w - gap - bar_w * len(series)) // 2
        last = (-1, 0)  # right end and baseline of the group's last value label
        for s in range(len(series)):
            v = values[g, s]
            if not np.isfinite(v):
                continue
            colour = COLOURS[s % len(COLOURS)]
            x = x0 + s * bar_w
            cv2.rectangle(img, (x, y_of(v)), (x + bar_w - 3, h - BOTTOM), colour, -1)
            if value_format is not None and y_of(v) < h - BOTTOM:
                text = value_format.format(v)
                (tw, _), _ = cv2.getTextSize(text, FONT, 0.33, 1)
                xt, yt = x + (bar_w - 3) // 2 - tw // 2, y_of(v) - 4
                if s and xt < last[0] and abs(yt - last[1]) < 16:  # would overlap: go above
                    yt = min(yt, last[1]) - 14
                cv2.putText(img, text, (xt, yt), FONT, 0.33, (0, 0, 0), 1, cv2.LINE_AA)
                last = (xt + tw + 2, yt)
            if errors is not None and np.isfinite(errors[g, s]) and errors[g, s] > 0:
                xc, lo, hi = x + (bar_w - 3) // 2, y_of(v - errors[g, s]), y_of(v + errors[g, s])
                cv2.line(img, (xc, lo), (xc, hi), (0, 0, 0), 1)
                cv2.line(img, (xc - 3, lo), (xc + 3, lo), (0, 0, 0), 1)
                cv2.line(img, (xc - 3, hi), (xc + 3, hi), (0, 0, 0), 1)
        label = name if len(name) <= 16 else name[:15] + "~"
        (tw, _), _ = cv2.getTextSize(label, FONT, 0.4, 1)
        xl = x0 + (bar_w * len(series)) // 2 - tw // 2
        crowded = max(cv2.getTextSize(n, FONT, 0.4, 1)[0][0] for n in groups) > group_w - 4
        yl = h - BOTTOM + 18 + 16 * (g % 2 if crowded else 0)  # long names: alternate rows
        bold = 2 if g == marked else 1
        cv2.putText(img, label, (xl, yl), FONT, 0.4, (0, 0, 0), bold, cv2.LINE_AA)
        if g == marked:
            (tw, _), _ = cv2.getTextSize(f"({marked_as})", FONT, 0.35, 1)
            xr = x0 + (bar_w * len(series)) // 2 - tw // 2
            cv2.putText(img, f"({marked_as})", (xr, yl + 14), FONT, 0.35, (0, 0, 0), 1,
                        cv2.LINE_AA)  # fmt: skip
    for s, name in enumerate(series):
        lx = w - RIGHT - 150 - 110 * (len(series) - 1 - s)
        colour = COLOURS[s % len(COLOURS)]
        cv2.rectangle(img, (lx, TOP - 8), (lx + 14, TOP + 4), colour, -1)
        cv2.putText(img, name, (lx + 20, TOP + 4), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img
