"""`metric: waymo` — Waymo Open Dataset AP / APH at LEVEL_1 and LEVEL_2 (METRICS.md §1).

Config: `classes` maps preset class names to Waymo types (labels not listed are in no
shard, like TYPE_UNKNOWN); the rest are the evaluator's defaults. Headline: `mAPH_L2`, the
LEVEL_2 APH of OBJECT_TYPE averaged over the `headline_types` the class map uses (the
leaderboard's VEHICLE, PEDESTRIAN, CYCLIST). Core: `aydiv_cli.metrics.waymo`.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from aydiv_cli.contracts.metric import Curve, MetricResult, MetricStage
from aydiv_cli.metrics.class_table import class_table
from aydiv_cli.metrics.waymo import (
    DEFAULT_IOU,
    RANGE_BANDS,
    TYPES,
    WaymoSettings,
    default_score_cutoffs,
    evaluate_waymo,
)
from aydiv_cli.registry import StageConfig

WaymoType = Literal["VEHICLE", "PEDESTRIAN", "SIGN", "CYCLIST"]


class WaymoConfig(StageConfig):
    classes: dict[str, WaymoType] = Field(
        default_factory=lambda: {t: t for t in TYPES},
        description="preset class name -> Waymo type (VEHICLE, PEDESTRIAN, SIGN, CYCLIST)",
    )
    iou_thresholds: dict[WaymoType, float] = Field(
        default_factory=lambda: dict(DEFAULT_IOU),
        description="3D IoU threshold per type (unlisted types keep the official value)",
    )
    score_cutoffs: list[float] | None = Field(
        default=None, description="score cutoffs (default 0.00, 0.01, ..., 1.00)"
    )
    desired_recall_delta: float = Field(0.05, gt=0, le=1)
    drop_gt_without_points: bool = Field(
        True, description="drop GT with num_points <= 0, as the C++ tool does"
    )
    level_2_max_points: int = Field(
        5, description="unset difficulty becomes LEVEL_2 at or below this many points"
    )
    headline_types: list[WaymoType] = Field(
        default_factory=lambda: ["VEHICLE", "PEDESTRIAN", "CYCLIST"],
        description="types averaged into the headline mAPH_L2",
    )

    @field_validator("iou_thresholds")
    @classmethod
    def _complete(cls, v: dict[str, float]) -> dict[str, float]:
        return {**DEFAULT_IOU, **v}


class WaymoMetric(MetricStage):
    name: ClassVar[str] = "waymo"
    Config: ClassVar[type[WaymoConfig]] = WaymoConfig
    has_breakdown: ClassVar[bool] = True

    def labels(self) -> set[str]:
        return set(self.config.classes)

    def settings(self) -> WaymoSettings:
        c = self.config
        cutoffs = (
            default_score_cutoffs()
            if c.score_cutoffs is None
            else np.asarray(sorted(c.score_cutoffs), np.float32)
        )
        return WaymoSettings(
            type_of_label=dict(c.classes),
            iou_thresholds=dict(c.iou_thresholds),
            score_cutoffs=cutoffs,
            recall_delta=c.desired_recall_delta,
            drop_gt_without_points=c.drop_gt_without_points,
            level_2_max_points=c.level_2_max_points,
        )

    def types(self) -> list[str]:
        """Types to show and average: the headline types the class map uses (else all)."""
        used = set(self.config.classes.values())
        picked = [t for t in self.config.headline_types if t in used]
        return picked or list(self.config.headline_types)

    def evaluate(self, gt, pred, cameras=None) -> MetricResult:
        out = evaluate_waymo(gt, pred, self.settings())
        m = out.metrics
        types = self.types()
        summary = {}
        for level in (1, 2):
            for what in ("AP", "APH"):
                vals = [m[f"OBJECT_TYPE_TYPE_{t}_LEVEL_{level}"][what] for t in types]
                summary[f"m{what}_L{level}"] = float(np.mean(vals))
        curves = {}
        for t in TYPES:
            if t not in set(self.config.classes.values()):
                continue
            rec, prec, ap = {}, {}, {}
            for level in (1, 2):
                pc = out.per_cutoff[f"OBJECT_TYPE_TYPE_{t}_LEVEL_{level}"]
                for series, key, what in (("P", "precision", "AP"), ("P_H", "precision_ha", "APH")):
                    rec[f"{series} L{level}"] = np.asarray(pc["recall"])
                    prec[f"{series} L{level}"] = np.asarray(pc[key])
                    value = m[f"OBJECT_TYPE_TYPE_{t}_LEVEL_{level}"][what]
                    ap[f"{series} L{level}"] = f"{what} {value:.3f}"
            title = f"Waymo {t}: precision / heading-weighted"
            curves[f"waymo_{t}"] = Curve(title, rec, prec, ap)
        details = {
            "score_cutoffs": out.score_cutoffs.astype(float).tolist(),
            "num_frames": out.num_frames,
            "num_gt_input": out.num_gt,
            "num_gt_after_preprocessing": out.num_gt_after_preprocessing,
            "num_gt_level_2_after_preprocessing": out.num_gt_level_2,
            "num_pred": out.num_pred,
            "per_cutoff": out.per_cutoff,
        }
        return MetricResult("waymo", m, summary, ("mAPH_L2", summary["mAPH_L2"]), details, curves)

    def tables(self, result: MetricResult) -> list:
        """Two 80-column tables, one row per type (and level): AP / APH, then by range."""
        m = result.metrics
        types = self.types()
        rows = []
        for t in types:
            v1, v2 = (m[f"OBJECT_TYPE_TYPE_{t}_LEVEL_{lv}"] for lv in (1, 2))
            rows.append((t, [f"{v[k]:.4f}" for v in (v1, v2) for k in ("AP", "APH")]))
        main = class_table(
            f"Waymo Open Dataset, 3D detection: ALL (L2) mAPH {result.summary['mAPH_L2']:.4f}",
            "type",
            ["L1 AP", "L1 APH", "L2 AP", "L2 APH"],
            rows,
        )
        per_cutoff = result.details.get("per_cutoff", {})

        def cell(key):
            pc = per_cutoff.get(key)
            if pc is not None and pc["tp"][0] + pc["fn"][0] + pc["fp"][0] == 0:
                return "-"  # neither GT nor predictions in this band
            return "{AP:.4f} / {APH:.4f}".format(**m[key])

        rows = [
            (f"{t} L{lv}", [cell(f"RANGE_TYPE_{t}_{band}_LEVEL_{lv}") for band in RANGE_BANDS])
            for t in types
            for lv in (1, 2)
        ]
        title = "By range (3D centre distance, m): AP / APH"
        return [main, class_table(title, "type, level", list(RANGE_BANDS), rows)]
