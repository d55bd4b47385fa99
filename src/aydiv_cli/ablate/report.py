"""The ablation's outputs: ablation.md / .csv / .json and a bar chart, from the runs' metrics.

Numbers come from each run's own metrics.json (what `aydiv eval --run` writes), never from
anywhere else. Per row and column: mean over seeds, the sample standard deviation (ddof 1;
0 for one seed) as the spread, and min / max. The drop of a row is its value minus the
reference row's at the same seed (paired), then averaged the same way; ablation.md shows the
drop of the mean column. Columns per metric: Waymo APH LEVEL_2 per headline type (VEH / PED
/ CYC) and their mean (mAPH_L2); KITTI 3D AP R40 moderate per class and its mean; Argoverse 2
CDS per category and mCDS; any other metric its headline only.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aydiv_cli.atomic import write_json, write_text

SHORT = {"VEHICLE": "VEH", "PEDESTRIAN": "PED", "CYCLIST": "CYC"}
FILES = ("ablation.md", "ablation.csv", "ablation.json", "ablation.png")


@dataclass(frozen=True)
class Column:
    label: str  # short header (VEH)
    key: str  # a summary name (mAPH_L2) or OFFICIAL_KEY/METRIC


@dataclass(frozen=True)
class Columns:
    metric: str
    what: str  # e.g. "APH LEVEL_2"
    parts: list[Column]
    mean: Column
    scale: float  # ablation.md and the chart show value * scale

    @property
    def all(self) -> list[Column]:
        return [*self.parts, self.mean]


def columns_for(loaded, doc: dict | None = None) -> Columns:
    """The columns of the preset's metric (`doc`: any metrics.json of the study, which names
    the categories of metrics whose keys depend on the data)."""
    from aydiv_cli import evaluate as M

    stage = M.metric_stage(loaded)
    name = loaded.preset.eval.metric.name
    if name == "waymo":
        parts = [
            Column(SHORT.get(t, t), f"OBJECT_TYPE_TYPE_{t}_LEVEL_2/APH") for t in stage.types()
        ]
        return Columns(name, "APH LEVEL_2", parts, Column("mean", "mAPH_L2"), 100.0)
    keys = list((doc or {}).get("metrics", {}))
    if name == "kitti":
        parts = [Column(k[: -len("_3d")], f"{k}/moderate_R40") for k in keys if k.endswith("_3d")]
        return Columns(name, "3D AP R40 moderate", parts, Column("mean", "mAP_3d/moderate_R40"), 1)
    if name == "av2":
        parts = [Column(k, f"{k}/CDS") for k in keys if k != "AVERAGE_METRICS"]
        return Columns(name, "CDS", parts, Column("mean", "mCDS"), 100.0)
    head = (doc or {}).get("headline", {}).get("name", "headline")
    return Columns(name, head, [], Column(head, head), 1.0)


def value_of(doc: dict, key: str) -> float:
    if key in doc.get("summary", {}):
        return float(doc["summary"][key])
    head, _, tail = key.rpartition("/")
    try:
        return float(doc["metrics"][head][tail])
    except (KeyError, TypeError, ValueError):
        return math.nan


def finite(obj: Any) -> Any:
    """NaN / inf -> None, so the JSON is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite(v) for v in obj]
    return obj


def stats(values: list[float]) -> dict[str, Any]:
    v = np.asarray([x for x in values if math.isfinite(x)], np.float64)
    if v.size == 0:
        return {"n": 0, "mean": None, "std": None, "min": None, "max": None}
    return {
        "n": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
        "min": float(v.min()),
        "max": float(v.max()),
    }


