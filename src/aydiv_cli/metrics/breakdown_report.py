"""The error breakdown for people: fixed-width tables (<= 80 columns) and bar charts."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import numpy as np

from aydiv_cli.metrics.breakdown import ERRORS, ORACLES, POINT_BINS, Breakdown
from aydiv_cli.metrics.plots import render_bars, safe_stem
from aydiv_cli.metrics.waymo import RANGE_BANDS
from aydiv_cli.png import write_png

WIDTH = 80
NAME_W = 16
CHILDREN = {"flip", "heading_other", "bkg_lookalike", "bkg_empty"}  # indented under a parent
# TPs with their heading errors, then the FP errors (bkg with its two kinds)
COUNT_ROWS = ("tp", "flip", "heading_other", "loc", "cls", "dupe", "both", "bkg") + tuple(
    e for e in ERRORS if e.startswith("bkg_")
)


def _key(t: str, level: int) -> str:
    return f"OBJECT_TYPE_TYPE_{t}_LEVEL_{level}"


def delta_table(bd: Breakdown, level: int = 2) -> list[str]:
    """Baseline and oracle gains in AP / APH points, one column pair per type."""
    types = bd.types[: (WIDTH - NAME_W) // 14]
    lines = [
        f"Waymo error breakdown, LEVEL_{level}: AP / APH points gained by fixing one error type",
        " " * NAME_W + "".join(f"{t[:13]:>14}" for t in types),
        " " * NAME_W + "".join(f"{'AP':>7}{'APH':>7}" for _ in types),
    ]
    base = [bd.baseline[_key(t, level)] for t in types]
    lines.append(
        f"{'baseline':<{NAME_W}}"
        + "".join(f"{b['AP'] * 100:7.1f}{b['APH'] * 100:7.1f}" for b in base)
    )
    for o in ORACLES:
        name = ("  " if o in CHILDREN else "") + o
        cells = [bd.deltas[o][_key(t, level)] for t in types]
        lines.append(
            f"{name:<{NAME_W}}"
            + "".join(f"{c['AP'] * 100:+7.1f}{c['APH'] * 100:+7.1f}" for c in cells)
        )
    return lines


def count_table(bd: Breakdown, level: int = 2) -> list[str]:
    """Error counts per type (predictions by their type, misses by the GT's), the misses by
    range band and by LiDAR points in the box, and the categories under look-alike errors."""
    types = bd.types[: (WIDTH - NAME_W) // 12]
    lv = f"LEVEL_{level}"
    lines = [
        f"Errors by type (misses at {lv}, points from {bd.points_source})",
        " " * NAME_W + "".join(f"{t[:11]:>12}" for t in types),
    ]

    def row(name, values):
        lines.append(f"{name:<{NAME_W}}" + "".join(f"{v:>12d}" for v in values))

    for e in COUNT_ROWS:
        row(("  " if e in CHILDREN else "") + e, [bd.counts[t][e] for t in types])
    row("missed", [bd.counts[t][f"missed_{lv}"] for t in types])
    for i, band in enumerate(RANGE_BANDS):
        row(f"  {band} m", [bd.missed_by_range[t][lv][i] for t in types])
    for i, pts in enumerate(POINT_BINS):
        row(f"  {pts} points", [bd.missed_by_points[t][lv][i] for t in types])
    parts = [
        f"{t}: " + ", ".join(f"{c} {n}" for c, n in bd.lookalike[t].items())
        for t in bd.types
        if bd.lookalike[t]
    ]
    if parts:
        lines += textwrap.wrap("bkg_lookalike on: " + "; ".join(parts), WIDTH)
    return lines


def render_chart(bd: Breakdown, t: str, title: str, level: int = 2) -> np.ndarray:
    """One type's oracle gains as a bar chart: AP and APH points per oracle."""
    key = _key(t, level)
    values = np.array([[bd.deltas[o][key]["AP"], bd.deltas[o][key]["APH"]] for o in ORACLES])
    base = bd.baseline[key]
    return render_bars(
        f"{title} | waymo {t} L{level} | baseline AP {base['AP'] * 100:.1f}, "
        f"APH {base['APH'] * 100:.1f}",
        list(ORACLES),
        [f"AP L{level}", f"APH L{level}"],
        values * 100,
        y_label="points gained",
        value_format="{:+.1f}",
    )


def write_charts(bd: Breakdown, out_dir: str | os.PathLike, title: str) -> list[Path]:
    """`<out_dir>/breakdown_<TYPE>.png` per type, written atomically; returns the paths."""
    out_dir = Path(out_dir)
    return [
        write_png(out_dir / f"breakdown_{safe_stem(t)}.png", render_chart(bd, t, title))
        for t in bd.types
    ]
