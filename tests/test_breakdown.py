"""`aydiv eval --breakdown`: constructed cases with one error type each, the mixed case
against the plain metric, the cache point counts, and the CLI (table, JSON, plots)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache
from aydiv_cli.cli import app
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.evaluate import gt_from_cache
from aydiv_cli.geometry import count_points_in_boxes
from aydiv_cli.metrics.box_points import cache_point_counts
from aydiv_cli.metrics.breakdown import ORACLES, POINT_BINS, waymo_breakdown
from aydiv_cli.metrics.breakdown_report import count_table, delta_table, render_chart
from aydiv_cli.metrics.waymo import WaymoSettings, evaluate_waymo
from aydiv_cli.predictions import BoxTable, write_predictions
from aydiv_cli.preset import loader

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_metrics import scene  # noqa: E402

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ERROR_ORACLES = [o for o in ORACLES if not o.startswith("all_")]
VEH = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_{}"


def vehicles(n_frames=3, per_frame=8, points=50):
    """Vehicle GT, 4 x 2 x 1.5 m, spread 10 m apart from 5 m to 75 m out, varied headings."""
    rng = np.random.default_rng(0)
    fid, par = [], []
    for f in range(n_frames):
        x = 5.0 + 10.0 * np.arange(per_frame)
        yaw = rng.uniform(-math.pi, math.pi, per_frame)
        par.append(np.c_[x, np.full(per_frame, 3.0 * f), np.full(per_frame, 0.75),
                         np.tile([4.0, 2.0, 1.5], (per_frame, 1)), yaw])  # fmt: skip
        fid += [f"f{f}"] * per_frame
    n = len(fid)
    return BoxTable(
        np.array(fid, object), np.full(n, "VEHICLE", object), np.concatenate(par),
        num_points=np.full(n, points), difficulty=np.zeros(n, np.int8),
    )  # fmt: skip


def preds(gt: BoxTable, params=None, score=0.9, label="VEHICLE", rows=None) -> BoxTable:
    rows = np.arange(len(gt)) if rows is None else rows
    p = gt.params[rows] if params is None else params
    return BoxTable(
        gt.frame_id[rows], np.full(len(rows), label, object), p, score=np.full(len(rows), score)
    )


def concat(*tables: BoxTable) -> BoxTable:
    def cat(name):
        values = [getattr(t, name) for t in tables]
        return None if any(v is None for v in values) else np.concatenate(values)

    return BoxTable(cat("frame_id"), cat("label"), cat("params"), score=cat("score"),
                    num_points=cat("num_points"), difficulty=cat("difficulty"),
                    category=cat("category"))  # fmt: skip


def check_only(bd, oracle: str, metric: str, parents=(), bounds=None):
    """The oracle's delta equals the baseline gap in `metric` (1 - baseline) at both levels;
    every other error oracle is 0 (its parent `heading` / `bkg` equals it too)."""
    for lv in (1, 2):
        key = VEH.format(lv)
        gap = 1.0 - bd.baseline[key][metric]
        assert gap > 0.1
        assert bd.deltas[oracle][key][metric] == pytest.approx(gap, abs=1e-6)
        for o in parents:
            assert bd.deltas[o][key][metric] == pytest.approx(gap, abs=1e-6)
        for o in ERROR_ORACLES:
            if o in (oracle, *parents):
                continue
            for m in ("AP", "APH"):
                assert bd.deltas[o][key][m] == pytest.approx(0.0, abs=1e-6), (o, m)
        for o, value in (bounds or {}).items():
            assert bd.deltas[o][key][metric] == pytest.approx(value(gap), abs=1e-6), o


def test_flipped_by_pi_is_all_flip():
    gt = vehicles()
    p = gt.params.copy()
    p[:, 6] += math.pi
    bd = waymo_breakdown(gt, preds(gt, p), WaymoSettings())
    assert bd.baseline[VEH.format(2)] == pytest.approx({"AP": 1.0, "APH": 0.0})
    check_only(bd, "flip", "APH", parents=("heading",),
               bounds={"all_fp_removed": lambda g: 0, "all_fn_fixed": lambda g: 0})  # fmt: skip
    assert all(bd.deltas["flip"][VEH.format(lv)]["AP"] == 0 for lv in (1, 2))
    assert bd.counts["VEHICLE"]["flip"] == len(gt) and bd.counts["VEHICLE"]["tp"] == len(gt)


def test_shifted_to_iou_half_is_all_loc():
    gt = vehicles()
    p = gt.params.copy()
    shift = 4.0 / 3.0  # along the heading: IoU = (4 - d) / (4 + d) = 0.5 < 0.7
    p[:, 0] += shift * np.cos(p[:, 6])
    p[:, 1] += shift * np.sin(p[:, 6])
    bd = waymo_breakdown(gt, preds(gt, p), WaymoSettings())
    assert bd.baseline[VEH.format(2)] == {"AP": 0.0, "APH": 0.0}
    for metric in ("AP", "APH"):
        check_only(bd, "loc", metric,
                   bounds={"all_fp_removed": lambda g: 0, "all_fn_fixed": lambda g: g})  # fmt: skip
    assert bd.counts["VEHICLE"]["loc"] == len(gt) and bd.counts["VEHICLE"]["missed_LEVEL_2"] == 0


def test_every_gt_twice_is_all_dupe():
    gt = vehicles()
    both = concat(preds(gt, score=0.905), preds(gt, score=0.901))  # same cutoff bucket
    bd = waymo_breakdown(gt, both, WaymoSettings())
    assert bd.baseline[VEH.format(2)]["AP"] == pytest.approx(0.5)
    for metric in ("AP", "APH"):
        check_only(bd, "dupe", metric, bounds={"all_fp_removed": lambda g: g})
    assert bd.counts["VEHICLE"]["dupe"] == len(gt)


def test_higher_scored_predictions_on_unlabelled_boxes_are_bkg_lookalike():
    gt = vehicles()
    look = vehicles(per_frame=3)
    look.params[:, 1] += 40.0  # far from every GT
    look = BoxTable(look.frame_id, np.full(len(look), None, object), look.params,
                    num_points=look.num_points, difficulty=look.difficulty,
                    category=np.full(len(look), "container", object))  # fmt: skip
    gt.category = np.full(len(gt), "car", object)
    truth = concat(gt, look)
    p = concat(preds(gt, score=0.5), preds(look, score=0.9))
    bd = waymo_breakdown(truth, p, WaymoSettings())
    assert bd.baseline[VEH.format(2)]["AP"] == pytest.approx(len(gt) / len(p))
    for metric in ("AP", "APH"):
        check_only(bd, "bkg_lookalike", metric, parents=("bkg",),
                   bounds={"all_fp_removed": lambda g: g})  # fmt: skip
    assert bd.lookalike["VEHICLE"] == {"container": len(look)}
    assert bd.counts["VEHICLE"]["bkg_lookalike"] == len(look)
    assert bd.counts["VEHICLE"]["bkg_empty"] == 0


def test_half_never_predicted_is_all_missed_with_histograms():
    gt = vehicles(n_frames=2, per_frame=8)  # x = 5, 15, ..., 75 m; y 0 or 3 m
    pts = np.array([0, 3, 10, 50, 500, 1, 7, 200] * 2)
    gt.num_points = np.where(pts == 0, 1, pts)  # the metric drops GT without points
    hit = np.arange(len(gt)) % 2 == 1
    bd = waymo_breakdown(
        gt, preds(gt, rows=np.flatnonzero(hit)), WaymoSettings(), count_points=lambda b: pts[::2]
    )
    for metric in ("AP", "APH"):
        check_only(bd, "missed", metric, bounds={"all_fn_fixed": lambda g: g})
    assert bd.counts["VEHICLE"]["missed_LEVEL_2"] == 8
    # missed: x = 5, 25, 45, 65 m in both frames (ranges 5.1 .. 65.1 m) -> bands 2, 2, 4
    assert bd.missed_by_range["VEHICLE"]["LEVEL_2"] == [4, 2, 2]
    # points 0, 10, 500, 7 per frame (from count_points, not num_points)
    assert dict(zip(POINT_BINS, bd.missed_by_points["VEHICLE"]["LEVEL_2"], strict=True)) == {
        "0": 2, "1-5": 0, "6-20": 4, "21-100": 0, ">100": 2,
    }  # fmt: skip
    # LEVEL_1 leaves out the GT the unset-difficulty rule puts at LEVEL_2 (num_points 1 <= 5)
    assert bd.counts["VEHICLE"]["missed_LEVEL_1"] == 6
    assert bd.points_source == "the cache's LiDAR points"


def test_wrong_class_is_all_cls():
    gt = vehicles()
    bd = waymo_breakdown(gt, preds(gt, label="PEDESTRIAN"), WaymoSettings())
    assert bd.baseline[VEH.format(2)] == {"AP": 0.0, "APH": 0.0}
    for metric in ("AP", "APH"):
        check_only(bd, "cls", metric, bounds={"all_fn_fixed": lambda g: g})
    assert bd.counts["PEDESTRIAN"]["cls"] == len(gt) and bd.counts["VEHICLE"]["missed_LEVEL_2"] == 0


def test_mixed_case_baseline_is_the_plain_metric_and_tables_fit():
    gt, pred = scene(6, 60, 90)
    plain = evaluate_waymo(gt, pred, WaymoSettings())
    bd = waymo_breakdown(gt, pred, WaymoSettings())
    for key, value in bd.baseline.items():
        assert value == plain.metrics[key]  # the same code: bit for bit
    c = bd.counts["VEHICLE"]
    assert min(c["tp"], c["loc"], c["dupe"], c["bkg_empty"], c["flip"]) > 0
    assert (
        c["missed_LEVEL_2"] > 0
        and sum(bd.missed_by_range["VEHICLE"]["LEVEL_2"]) == c["missed_LEVEL_2"]
    )
    for o in ("all_fp_removed", "all_fn_fixed", "missed", "loc", "dupe"):
        assert bd.deltas[o][VEH.format(2)]["AP"] > 0, o
    full = waymo_breakdown(gt, pred, WaymoSettings(), incremental=False)
    for o in ORACLES:  # rematching only the touched components: the same matching
        for key, v in bd.deltas[o].items():  # (sum_ha summed in another order: 1e-15)
            assert full.deltas[o][key] == pytest.approx(v, abs=1e-12), (o, key)
    lines = delta_table(bd) + count_table(bd)
    assert max(map(len, lines)) <= 80
    assert lines[3].split()[0] == "baseline"
    assert float(lines[3].split()[1]) == pytest.approx(
        bd.baseline[VEH.format(2)]["AP"] * 100, abs=0.05
    )
    img = render_chart(bd, "VEHICLE", "mixed")
    assert img.ndim == 3 and img.shape[1] >= 720 and (img < 250).mean() > 0.02


# -- the cache and the CLI -----------------------------------------------------------------


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """A synth-tiny val cache, noisy predictions (flips, shifts, drops, look-alike hits)."""
    root = tmp_path_factory.mktemp("breakdown")
    cache_dir = root / "cache"
    convert_split(loader.load("synth-tiny"), cache_dir, "val", Output(json_mode=True))
    cache = FrameCache(cache_dir / "synth-tiny" / "val")
    gt = gt_from_cache(cache)
    labelled = np.array([lb is not None for lb in gt.label]) & (gt.num_points > 0)
    rng = np.random.default_rng(0)
    rows = np.flatnonzero(labelled & (rng.random(len(gt)) < 0.8))
    p = gt.params[rows].copy()
    p[::4, 6] += math.pi
    p[1::4, 0] += 0.6
    look = np.flatnonzero(np.array([lb is None for lb in gt.label]))[:5]
    table = BoxTable(
        np.r_[gt.frame_id[rows], gt.frame_id[look]],
        np.r_[gt.label[rows], np.full(len(look), "VEHICLE", object)],
        np.r_[p, gt.params[look]],
        score=np.r_[rng.uniform(0.3, 1.0, len(rows)), np.full(len(look), 0.95)],
    )
    path = root / "noisy.parquet"
    write_predictions(path, table, {"preset": "synth-tiny"})
    return {"root": root, "cache": cache_dir, "split": cache, "pred": path, "gt": gt, "look": look}


def test_cache_point_counts_equal_the_points_in_each_box(synth):
    cache, gt = synth["split"], synth["gt"]
    some = gt.select(np.arange(0, len(gt), 3))
    counts = cache_point_counts(cache, some)
    frame = cache.frame(str(some.frame_id[0]))
    first = some.frame_id == some.frame_id[0]
    import torch

    direct = count_points_in_boxes(
        torch.from_numpy(frame.points[:, :3].astype(np.float64)),
        torch.from_numpy(some.params[first]),
    )
    assert counts[first].tolist() == direct.tolist()
    assert counts.sum() > 0 and (counts >= 0).all()


def invoke(*args):
    return CliRunner().invoke(app, ["eval", *map(str, args)])


def test_cli_breakdown_json_table_and_plots(synth, tmp_path):
    common = ["--pred", synth["pred"], "--preset", "synth-tiny", "--cache-dir", synth["cache"]]
    plain = invoke(*common, "--json")
    assert plain.exit_code == 0, plain.stderr
    r = invoke(*common, "--json", "--breakdown", "--plots", tmp_path / "viz")
    assert r.exit_code == 0, r.stderr
    doc, ref = json.loads(r.stdout), json.loads(plain.stdout)
    assert doc["metrics"] == ref["metrics"]
    bd = doc["breakdown"]
    assert bd["points_source"] == "the cache's LiDAR points"
    veh = bd["types"]["VEHICLE"]
    for lv in (1, 2):
        key = f"OBJECT_TYPE_TYPE_VEHICLE_LEVEL_{lv}"
        assert veh[f"LEVEL_{lv}"]["baseline"] == ref["metrics"][key]
        assert set(veh[f"LEVEL_{lv}"]["delta"]) == set(ORACLES)
    assert veh["counts"]["flip"] > 0 and veh["LEVEL_2"]["delta"]["flip"]["APH"] > 0
    assert veh["counts"]["missed_LEVEL_2"] == sum(veh["LEVEL_2"]["missed_by_points"].values())
    cats = set(veh["bkg_lookalike_categories"])
    assert cats and cats <= {str(c) for c in synth["gt"].category[synth["look"]]}
    lines = r.stderr.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Waymo error"))
    end = next(i for i, ln in enumerate(lines) if ln.startswith("waymo: mAPH_L2"))
    table = lines[start:end]
    assert any(ln.startswith("  flip") for ln in table) and "bkg_lookalike on: VEHICLE" in r.stderr
    assert max(len(ln) for ln in table) <= 80
    for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST"):
        img = cv2.imread(str(tmp_path / "viz" / f"breakdown_{t}.png"))
        assert img is not None and img.shape[0] == 540


def test_cli_breakdown_with_gt_file_and_other_metrics(synth, tmp_path):
    gt = synth["gt"]
    keep = np.array([lb is not None for lb in gt.label])
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = dict(
        zip(("x", "y", "z", "length", "width", "height", "yaw"), gt.params[keep].T, strict=True)
    )
    pq.write_table(
        pa.table({"frame_id": gt.frame_id[keep].astype(str), "label": gt.label[keep].astype(str),
                  **cols, "num_points": gt.num_points[keep]}),
        tmp_path / "gt.parquet",
    )  # fmt: skip
    r = invoke("--pred", synth["pred"], "--gt", tmp_path / "gt.parquet", "--metric", "waymo",
               "--breakdown", "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    bd = json.loads(r.stdout)["breakdown"]
    assert bd["points_source"] == "num_points of the ground truth"
    assert bd["types"]["VEHICLE"]["counts"]["bkg_lookalike"] == 0  # no unlabelled boxes here
    r = invoke("--pred", synth["pred"], "--gt", tmp_path / "gt.parquet", "--metric", "av2",
               "--breakdown")  # fmt: skip
    assert r.exit_code == 2 and "--breakdown" in r.stderr and "Traceback" not in r.stderr


def test_cli_breakdown_of_a_run_goes_into_its_metrics_json(synth, tmp_path):
    from aydiv_cli.predictions import read_predictions
    from aydiv_cli.rundir import RunDir

    run = RunDir(tmp_path / "runs" / "tiny")
    run.write_preset(loader.load("synth-tiny"))
    write_predictions(run.predictions("val"), read_predictions(synth["pred"])[0])
    r = invoke("--run", run.path, "--cache-dir", synth["cache"], "--breakdown",
               "--plots", tmp_path / "viz")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    saved = json.loads(run.metrics_file("val").read_text())
    assert saved["breakdown"]["types"]["VEHICLE"]["counts"]["flip"] > 0
    assert "wrote 3 breakdown charts" in r.stderr and "Waymo error breakdown" in r.stdout
    assert sorted(p.name for p in (tmp_path / "viz").glob("breakdown_*.png")) == [
        "breakdown_CYCLIST.png", "breakdown_PEDESTRIAN.png", "breakdown_VEHICLE.png",
    ]  # fmt: skip
