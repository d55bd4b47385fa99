"""Per-class figures of a metric result, as a small JSON-ready table (training's `val` records).

waymo: `{TYPE: {AP_L1, APH_L1, AP_L2, APH_L2}}` from `OBJECT_TYPE_TYPE_<TYPE>_LEVEL_<n>`, for
the types the stage drew curves for (the types its class map uses; all scored types when a
result has no curves). av2: `{category: {AP, ATE, ASE, AOE, CDS}}` (not AVERAGE_METRICS).
kitti: `{class: {"3d/moderate_R40": ..., "bev/...": ...}}` from `<class>_<kind>` rows. Other
metrics: their `metrics` rows. NaN (nothing to score) becomes null.
"""

from __future__ import annotations

import math

from aydiv_cli.contracts.metric import MetricResult

WAYMO_KEY = "OBJECT_TYPE_TYPE_{}_LEVEL_{}"


def _finite(v) -> float | None:
    v = float(v)
    return None if math.isnan(v) else round(v, 6)


def _waymo(result: MetricResult) -> dict[str, dict[str, float | None]]:
    m = result.metrics
    scored = [k[len("OBJECT_TYPE_TYPE_") : -len("_LEVEL_1")] for k in m
              if k.startswith("OBJECT_TYPE_TYPE_") and k.endswith("_LEVEL_1")]  # fmt: skip
    drawn = [t for t in scored if f"waymo_{t}" in result.curves]
    out = {}
    for t in drawn or scored:
        row = {}
        for level in (1, 2):
            for what in ("AP", "APH"):
                row[f"{what}_L{level}"] = _finite(m[WAYMO_KEY.format(t, level)][what])
        out[t] = row
    return out


def _kitti(result: MetricResult) -> dict[str, dict[str, float | None]]:
    out: dict[str, dict[str, float | None]] = {}
    for key, row in result.metrics.items():
        cls, _, kind = key.rpartition("_")
        for level, v in row.items():
            out.setdefault(cls or key, {})[f"{kind}/{level}"] = _finite(v)
    return out


def per_class(result: MetricResult) -> dict[str, dict[str, float | None]]:
    """The result's per-class figures (see the module docstring for each metric's keys)."""
    if result.metric == "waymo":
        return _waymo(result)
    if result.metric == "kitti":
        return _kitti(result)
    return {
        name: {k: _finite(v) for k, v in row.items()}
        for name, row in result.metrics.items()
        if name != "AVERAGE_METRICS"
    }
