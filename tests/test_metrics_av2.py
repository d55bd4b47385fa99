"""Argoverse 2 AP / ATE / ASE / AOE / CDS: av2 0.3.6 reference cases and worked examples."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from aydiv_stages.metrics.av2 import Av2Config, Av2Metric
from conftest import REFERENCE

from aydiv_cli.metrics.av2 import Av2Settings, evaluate_av2
from aydiv_cli.predictions import BoxTable, read_predictions, read_reference_gt

AV2_CASES = sorted(p.parent.name for p in (REFERENCE / "av2").glob("*/expected.json"))
RV = "REGULAR_VEHICLE"


def table(rows, gt: bool):
    """rows: (frame, label, x, y, z, l, w, h, yaw, points-or-score)."""
    r = list(zip(*rows, strict=True)) if rows else [[]] * 10
    params = np.array(list(zip(*r[2:9], strict=True)), np.float64).reshape(-1, 7)
    extra = {"num_points": np.array(r[9])} if gt else {"score": np.array(r[9], np.float64)}
    return BoxTable(np.array(r[0], object), np.array(r[1], object), params, **extra)


def car(frame, x, y, v, z=0.0, length=4.0, yaw=0.0, label=RV):
    return (frame, label, x, y, z, length, 2.0, 1.5, yaw, v)


@pytest.mark.parametrize("case", AV2_CASES or ["absent"])
def test_reference_case(case):
    folder = REFERENCE / "av2" / case
    if not (folder / "expected.json").is_file():
        pytest.skip(f"shared reference vectors not found at {REFERENCE / 'av2'}")
    expected = json.loads((folder / "expected.json").read_text())
    pred, _ = read_predictions(folder / "pred.parquet")
    settings = Av2Settings(categories=tuple(expected["categories"]))
    out = evaluate_av2(read_reference_gt(folder / "gt.parquet"), pred, settings)
    assert set(out.metrics) == set(expected["metrics_unrounded"])
    for key, row in expected["metrics_unrounded"].items():
        for m, v in row.items():
            assert out.metrics[key][m] == pytest.approx(v, abs=1e-9), (key, m)
    assert out.rounded() == expected["metrics"]
    assert out.counts == expected["counts"]


def worked_example():
    """METRICS.md §2: one log, REGULAR_VEHICLE, two sweeps."""
    gt = table(
        [
            car("log/0", 10, 0, 50),
            car("log/0", 20, 5, 50),
            car("log/0", 200, 0, 50),  # beyond 150 m
            car("log/0", 30, 0, 0),  # no points
            car("log/1", 0, 15, 10),
            car("log/1", -40, 0, 10),
        ],
        gt=True,
    )
    dt = table(
        [
            car("log/0", 10.3, 0, 0.9, length=4.2, yaw=0.1),
            car("log/0", 21.5, 5, 0.8, yaw=math.pi / 2),
            car("log/0", 50, 50, 0.7),
            car("log/0", 10, 0.2, 0.6),  # duplicate of G1: FP
            car("log/1", 0, 18, 0.5),  # 3 m from G5
        ],
        gt=False,
    )
    return gt, dt


def test_worked_example():
    gt, dt = worked_example()
    out = evaluate_av2(gt, dt, Av2Settings(categories=(RV,)))
    row = {k: round(v, 3) for k, v in out.metrics[RV].items()}
    assert row == {"AP": 0.412, "ATE": 0.9, "ASE": 0.024, "AOE": 0.835, "CDS": 0.31}
    aps = out.ap_per_threshold[RV]
    assert aps["0.5"] == pytest.approx(25.2 / 101) and aps["1.0"] == pytest.approx(25.2 / 101)
    assert aps["2.0"] == pytest.approx(50.4 / 101) and aps["4.0"] == pytest.approx(65.6 / 101)
    assert out.counts[RV]["num_gt_evaluated"] == 4 and out.counts[RV]["num_gt"] == 6
    # ATE: mean of 0.3 and 1.5; ASE: only D1 differs in size (4.2 vs 4): 1 - 4/4.2, halved.
    assert out.metrics[RV]["ATE"] == pytest.approx(0.9)
    assert out.metrics[RV]["ASE"] == pytest.approx((1 - 4 / 4.2) / 2)
    assert out.metrics[RV]["AOE"] == pytest.approx((0.1 + math.pi / 2) / 2)

    with_ped = evaluate_av2(gt, dt, Av2Settings(categories=(RV, "PEDESTRIAN")))
    avg = {k: round(v, 3) for k, v in with_ped.metrics["AVERAGE_METRICS"].items()}
    assert avg == {"AP": 0.206, "ATE": 1.45, "ASE": 0.512, "AOE": 1.988, "CDS": 0.155}
    assert with_ped.metrics["PEDESTRIAN"] == {
        "AP": 0.0,
        "ATE": 2.0,
        "ASE": 1.0,
        "AOE": math.pi,
        "CDS": 0.0,
    }


def test_z_offset_counts_in_3d():
    gt = table([car("l/0", 10, 0, 20)], gt=True)
    dt = table([car("l/0", 10, 0, 0.9, z=0.7)], gt=False)
    out = evaluate_av2(gt, dt, Av2Settings())
    assert out.counts[RV]["num_tp"] == {"0.5": 0, "1.0": 1, "2.0": 1, "4.0": 1}
    assert out.metrics[RV]["ATE"] == pytest.approx(0.7)
    assert out.metrics[RV]["AP"] == pytest.approx(0.75)


def test_no_fallback_to_the_second_nearest_gt():
    gt = table([car("l/0", 10, 0, 20), car("l/0", 11.5, 0, 20)], gt=True)
    dt = table([car("l/0", 10.1, 0, 0.9), car("l/0", 10.4, 0, 0.8)], gt=False)
    out = evaluate_av2(gt, dt, Av2Settings())
    assert out.counts[RV]["num_tp"] == {"0.5": 1, "1.0": 1, "2.0": 1, "4.0": 1}


def test_range_cut_is_strict_and_zero_point_gt_is_dropped():
    gt = table([car("l/0", 150.0, 0, 20), car("l/0", 149.9, 0, 20), car("l/0", 20, 0, 0)], gt=True)
    dt = table(
        [car("l/0", 150.0, 0, 0.9), car("l/0", 149.9, 0, 0.8), car("l/0", 20, 0, 0.7)], gt=False
    )
    counts = evaluate_av2(gt, dt, Av2Settings()).counts[RV]
    assert counts["num_gt_evaluated"] == 1 and counts["num_dt_evaluated"] == 2
    assert counts["num_tp"]["0.5"] == 1  # the 149.9 m pair; the 20 m detection is an FP


def test_at_most_100_detections_per_sweep_and_category():
    x = np.arange(101) * 1.0
    dt = table([car("l/0", xi, 60, 1 - xi / 1000) for xi in x], gt=False)
    gt = table([car("l/0", 100.0, 60, 5)], gt=True)  # only the lowest-scoring one is on it
    out = evaluate_av2(gt, dt, Av2Settings())
    assert out.counts[RV]["num_dt_evaluated"] == 100 and out.counts[RV]["num_tp"]["0.5"] == 0
    far = table([car("l/0", 500, 0, 0.99)] + [car("l/0", xi, 60, 0.5) for xi in x[:100]], False)
    assert evaluate_av2(gt, far, Av2Settings()).counts[RV]["num_dt_evaluated"] == 100


def test_heading_wrap_and_flip_in_aoe():
    gt = table([car("l/0", 10, 0, 9, yaw=3.1), car("l/0", 30, 0, 9, yaw=0.2)], gt=True)
    dt = table(
        [car("l/0", 10, 0, 0.9, yaw=-3.1 + 2 * math.pi), car("l/0", 30, 0, 0.8, yaw=0.2 + math.pi)],
        gt=False,
    )
    out = evaluate_av2(gt, dt, Av2Settings())
    assert out.metrics[RV]["AOE"] == pytest.approx((2 * math.pi - 6.2 + math.pi) / 2)
    assert out.metrics[RV]["AP"] == pytest.approx(1.0)


def test_empty_inputs_and_categories():
    empty_gt, empty_dt = table([], gt=True), table([], gt=False)
    out = evaluate_av2(empty_gt, empty_dt, Av2Settings(categories=(RV,)))
    assert out.metrics[RV]["CDS"] == 0.0 and out.metrics["AVERAGE_METRICS"]["ATE"] == 2.0
    gt = table([car("l/0", 10, 0, 9)], gt=True)
    out = evaluate_av2(gt, empty_dt, Av2Settings())
    assert out.categories == (RV,) and out.metrics[RV]["AP"] == 0.0


def test_stage_headline_is_the_average_cds():
    gt, dt = worked_example()
    res = Av2Metric(Av2Config(categories=[RV])).evaluate(gt, dt)
    assert res.headline[0] == "mCDS"
    assert res.headline[1] == pytest.approx(res.metrics["AVERAGE_METRICS"]["CDS"])
    assert round(res.value("mAP"), 3) == 0.412 and round(res.value(f"{RV}/ATE"), 3) == 0.9
    assert res.details["metrics_rounded"][RV]["CDS"] == 0.31
    assert set(res.curves[f"av2_{RV}"].precision) == {"0.5", "1.0", "2.0", "4.0"}
