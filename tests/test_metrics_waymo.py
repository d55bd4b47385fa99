"""Waymo AP / APH: the official evaluator's reference cases and hand-computed small cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from aydiv_stages.metrics.waymo import WaymoConfig, WaymoMetric
from conftest import REFERENCE
from scipy.optimize import linear_sum_assignment

from aydiv_cli.geometry import iou3d
from aydiv_cli.metrics.waymo import (
    TYPES,
    WaymoSettings,
    breakdown_names,
    evaluate_waymo,
    heading_accuracy,
    mean_average_precision,
)
from aydiv_cli.predictions import BoxTable, read_predictions, read_reference_gt

WAYMO_CASES = sorted(p.parent.name for p in (REFERENCE / "waymo").glob("*/expected.json"))
CAR = (4.5, 2.0, 1.6)
PED = (0.8, 0.8, 1.8)


def boxes(rows, size=CAR):
    """(x, y, heading) or (x, y, z, heading) rows -> (N, 7) boxes of one size."""
    out = []
    for r in rows:
        x, y, z, h = (r[0], r[1], 0.0, r[2]) if len(r) == 3 else r
        out.append([x, y, z, *size, h])
    return np.array(out, dtype=np.float64).reshape(-1, 7)


def gt_table(frames, labels, params, num_points=None, difficulty=None):
    n = len(frames)
    return BoxTable(
        np.array(frames, object),
        np.array(labels, object),
        params,
        num_points=np.full(n, 100) if num_points is None else num_points,
        difficulty=np.zeros(n, np.int8) if difficulty is None else difficulty,
    )


def pred_table(frames, labels, params, scores):
    return BoxTable(np.array(frames, object), np.array(labels, object), params, score=scores)


def run(gt, pred, **kw):
    return evaluate_waymo(gt, pred, WaymoSettings(**kw))


# -- reference cases -------------------------------------------------------------------


@pytest.mark.parametrize("case", WAYMO_CASES or ["absent"])
def test_reference_case(case):
    folder = REFERENCE / "waymo" / case
    if not (folder / "expected.json").is_file():
        pytest.skip(f"shared reference vectors not found at {REFERENCE / 'waymo'}")
    expected = json.loads((folder / "expected.json").read_text())
    pred, _ = read_predictions(folder / "pred.parquet")
    out = evaluate_waymo(read_reference_gt(folder / "gt.parquet"), pred, WaymoSettings())
    assert list(out.metrics) == list(expected["metrics"]) == breakdown_names()
    errors = [
        abs(out.metrics[k][m] - v[m]) for k, v in expected["metrics"].items() for m in ("AP", "APH")
    ]
    assert len(errors) == 64 and max(errors) < 1e-6
    for name, exp in expected["per_cutoff"].items():
        got = out.per_cutoff[name]
        for f in ("tp", "fp", "fn"):
            assert got[f] == exp[f], (name, f)
        for f in ("precision", "recall", "precision_ha"):
            np.testing.assert_allclose(got[f], exp[f], atol=1e-6, err_msg=f"{name} {f}")
    np.testing.assert_array_equal(out.score_cutoffs, np.float32(expected["score_cutoffs"]))
    assert out.num_gt == expected["num_gt_input"]
    assert out.num_gt_after_preprocessing == expected["num_gt_after_preprocessing"]
    assert out.num_gt_level_2 == expected["num_gt_level_2_after_preprocessing"]
    assert out.num_pred == expected["num_pred"] and out.num_frames == expected["num_frames"]


def test_fake_case_differs_from_the_stale_published_numbers_where_documented():
    folder = REFERENCE / "waymo" / "fake"
    if not (folder / "expected.json").is_file():
        pytest.skip(f"shared reference vectors not found at {folder}")
    golden = json.loads((folder / "expected.json").read_text())["published_golden"]["metrics"]
    pred, _ = read_predictions(folder / "pred.parquet")
    out = evaluate_waymo(read_reference_gt(folder / "gt.parquet"), pred, WaymoSettings())
    differ = {
        k
        for k, v in golden.items()
        if max(abs(out.metrics[k][m] - v[m]) for m in ("AP", "APH")) > 2e-6
    }
    assert differ == {
        "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1",
        "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2",
        "RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_1",
        "RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2",
    }


# -- AP interpolation and heading accuracy ---------------------------------------------


def test_ap_interpolation_vectors_of_the_official_unit_tests():
    assert mean_average_precision([0.1], [0.2]) == pytest.approx(0.02, abs=1e-12)
    assert mean_average_precision([0.1, 0.05], [0.2, 1.0]) == pytest.approx(0.06125, abs=1e-12)
    assert mean_average_precision([], []) == 0.0
    assert mean_average_precision([1.0, 1.0], [0.0, 1.0]) == pytest.approx(1.0)


def test_heading_accuracy_wraps_and_folds():
    h = np.array([3.1, 3.1, 0.3, 0.3, 0.3, -math.pi])
    p = np.array(
        [-3.1, 3.1 + 2 * math.pi, 0.3 + math.pi, 0.3 + 3 * math.pi, 0.3 - 4 * math.pi, math.pi]
    )
    ha = heading_accuracy(p, h)
    np.testing.assert_allclose(ha, [1 - (2 * math.pi - 6.2) / math.pi, 1, 0, 0, 1, 1], atol=1e-12)


# -- small scenes ----------------------------------------------------------------------


def test_all_hit_and_all_miss():
    gt = gt_table(["f"] * 3, ["VEHICLE"] * 3, boxes([(10, 0, 0), (20, 5, 1), (5, -8, 2)]))
    hit = pred_table(["f"] * 3, ["VEHICLE"] * 3, gt.params.copy(), np.array([0.9, 0.8, 0.7]))
    out = run(gt, hit)
    for name in ("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1", "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"):
        assert out.metrics[name] == {"AP": pytest.approx(1.0), "APH": pytest.approx(1.0)}
        pc = out.per_cutoff[name]
        assert (pc["tp"][0], pc["fp"][0], pc["fn"][0]) == (3, 0, 0)
        assert (pc["tp"][75], pc["fp"][75], pc["fn"][75]) == (2, 0, 1)  # 0.7 < 0.75
    assert out.metrics["OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"] == {"AP": 0.0, "APH": 0.0}
    miss = pred_table(["f"] * 2, ["VEHICLE"] * 2, boxes([(60, 60, 0), (-40, 0, 0)]), [0.9, 0.5])
    out = run(gt, miss)
    pc = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    assert (pc["tp"][0], pc["fp"][0], pc["fn"][0]) == (0, 2, 3)
    assert out.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"] == {"AP": 0.0, "APH": 0.0}


def test_empty_inputs_and_empty_frames():
    out = run(BoxTable.empty(predictions=False), BoxTable.empty())
    assert len(out.metrics) == 32 and all(
        v == {"AP": 0.0, "APH": 0.0} for v in out.metrics.values()
    )
    gt = gt_table(["a", "b"], ["VEHICLE"] * 2, boxes([(10, 0, 0), (10, 0, 0)]))
    # frame a has no predictions (its GT is missed), frame c has no GT (an FP)
    pred = pred_table(["b", "c"], ["VEHICLE"] * 2, boxes([(10, 0, 0), (10, 0, 0)]), [0.9, 0.8])
    out = run(gt, pred)
    pc = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    assert (pc["tp"][0], pc["fp"][0], pc["fn"][0]) == (1, 1, 1)
    assert (pc["tp"][85], pc["fp"][85], pc["fn"][85]) == (1, 0, 1)
    assert out.num_frames == 3
    # P = 1 at R = 0.5 for cutoffs in (0.8, 0.9], P = 0.5 below: AP = 0.5 by the trapezoid rule
    assert out.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["AP"] == pytest.approx(0.5)


def test_duplicates_and_ties_favour_the_earlier_prediction():
    gt = gt_table(["f"], ["VEHICLE"], boxes([(10, 0, 0.3)]))
    # Both are exact copies (IoU 1): the first (flipped, HA 0) wins wherever both are present.
    pred = pred_table(
        ["f", "f"], ["VEHICLE"] * 2, boxes([(10, 0, 0.3 + math.pi), (10, 0, 0.3)]), [0.5, 0.9]
    )
    out = run(gt, pred)
    pc = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    assert pc["tp"][:51] == [1] * 51 and pc["fp"][:51] == [1] * 51
    assert pc["precision_ha"][50] == 0.0 and pc["precision_ha"][51] == 1.0  # only the 0.9 one
    assert pc["tp"][91] == 0 and pc["precision"][91] == 1.0  # recall 0 -> precision 1
    assert out.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["AP"] == pytest.approx(1.0)
    assert out.metrics["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["APH"] == pytest.approx(1.0)


def test_flipped_box_is_a_tp_with_zero_heading_accuracy():
    gt = gt_table(["f"], ["PEDESTRIAN"], boxes([(5, 1, 0.2)], PED))
    pred = pred_table(["f"], ["PEDESTRIAN"], boxes([(5, 1, 0.2 - math.pi)], PED), [0.6])
    out = run(gt, pred)
    assert out.metrics["OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_1"] == {
        "AP": pytest.approx(1.0),
        "APH": 0.0,
    }


def test_heading_wrap_around_gives_small_heading_error():
    sq = (2.0, 2.0, 1.5)  # a square footprint: a 0.083 rad turn keeps IoU > 0.9
    gt = gt_table(["f"], ["CYCLIST"], boxes([(8, 3, 3.1)], sq))
    pred = pred_table(["f"], ["CYCLIST"], boxes([(8, 3, -3.1 + 4 * math.pi)], sq), [0.7])
    out = run(gt, pred)
    ha = 1 - (2 * math.pi - 6.2) / math.pi
    assert out.metrics["OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2"]["AP"] == pytest.approx(1.0)
    assert out.metrics["OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2"]["APH"] == pytest.approx(ha, abs=1e-9)


def test_range_band_boundaries_and_straddling_pairs():
    gt_par = boxes([(30.0, 0, 0, 0), (50.0, 0, 0, 0), (0, -29.999, 0, 0), (0, 29.9, 0, 0)])
    gt = gt_table(["f"] * 4, ["VEHICLE"] * 4, gt_par)
    pred_par = gt_par.copy()
    pred_par[3, 1] = 30.1  # straddles 30 m: an FN in [0, 30), an FP in [30, 50)
    pred = pred_table(["f"] * 4, ["VEHICLE"] * 4, pred_par, [0.9] * 4)
    out = run(gt, pred)

    def first(name):
        pc = out.per_cutoff[name]
        return pc["tp"][0], pc["fp"][0], pc["fn"][0]

    assert first("OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2") == (4, 0, 0)  # IoU 0.82 > 0.7
    assert first("RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_2") == (1, 0, 1)  # 29.999 m hit; 29.9 m FN
    assert first("RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2") == (1, 1, 0)  # exactly 30.0; the FP
    assert first("RANGE_TYPE_VEHICLE_[50, +inf)_LEVEL_2") == (1, 0, 0)  # exactly 50.0


def test_range_uses_3d_distance():
    # (29, 0, 8): BEV range 29 m, 3D range 30.08 m -> [30, 50)
    gt = gt_table(["f"], ["VEHICLE"], boxes([(29.0, 0, 8.0, 0)]))
    out = run(gt, pred_table(["f"], ["VEHICLE"], gt.params.copy(), [0.9]))
    assert out.per_cutoff["RANGE_TYPE_VEHICLE_[30, 50)_LEVEL_2"]["tp"][0] == 1
    assert out.per_cutoff["RANGE_TYPE_VEHICLE_[0, 30)_LEVEL_2"]["fn"][0] == 0


def test_levels_and_gt_preprocessing():
    par = boxes([(10, 0, 0), (20, 0, 0), (30, 10, 0), (40, 10, 0), (5, -10, 0)])
    # points: 3 (unset -> LEVEL_2), 50 (unset -> LEVEL_1), 0 (dropped), 2 (preset LEVEL_1),
    # 80 (preset LEVEL_2)
    gt = gt_table(
        ["f"] * 5,
        ["VEHICLE"] * 5,
        par,
        num_points=np.array([3, 50, 0, 2, 80]),
        difficulty=np.array([0, 0, 0, 1, 2], np.int8),
    )
    # predictions on the 3-point GT, on the dropped GT (an FP) and on the preset-L1 GT
    pred = pred_table(["f"] * 3, ["VEHICLE"] * 3, par[[0, 2, 3]], [0.9, 0.9, 0.9])
    out = run(gt, pred)
    assert out.num_gt_after_preprocessing == 4 and out.num_gt_level_2 == 2
    l1 = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"]
    l2 = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    # LEVEL_1: the TP on the LEVEL_2 GT still counts; the unmatched LEVEL_2 GT is no FN
    assert (l1["tp"][0], l1["fp"][0], l1["fn"][0]) == (2, 1, 1)
    assert (l2["tp"][0], l2["fp"][0], l2["fn"][0]) == (2, 1, 2)
    kept = run(gt, pred, drop_gt_without_points=False)
    assert kept.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]["tp"][0] == 3


def test_tiny_boxes_never_match():
    gt = gt_table(["f", "f"], ["SIGN"] * 2, boxes([(5, 5, 0), (9, 9, 0)], (0.01, 0.5, 0.5)))
    small = boxes([(9, 9, 0)], (0.011, 0.5, 0.5))
    gt.params[1] = small[0]
    pred = pred_table(["f", "f"], ["SIGN"] * 2, gt.params.copy(), [0.9, 0.9])
    pc = run(gt, pred).per_cutoff["OBJECT_TYPE_TYPE_SIGN_LEVEL_2"]
    assert (pc["tp"][0], pc["fp"][0], pc["fn"][0]) == (1, 1, 1)  # 0.01 m: IoU 0; 0.011 m: 1


def test_hungarian_beats_score_greedy_in_a_crowd():
    # GT at x = 0 and 0.4; P1 (0.9) at 0.19 overlaps both (IoU 0.616 / 0.584), P2 (0.6) = GT1.
    gt = gt_table(["f", "f"], ["PEDESTRIAN"] * 2, boxes([(0, 0, 0), (0.4, 0, 0)], PED))
    pred = pred_table(
        ["f", "f"], ["PEDESTRIAN"] * 2, boxes([(0.19, 0, 0), (0, 0, 0)], PED), [0.9, 0.6]
    )
    pc = run(gt, pred).per_cutoff["OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"]
    assert pc["tp"][60] == 2 and pc["fp"][60] == 0  # max IoU sum: P1-GT2, P2-GT1
    assert pc["tp"][61] == 1 and pc["tp"][90] == 1 and pc["tp"][91] == 0


def test_labels_outside_the_class_map_are_in_no_shard():
    gt = gt_table(["f", "f"], ["VEHICLE", None], boxes([(10, 0, 0), (20, 0, 0)]))
    pred = pred_table(["f", "f"], ["VEHICLE", "TRUCK"], gt.params.copy(), [0.9, 0.9])
    out = run(gt, pred)
    pc = out.per_cutoff["OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"]
    assert (pc["tp"][0], pc["fp"][0], pc["fn"][0]) == (1, 0, 0)
    assert out.num_gt_after_preprocessing == 1


def test_components_match_a_direct_per_cutoff_hungarian():
    """Random crowded scenes: the decomposition equals solving every (frame, cutoff) fully."""
    rng = np.random.default_rng(7)
    frames, labels, par, pframes, plabels, ppar, scores = [], [], [], [], [], [], []
    for f in range(4):
        n, m = 8, 12  # a queue of pedestrians 0.22 m apart: neighbours overlap at IoU > 0.5
        xy = np.c_[np.arange(n) * 0.22 + 10 * f, rng.normal(0, 0.03, n)]
        size = np.array(PED) * rng.uniform(0.95, 1.05, (n, 3))
        g = np.c_[xy, rng.normal(0, 0.02, n), size, rng.normal(0, 0.05, n)]
        frames += [f"f{f}"] * n
        labels += ["PEDESTRIAN"] * n
        par.append(g)
        src = rng.integers(0, n, m)
        q = g[src] + np.c_[rng.normal(0, 0.06, (m, 3)), np.zeros((m, 3)), rng.normal(0, 1, m)]
        pframes += [f"f{f}"] * m
        plabels += ["PEDESTRIAN"] * m
        ppar.append(q)
        scores.append(rng.uniform(0, 1, m))
    gt = gt_table(frames, labels, np.concatenate(par))
    pred = pred_table(pframes, plabels, np.concatenate(ppar), np.concatenate(scores))
    out = run(gt, pred)
    cut = WaymoSettings().score_cutoffs
    exp_tp, exp_ha = np.zeros(len(cut)), np.zeros(len(cut))
    for f in sorted(set(frames)):
        gi = np.flatnonzero(gt.frame_id == f)
        pi = np.flatnonzero(pred.frame_id == f)
        iou = iou3d(pred.params[pi], gt.params[gi]).double().numpy().astype(np.float32)
        w = np.where(iou >= np.float32(0.5), np.floor(iou.astype(np.float64) * 1e6 + 0.5), 0)
        ha = heading_accuracy(pred.params[pi, 6][:, None], gt.params[gi, 6][None])
        for k, c in enumerate(cut):
            rows = np.flatnonzero(pred.score[pi].astype(np.float32) >= c)
            if not len(rows):
                continue
            r, cidx = linear_sum_assignment(w[rows], maximize=True)
            ok = w[rows[r], cidx] > 0
            exp_tp[k] += ok.sum()
            exp_ha[k] += ha[rows[r[ok]], cidx[ok]].sum()
    pc = out.per_cutoff["OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2"]
    assert exp_tp[0] > 20  # the scenes are crowded enough to need the solver
    np.testing.assert_array_equal(pc["tp"], exp_tp)
    tp = np.asarray(pc["tp"], float)
    got_ha = np.asarray(pc["precision_ha"]) * (tp + np.asarray(pc["fp"]))
    got_ha = np.where(tp > 0, got_ha, 0.0)
    np.testing.assert_allclose(got_ha, exp_ha, atol=1e-9)


# -- the stage ---------------------------------------------------------------------------


def test_stage_headline_over_the_mapped_leaderboard_types():
    gt = gt_table(
        ["f", "f"], ["car", "person"], np.r_[boxes([(10, 0, 0)]), boxes([(5, 5, 0)], PED)]
    )
    pred = pred_table(["f", "f"], ["car", "person"], gt.params.copy(), [0.9, 0.9])
    pred.params[1, 6] += math.pi  # the pedestrian is flipped: APH 0
    stage = WaymoMetric(WaymoConfig(classes={"car": "VEHICLE", "person": "PEDESTRIAN"}))
    res = stage.evaluate(gt, pred)
    assert res.headline == ("mAPH_L2", pytest.approx(0.5))  # (1 + 0) / 2, no CYCLIST in the map
    assert res.summary["mAP_L2"] == pytest.approx(1.0)
    assert res.value("OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2/APH") == 0.0
    assert set(res.curves) == {"waymo_VEHICLE", "waymo_PEDESTRIAN"}
    assert stage.labels() == {"car", "person"}
    assert TYPES == ("VEHICLE", "PEDESTRIAN", "SIGN", "CYCLIST")
    assert WaymoConfig(iou_thresholds={"VEHICLE": 0.5}).iou_thresholds["PEDESTRIAN"] == 0.5