def build_document(plan, results: dict, columns: Columns, extra: dict) -> dict[str, Any]:
    """ablation.json: the study, every run (overrides, hash, directory, official numbers)
    and every row's mean / spread / drop."""

    def values(res) -> dict[str, float] | None:
        return {c.key: value_of(res.doc, c.key) for c in columns.all} if res.doc else None

    ref_values = {r.seed: values(results[id(r)]) for r in plan.runs_of(plan.reference)}
    rows = []
    for row in plan.matrix.rows:
        runs = []
        for spec in plan.runs_of(row):
            res = results[id(spec)]
            vals, ref = values(res), ref_values.get(spec.seed)
            drop = (
                {c.key: vals[c.key] - ref[c.key] for c in columns.all}
                if vals is not None and ref is not None
                else None
            )
            runs.append(
                {
                    "seed": spec.seed,
                    "status": res.status,
                    "run_dir": str(spec.run_dir),
                    "shared_with": spec.shared_with.row if spec.shared_with else None,
                    "preset_hash": spec.hash,
                    "overrides": spec.overrides,
                    "values": vals,
                    "drop": drop,
                    "headline": res.doc.get("headline") if res.doc else None,
                    "summary": res.doc.get("summary") if res.doc else None,
                    "metrics": res.doc.get("metrics") if res.doc else None,
                    "train": res.train,
                    "seconds": res.seconds,
                    "error": res.error,
                }
            )
        done = [r for r in runs if r["values"] is not None]
        agg = {c.key: stats([r["values"][c.key] for r in done]) for c in columns.all}
        drops = [r["drop"] for r in done if r["drop"] is not None]
        rows.append(
            {
                "name": row,
                "overrides": plan.matrix.rows[row],
                "components": plan.runs_of(row)[0].components if plan.runs_of(row) else None,
                "selected": row in plan.selected,
                "runs": runs,
                "aggregate": agg,
                "drop": {c.key: stats([d[c.key] for d in drops]) for c in columns.all},
            }
        )
    complete = all(results[id(r)].doc is not None for r in plan.runs)
    return {
        "matrix": {
            "file": str(plan.matrix_path),
            "description": plan.matrix.description,
            "reference": plan.reference,
            "keep_shared_config": plan.matrix.keep_shared_config,
        },
        "preset": plan.preset_ref,
        "global_overrides": plan.global_overrides,
        "seeds": plan.seeds,
        "spread": "sample standard deviation over seeds (ddof=1; 0 for one seed), with min/max",
        "drop": f"row minus {plan.reference} at the same seed, then mean/spread over seeds",
        "metric": {
            "name": columns.metric,
            "what": columns.what,
            "columns": [{"label": c.label, "key": c.key} for c in columns.all],
        },
        "complete": complete,
        "rows": rows,
        **extra,
    }


def _fmt(s: dict, scale: float, signed: bool = False) -> str:
    if not s or s["n"] == 0:
        return "-"
    mean = s["mean"] * scale
    text = f"{mean:+.2f}" if signed else f"{mean:.2f}"
    if s["n"] > 1:
        text += f" ± {s['std'] * scale:.2f}"
    return text


def _status_cell(row: dict) -> str:
    states = {r["status"] for r in row["runs"]}
    return next(iter(states)) if len(states) == 1 else "/".join(sorted(states))


