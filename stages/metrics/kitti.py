"""`metric: kitti` — KITTI 3D / BEV AP, R40 and R11, easy / moderate / hard (METRICS.md §3).

Config: `classes` maps preset class names to KITTI classes; `neighbours` lists, per KITTI
class, the GT categories that are ignored rather than counted (a GT whose label is not a
class but whose category, or label, is listed). Detections' 2D boxes (for the difficulty
height rule) come from projecting their 3D boxes into the frame's camera (`camera`, default
the first); GT boxes use their label's 2D box, projected likewise where it is unknown.
Headline: `<main_class>_3d/moderate_R40`, the official ranking number. Values in percent.
Core: `aydiv_cli.metrics.kitti`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator

from aydiv_cli.contracts.metric import Curve, MetricResult, MetricStage
from aydiv_cli.errors import UsageError
from aydiv_cli.metrics.class_table import class_table
from aydiv_cli.metrics.kitti import (
    DIFFICULTIES,
    KITTI_CLASSES,
    KittiSettings,
    evaluate_kitti,
    project_bbox2d,
)
from aydiv_cli.registry import StageConfig

KittiClass = Literal["Car", "Pedestrian", "Cyclist"]
DEFAULT_OVERLAP = {"Car": 0.7, "Pedestrian": 0.5, "Cyclist": 0.5}


class KittiConfig(StageConfig):
    classes: dict[str, KittiClass] = Field(
        default_factory=lambda: {c: c for c in KITTI_CLASSES},
        description="preset class name -> KITTI class (Car, Pedestrian, Cyclist)",
    )
    neighbours: dict[KittiClass, list[str]] = Field(
        default_factory=lambda: {"Car": ["Van"], "Pedestrian": ["Person_sitting"]},
        description="GT categories ignored (neither FN nor FP) for a class",
    )
    min_overlap_3d: dict[KittiClass, float] = Field(default_factory=lambda: dict(DEFAULT_OVERLAP))
    min_overlap_bev: dict[KittiClass, float] = Field(default_factory=lambda: dict(DEFAULT_OVERLAP))
    main_class: KittiClass = Field("Car", description="class of the headline number")
    camera: str | None = Field(None, description="camera for 2D boxes (default: the first)")

    @field_validator("min_overlap_3d", "min_overlap_bev")
    @classmethod
    def _complete(cls, v: dict[str, float]) -> dict[str, float]:
        return {**DEFAULT_OVERLAP, **v}


class KittiMetric(MetricStage):
    name: ClassVar[str] = "kitti"
    Config: ClassVar[type[KittiConfig]] = KittiConfig
    needs_cameras: ClassVar[bool] = True

    def labels(self) -> set[str]:
        return set(self.config.classes)

    def settings(self) -> KittiSettings:
        c = self.config
        return KittiSettings(
            class_of_label=dict(c.classes),
            neighbours={k: list(v) for k, v in c.neighbours.items()},
            min_overlap_3d=dict(c.min_overlap_3d),
            min_overlap_bev=dict(c.min_overlap_bev),
        )

    @staticmethod
    def _project(table, cameras, what):
        rows = cameras.rows_for(table.frame_id, what)
        return project_bbox2d(
            table.params,
            cameras.K[rows],
            cameras.dist[rows],
            cameras.T_cam_from_ego[rows],
            cameras.width[rows],
            cameras.height[rows],
        )

    def evaluate(self, gt, pred, cameras=None) -> MetricResult:
        if pred.bbox2d is None:
            if cameras is None:
                raise UsageError(
                    "the kitti metric needs the predictions' 2D boxes: evaluate against a "
                    "cache (--preset or --run), whose camera calibration gives them, or add "
                    "bbox_left/top/right/bottom columns to the predictions"
                )
            pred = replace(pred, bbox2d=self._project(pred, cameras, "prediction"))
        if cameras is not None and len(gt):
            if gt.bbox2d is None:
                gt = replace(gt, bbox2d=self._project(gt, cameras, "ground-truth box"))
            else:
                unknown = ~np.isfinite(gt.bbox2d).all(1)
                if unknown.any():
                    bbox = gt.bbox2d.copy()
                    bbox[unknown] = self._project(gt.select(unknown), cameras, "ground-truth box")
                    gt = replace(gt, bbox2d=bbox)
        out = evaluate_kitti(gt, pred, self.settings())
        main = self.config.main_class
        head = f"{main}_3d/moderate_R40"
        m = out.metrics
        summary = {}
        for metric in ("3d", "bev"):
            vals = [m[f"{c}_{metric}"]["moderate_R40"] for c in out.classes]
            summary[f"mAP_{metric}/moderate_R40"] = float(np.mean(vals)) if vals else 0.0
        head_value = m[f"{main}_3d"]["moderate_R40"] if f"{main}_3d" in m else 0.0
        summary[head] = head_value
        curves = {
            f"kitti_{key}": Curve(
                f"KITTI {key.replace('_', ' ')} (R40 slots)",
                {lv: r for lv, (r, _) in per.items()},
                {lv: p for lv, (_, p) in per.items()},
                {lv: f"AP {m[key][f'{lv}_R40']:.2f} %" for lv in per},
            )
            for key, per in out.curves.items()
        }
        return MetricResult("kitti", m, summary, (head, head_value), {"counts": out.counts}, curves)

    def tables(self, result: MetricResult) -> list:
        """One 80-column row per class and metric; long names wrap by class."""
        columns = [f"{lv} R40" for lv in DIFFICULTIES] + [f"{lv} R11" for lv in DIFFICULTIES]
        rows = [
            (
                key,
                [f"{row[f'{lv}_R40']:.2f}" for lv in DIFFICULTIES]
                + [f"{row[lv]:.2f}" for lv in DIFFICULTIES],
            )
            for key, row in result.metrics.items()
        ]
        title = "KITTI 3D object detection, AP (%)"
        return [class_table(title, "class / metric", columns, rows)]
