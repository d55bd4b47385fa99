"""`aydiv eval`: score predictions with the official Waymo, Argoverse 2 or KITTI metric.

Three ways to give the inputs:

- `--run runs/NAME`: the run's preset, its `predictions/<split>.parquet` and the ground
  truth of the preset's cache; writes `metrics.json` (other splits: `metrics-<split>.json`)
  into the run directory.
- `--pred FILE --preset P`: ground truth from P's cache split (generated first for
  synthetic presets).
- `--pred FILE --gt FILE`: ground truth in the reference format (see README); `--metric`
  is required unless `--preset` names one.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError
from rich.text import Text

from aydiv_cli import evaluate as M
from aydiv_cli import registry
from aydiv_cli.atomic import write_json
from aydiv_cli.cli.common import DEFAULT_CACHE_DIR, JsonOpt, RunCacheDirOpt, SetOpt, command
from aydiv_cli.cli.run_cache import run_cache_dir
from aydiv_cli.console import Output
from aydiv_cli.contracts.metric import MetricStage
from aydiv_cli.convert import ensure_split
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir

EXAMPLE = (
    "Example: aydiv eval --pred preds.parquet --preset synth-tiny --plots viz "
    "--fail-under mAPH_L2=0.5 --json; aydiv eval --run runs/NAME --breakdown --plots viz"
)


def parse_bounds(items: list[str] | None) -> list[tuple[str, float]]:
    bounds = []
    for text in items or []:
        key, sep, value = text.rpartition("=")
        try:
            bound = float(value)
        except ValueError:
            bound = math.nan
        if not sep or not key or math.isnan(bound):
            raise UsageError(
                f"--fail-under {text!r}: expected KEY=NUMBER, e.g. mAPH_L2=0.5 or "
                "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2/APH=0.6"
            )
        bounds.append((key, bound))
    return bounds


def _stage_from_raw(metric: str, categories: list[str] | None, overrides) -> MetricStage:
    """A metric stage without a preset: `--set eval.metric.config.X=...` still applies."""
    raw: dict[str, Any] = {"eval": {"metric": {"name": metric}}}
    if categories:
        raw["eval"]["metric"]["config"] = {"categories": categories}
    for text in overrides:
        if not text.startswith("eval.metric."):
            raise UsageError(f"--set {text}: without --preset only eval.metric.* can be set")
        loader.apply_override(raw, text)
    spec = raw["eval"]["metric"]
    try:
        return registry.create("metric", str(spec.get("name")), spec.get("config") or {})
    except ValidationError as e:
        lines = [
            f"--metric {metric}: eval.metric.config.{'.'.join(map(str, err['loc']))}: {err['msg']}"
            for err in e.errors()
        ]
        raise UsageError("\n".join(lines)) from None


def _preset_overrides(metric: str | None, categories: list[str] | None, current: str):
    """`--metric` / `--categories` as overrides that go before the user's `--set`s."""
    extra = []
    if metric is not None:
        extra.append(f"eval.metric.name={metric}")
    if categories:
        if (metric or current) != "av2":
            raise UsageError("--categories applies to the av2 metric only")
        extra.append("eval.metric.config.categories=[" + ", ".join(categories) + "]")
    return extra


