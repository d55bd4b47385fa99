"""`metric: av2` — Argoverse 2 AP / ATE / ASE / AOE / CDS (METRICS.md §2).

Config: the `DetectionCfg` defaults; `categories` (None: the sorted union of the labels in
GT and predictions) are the rows, and `AVERAGE_METRICS` is their plain mean, so list all
evaluated categories for official numbers. Headline: `mCDS` = AVERAGE_METRICS CDS, the
leaderboard's ranking metric. Values are unrounded (av2 rounds its table to 3 decimals).
Core: `aydiv_cli.metrics.av2`.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from aydiv_cli.contracts.metric import Curve, MetricResult, MetricStage
from aydiv_cli.metrics.av2 import METRIC_NAMES, Av2Settings, evaluate_av2
from aydiv_cli.metrics.class_table import class_table
from aydiv_cli.registry import StageConfig


class Av2Config(StageConfig):
    categories: list[str] | None = Field(
        default=None,
        description="evaluated categories, averaged into AVERAGE_METRICS (default: present)",
    )
    affinity_thresholds_m: list[float] = Field(default_factory=lambda: [0.5, 1.0, 2.0, 4.0])
    tp_threshold_m: float = Field(2.0, description="threshold of the TP errors ATE/ASE/AOE")
    num_recall_samples: int = Field(101, ge=2)
    max_range_m: float = Field(150.0, gt=0)
    max_num_dts_per_category: int = Field(100, ge=1)
    extra_ranges_m: list[float] = Field(
        default_factory=list,
        description="also report the summary at these maximum ranges (keys `mCDS@200m`, ...)",
    )


class Av2Metric(MetricStage):
    name: ClassVar[str] = "av2"
    Config: ClassVar[type[Av2Config]] = Av2Config

    def settings(self, max_range_m: float | None = None) -> Av2Settings:
        c = self.config
        return Av2Settings(
            categories=None if c.categories is None else tuple(c.categories),
            affinity_thresholds_m=tuple(c.affinity_thresholds_m),
            tp_threshold_m=c.tp_threshold_m,
            num_recall_samples=c.num_recall_samples,
            max_range_m=c.max_range_m if max_range_m is None else max_range_m,
            max_num_dts_per_category=c.max_num_dts_per_category,
        )

    def evaluate(self, gt, pred, cameras=None) -> MetricResult:
        out = evaluate_av2(gt, pred, self.settings())
        avg = out.metrics["AVERAGE_METRICS"]
        summary = {
            "mCDS": avg["CDS"],
            "mAP": avg["AP"],
            "mATE": avg["ATE"],
            "mASE": avg["ASE"],
            "mAOE": avg["AOE"],
        }
        at_range = {}
        for r in self.config.extra_ranges_m:  # the same numbers at other maximum ranges
            avg_r = evaluate_av2(gt, pred, self.settings(r)).metrics["AVERAGE_METRICS"]
            at_range[f"{r:g}m"] = avg_r
            summary.update({f"m{m}@{r:g}m": avg_r[m] for m in ("CDS", "AP", "ATE", "ASE", "AOE")})
        curves = {
            f"av2_{c}": Curve(
                f"AV2 {c}: precision envelope per distance threshold (m)",
                {t: r for t, (r, _) in per_t.items()},
                {t: p for t, (_, p) in per_t.items()},
                {t: f"AP {out.ap_per_threshold[c][t]:.3f}" for t in per_t},
            )
            for c, per_t in out.curves.items()
        }
        details = {
            "categories": list(out.categories),
            "counts": out.counts,
            "ap_per_threshold": out.ap_per_threshold,
            "metrics_rounded": out.rounded(),
        }
        if at_range:
            details["average_metrics_at_range"] = at_range
        return MetricResult("av2", out.metrics, summary, ("mCDS", avg["CDS"]), details, curves)

    def tables(self, result: MetricResult) -> list:
        """One 80-column row per category (GT: boxes evaluated); long names wrap by class."""
        counts = result.details.get("counts", {})
        rows = []
        for key, row in result.metrics.items():
            c = counts.get(key)
            n = f"{c['num_gt_evaluated']}" if c else ""
            rows.append((key, [*(f"{row[m]:.3f}" for m in METRIC_NAMES), n]))
        title = "Argoverse 2, 3D detection (GT: ground-truth boxes evaluated)"
        table = class_table(
            title, "category", [*METRIC_NAMES, "GT"], rows, bold=frozenset({"AVERAGE_METRICS"})
        )
        return [table]