def markdown(doc: dict, columns: Columns, tables: list[tuple[str, list[str], str]]) -> str:
    """ablation.md: one table per matrix table (rows not in any table go to a last one)."""
    scale = "%" if columns.scale == 100 else ""
    n = doc["seeds"]
    seeds_txt = "one seed" if n == 1 else f"mean ± sample std over {n} seeds"
    lines = [
        f"# Ablation: {Path(doc['matrix']['file']).stem} on preset {doc['preset']}",
        "",
    ]
    if doc["matrix"]["description"]:
        lines += [doc["matrix"]["description"], ""]
    lines += [
        f"{columns.metric} {columns.what}{' (' + scale + ')' if scale else ''}, {seeds_txt}. "
        f"Δ mean: change of the mean against `{doc['matrix']['reference']}` at the same seed.",
    ]
    if doc["global_overrides"]:
        lines.append("Every row: " + ", ".join(f"`{t}`" for t in doc["global_overrides"]) + ".")
    if not doc["complete"]:
        lines.append("**Incomplete**: rows without numbers have not finished (see status).")
    by_name = {r["name"]: r for r in doc["rows"]}
    header = ["row", "image", "depth", "fusion", "RoI fusion"]
    header += [c.label for c in columns.all] + ["Δ mean", "status"]
    for title, names, note in tables:
        lines += ["", f"## {title}", ""]
        if note:
            lines += [note, ""]
        lines.append("| " + " | ".join(header) + " |")
        lines.append(
            "|" + "|".join(["---"] * 5 + ["---:"] * (len(columns.all) + 1) + ["---"]) + "|"
        )
        for name in names:
            row = by_name[name]
            comp = row["components"] or {}
            cells = [f"`{name}`"] + [
                comp.get(k, "?") for k in ("image_backbone", "depth", "fusion", "roi_fusion")
            ]
            cells += [_fmt(row["aggregate"][c.key], columns.scale) for c in columns.all]
            is_ref = name == doc["matrix"]["reference"]
            cells.append(
                "ref." if is_ref else _fmt(row["drop"][columns.mean.key], columns.scale, True)
            )
            cells.append(_status_cell(row))
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Runs", ""]
    for row in doc["rows"]:
        for r in row["runs"]:
            shared = f" (same preset as `{r['shared_with']}`)" if r["shared_with"] else ""
            lines.append(
                f"- `{row['name']}` seed {r['seed']}: {r['status']}, `{r['run_dir']}`, "
                f"preset {r['preset_hash']}{shared}"
            )
    return "\n".join(lines) + "\n"


def csv_text(doc: dict, columns: Columns) -> str:
    """ablation.csv: one line per (row, seed) with the raw metric values and drops."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    keys = [c.key for c in columns.all]
    w.writerow(
        ["row", "seed", "status", *keys, *(f"drop {k}" for k in keys), "run_dir", "preset_hash"]
    )
    for row in doc["rows"]:
        for r in row["runs"]:
            vals = [r["values"][k] if r["values"] else "" for k in keys]
            drops = [r["drop"][k] if r["drop"] else "" for k in keys]
            w.writerow(
                [row["name"], r["seed"], r["status"], *vals, *drops, r["run_dir"], r["preset_hash"]]
            )
    return buf.getvalue()


def chart(doc: dict, columns: Columns) -> np.ndarray:
    from aydiv_cli.metrics.plots import render_bars

    rows = doc["rows"]
    vals = np.array(
        [
            [
                (r["aggregate"][c.key]["mean"] or math.nan)
                if r["aggregate"][c.key]["n"]
                else math.nan
                for c in columns.all
            ]
            for r in rows
        ]  # fmt: skip
    )
    errs = np.array(
        [[r["aggregate"][c.key]["std"] or 0.0 for c in columns.all] for r in rows], np.float64
    )
    n = doc["seeds"]
    spread = f" (mean +/- std over {n} seeds)" if n > 1 else ""
    title = f"{columns.metric} {columns.what} per row{spread}"
    names = [r["name"] for r in rows]
    ref = doc["matrix"]["reference"]
    return render_bars(
        title,
        names,
        [c.label for c in columns.all],
        vals * columns.scale,
        errs * columns.scale if n > 1 else None,
        "%" if columns.scale == 100 else "",
        marked=names.index(ref) if ref in names else None,
    )


def write_all(out: Path, doc: dict, columns: Columns, tables) -> dict[str, Any]:
    """The four files, each written atomically; returns the document as ablation.json holds
    it (strict JSON: NaN as null)."""
    from aydiv_cli.png import write_png

    paths = {name: out / name for name in FILES}
    doc["files"] = {k: str(v) for k, v in paths.items()}
    write_text(paths["ablation.md"], markdown(doc, columns, tables))
    write_text(paths["ablation.csv"], csv_text(doc, columns))
    write_png(paths["ablation.png"], chart(doc, columns))
    clean = finite(json.loads(json.dumps(doc, default=str)))
    write_json(paths["ablation.json"], clean)
    return clean