@command
def eval_(
    run: Annotated[
        Path | None,
        typer.Option("--run", metavar="DIR", help="run directory: its preset and predictions"),
    ] = None,
    pred: Annotated[
        Path | None,
        typer.Option("--pred", metavar="FILE", help="predictions Parquet file"),
    ] = None,
    gt: Annotated[
        Path | None,
        typer.Option("--gt", metavar="FILE", help="ground truth Parquet in the reference format"),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset", "-p", metavar="NAME|FILE", help="preset whose cache holds the ground truth"
        ),
    ] = None,
    overrides: SetOpt = None,
    cache_dir: RunCacheDirOpt = None,
    split: Annotated[
        str | None,
        typer.Option("--split", metavar="SPLIT", help="split or role (default: eval.split)"),
    ] = None,
    metric: Annotated[
        str | None,
        typer.Option("--metric", metavar="waymo|av2|kitti", help="default: the preset's"),
    ] = None,
    categories: Annotated[
        list[str] | None,
        typer.Option(
            "--categories",
            metavar="A,B,...",
            help="av2: categories to evaluate (comma-separated, repeatable: the union)",
        ),
    ] = None,
    json_mode: JsonOpt = False,
    plots: Annotated[
        Path | None,
        typer.Option(
            "--plots",
            metavar="DIR",
            help="write a PR-curve PNG per class here (with --breakdown also its bar charts)",
        ),
    ] = None,
    breakdown: Annotated[
        bool,
        typer.Option(
            "--breakdown",
            help="waymo: TIDE-style error breakdown (oracle AP/APH gains per error type, "
            "error counts, misses by range and LiDAR points)",
        ),
    ] = False,
    fail_under: Annotated[
        list[str] | None,
        typer.Option(
            "--fail-under",
            metavar="KEY=VALUE",
            help="exit 3 if KEY (a summary name such as mAPH_L2, or OFFICIAL_KEY/METRIC) is "
            "below VALUE (repeatable)",
        ),
    ] = None,
    out_file: Annotated[
        Path | None,
        typer.Option("--out", metavar="FILE", help="also write the metrics JSON here"),
    ] = None,
) -> None:
    """Evaluate predictions with the official Waymo, Argoverse 2 or KITTI metric.

    Inputs: --run DIR (its preset, predictions/<split>.parquet and cache), --pred FILE
    --preset P (ground truth from P's cache), or --pred FILE --gt FILE --metric M (the
    reference format of the README). Exits 3 when a --fail-under bound is not met.
    """
    out = Output(json_mode)
    bounds = parse_bounds(fail_under)
    overrides = list(overrides or [])
    cats = [c.strip() for item in categories or [] for c in item.split(",") if c.strip()]
    cats = list(dict.fromkeys(cats)) or None  # every repeat counts, in order, once each
    metrics_path: Path | None = None
    loaded = None
    if run is not None:
        if preset is not None or gt is not None:
            raise UsageError("--run brings its own preset and ground truth: drop --preset/--gt")
        rundir = RunDir.open(run)
        cache_dir = run_cache_dir(rundir, cache_dir, out)
        current = loader.load_run(rundir).preset.eval.metric.name
        loaded = loader.load_run(rundir, _preset_overrides(metric, cats, current) + overrides)
        split = split or loaded.preset.eval.split
        pred = pred or rundir.predictions(split)
        metrics_path = rundir.metrics_file(split)
    elif pred is None:
        raise UsageError("give --pred FILE with --preset P or --gt FILE, or --run DIR")
    elif preset is not None:
        current = (loader.load_raw(preset).get("eval") or {}).get("metric") or {}
        extra = _preset_overrides(metric, cats, current.get("name", "waymo"))
        loaded = loader.load(preset, extra + overrides)
        split = split or loaded.preset.eval.split
    elif gt is None:
        raise UsageError("--pred needs --preset P (ground truth from its cache) or --gt FILE")
    elif metric is None:
        raise UsageError("--gt needs --metric waymo|av2|kitti (or a --preset that names one)")

    cache_dir = cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR
    stage = (
        M.metric_stage(loaded) if loaded is not None else _stage_from_raw(metric, cats, overrides)
    )
    if breakdown and not stage.has_breakdown:
        raise UsageError(f"--breakdown: only the waymo metric has a breakdown (not {stage.name})")

    def open_cache(cache_split: str):  # the ground truth's cache split (synthetic: generated)
        return ensure_split(loaded, cache_dir, cache_split, out, preset)

    # imported here, not at the top: `aydiv --help` and every other command import this
    # module, and the breakdown imports torch (the Waymo matcher), the plots cv2
    from aydiv_cli.metrics.breakdown import breakdown_of
    from aydiv_cli.metrics.breakdown_report import count_table, delta_table, write_charts
    from aydiv_cli.metrics.plots import write_plots

    inputs = M.load_inputs(loaded, stage, pred, open_cache, gt, split)
    result, doc, n_pred = M.score_inputs(loaded, stage, inputs)
    errors = breakdown_of(stage, inputs) if breakdown else None
    if errors is not None:
        doc["breakdown"] = errors.to_json()
    for key, _ in bounds:  # an unknown --fail-under key is a usage error, before any output
        result.value(key)
    gt_source = doc["inputs"]["ground_truth"]
    for path in (metrics_path, out_file):
        if path is not None:
            write_json(path, doc)
    for table in stage.tables(result):
        out.show(table)
    name, value = result.headline
    if errors is not None:
        out.show(Text("\n".join(delta_table(errors) + [""] + count_table(errors))))
    out.info(f"{result.metric}: {name} = {value:.4f}  ({n_pred} predictions)")
    out.info(f"ground truth: {gt_source}")  # a line of its own: paths are long
    if plots is not None:
        written = write_plots(result.curves, plots)
        out.info(f"wrote {len(written)} PR curves to {plots}")
        if errors is not None:
            title = run.resolve().name if run is not None else pred.name
            charts = write_charts(errors, plots, title)
            out.info(f"wrote {len(charts)} breakdown charts to {plots}")
    for path in (metrics_path, out_file):
        if path is not None:
            out.info(f"wrote {path}")
    out.result(doc)
    result.check_bounds(bounds)
