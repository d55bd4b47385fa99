"""What every metric stage returns and the base class of metric stages."""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from aydiv_cli.errors import BelowThreshold, UsageError
from aydiv_cli.predictions import BoxTable
from aydiv_cli.registry import Stage


@dataclass
class Curve:
    """One picture: precision-like series over recall (e.g. P and P_H of VEHICLE L2)."""

    title: str
    recall: dict[str, np.ndarray]  # series name -> recall values
    precision: dict[str, np.ndarray]  # series name -> precision values
    ap: dict[str, str] = field(default_factory=dict)  # series -> legend text, "APH 0.712"


@dataclass
class MetricResult:
    """A metric's numbers under the official key names, and how to read them.

    `metrics`: official key -> {metric: value} (Waymo `OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2` ->
    {AP, APH}; AV2 category / `AVERAGE_METRICS` -> {AP, ATE, ASE, AOE, CDS}; KITTI `Car_3d`
    -> {`moderate_R40`, `moderate`, ...}). `summary`: named aggregates, one of which is the
    `headline` (name, value). `details`: counts and per-cutoff tables. `curves`: PR curves.
    """

    metric: str
    metrics: dict[str, dict[str, float]]
    summary: dict[str, float]
    headline: tuple[str, float]
    details: dict[str, Any] = field(default_factory=dict)
    curves: dict[str, Curve] = field(default_factory=dict)

    def value(self, key: str) -> float:
        """A summary name (e.g. `mAPH_L2`) or `OFFICIAL_KEY/METRIC` (split at the last `/`)."""
        if key in self.summary:
            return self.summary[key]
        head, sep, tail = key.rpartition("/")
        if sep and head in self.metrics and tail in self.metrics[head]:
            return self.metrics[head][tail]
        names = list(self.summary) + [f"{k}/{m}" for k, row in self.metrics.items() for m in row]
        close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise UsageError(
            f"--fail-under {key}: no such {self.metric} metric{hint} (use a summary name: "
            f"{', '.join(self.summary)}, or OFFICIAL_KEY/METRIC as in the JSON output)"
        )

    def check_bounds(self, bounds: list[tuple[str, float]]) -> None:
        """BelowThreshold (exit 3) with one line per bound the result falls below."""
        values = [(key, self.value(key), low) for key, low in bounds]  # unknown keys first
        lines = [
            f"{key} = {v:.6g} is below --fail-under {low:g}"
            for key, v, low in values
            if not v >= low or math.isnan(v)
        ]
        if lines:
            raise BelowThreshold("\n".join(lines))

    def to_json(self) -> dict[str, Any]:
        name, value = self.headline
        return {
            "metric": self.metric,
            "headline": {"name": name, "value": value},
            "summary": self.summary,
            "metrics": self.metrics,
            "details": self.details,
        }


class MetricStage(Stage):
    """Base of the `metric` stages: `evaluate(gt, pred, cameras=None) -> MetricResult`."""

    kind: ClassVar[str] = "metric"
    #: the metric projects boxes into a camera (needs `cameras` unless 2D boxes are given)
    needs_cameras: ClassVar[bool] = False
    #: `aydiv eval --breakdown` can break its errors down (`metrics.breakdown`)
    has_breakdown: ClassVar[bool] = False

    def labels(self) -> set[str] | None:
        """Labels predictions may carry when no preset names the classes (None: any)."""
        return None

    def evaluate(self, gt: BoxTable, pred: BoxTable, cameras=None) -> MetricResult:
        raise NotImplementedError

    def tables(self, result: MetricResult) -> list:
        """Rich renderables laying the result out for people."""
        return []
