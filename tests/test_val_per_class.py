"""Per-class figures: `metrics.per_class` on each metric's result, and the training `val`
record that carries them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from trainkit import micro_cache, micro_preset, read_jsonl

from aydiv_cli import registry
from aydiv_cli.console import Output
from aydiv_cli.contracts.metric import MetricResult
from aydiv_cli.metrics.per_class import per_class
from aydiv_cli.predictions import BoxTable
from aydiv_cli.preset import loader
from aydiv_cli.train.engine import TrainOptions, train


def _boxes(rows):
    return np.array(rows, np.float64).reshape(-1, 7)


def test_waymo_per_class_of_the_types_the_class_map_uses():
    car = [10.0, 2.0, 0.0, 4.5, 2.0, 1.6, 0.3]
    ped = [6.0, -1.0, 0.0, 0.8, 0.8, 1.8, 0.2]
    gt = BoxTable(np.array(["f", "f"], object), np.array(["car", "ped"], object),
                  _boxes([car, ped]), num_points=np.full(2, 100),
                  difficulty=np.zeros(2, np.int8))  # fmt: skip
    flipped = [*ped[:6], 0.2 - math.pi]  # a hit whose heading is backwards: APH 0
    pred = BoxTable(np.array(["f", "f"], object), np.array(["car", "ped"], object),
                    _boxes([car, flipped]), score=np.array([0.9, 0.8]))  # fmt: skip
    stage = registry.create("metric", "waymo", {"classes": {"car": "VEHICLE", "ped": "PEDESTRIAN"}})
    result = stage.evaluate(gt, pred)
    got = per_class(result)
    assert list(got) == ["VEHICLE", "PEDESTRIAN"]  # SIGN and CYCLIST are not mapped
    assert got["VEHICLE"] == {"AP_L1": 1.0, "APH_L1": 1.0, "AP_L2": 1.0, "APH_L2": 1.0}
    assert got["PEDESTRIAN"] == {"AP_L1": 1.0, "APH_L1": 0.0, "AP_L2": 1.0, "APH_L2": 0.0}
    # the summary averages the same figures
    assert result.summary["mAPH_L2"] == pytest.approx(0.5)
    mean = np.mean([got[t]["APH_L2"] for t in got])
    assert mean == pytest.approx(result.summary["mAPH_L2"])


def test_av2_and_kitti_rows_and_nan():
    av2 = MetricResult("av2", {"REGULAR_VEHICLE": {"AP": 0.5, "CDS": 0.4},
                               "BUS": {"AP": float("nan"), "CDS": 0.0},
                               "AVERAGE_METRICS": {"AP": 0.25, "CDS": 0.2}},
                       {"mCDS": 0.2}, ("mCDS", 0.2))  # fmt: skip
    assert per_class(av2) == {
        "REGULAR_VEHICLE": {"AP": 0.5, "CDS": 0.4},
        "BUS": {"AP": None, "CDS": 0.0},
    }
    kitti = MetricResult("kitti", {"Car_3d": {"moderate_R40": 0.7, "easy_R40": 0.9},
                                   "Car_bev": {"moderate_R40": 0.8},
                                   "Pedestrian_3d": {"moderate_R40": 0.3}},
                         {}, ("Car_3d/moderate_R40", 0.7))  # fmt: skip
    assert per_class(kitti) == {
        "Car": {"3d/moderate_R40": 0.7, "3d/easy_R40": 0.9, "bev/moderate_R40": 0.8},
        "Pedestrian": {"3d/moderate_R40": 0.3},
    }


@pytest.mark.usefixtures("one_torch_thread")
def test_training_val_record_holds_per_class(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    loaded = loader.load(str(preset), ["train.epochs=1", "train.val.every=1"])
    opts = TrainOptions(out=tmp_path / "run", cache_dir=cache, workers=0, json_mode=True)
    train(loaded, opts, Output(json_mode=True))
    vals = [r for r in read_jsonl(tmp_path / "run/metrics.jsonl") if r["kind"] == "val"]
    assert len(vals) == 1
    rec = vals[0]
    # the keys other code reads are unchanged
    assert {"epoch", "name", "value", "metric", "summary", "improved", "best"} <= set(rec)
    assert set(rec["summary"]) == {"mAP_L1", "mAPH_L1", "mAP_L2", "mAPH_L2"}
    per = rec["per_class"]
    assert list(per) == ["VEHICLE", "PEDESTRIAN", "CYCLIST"]
    for row in per.values():
        assert set(row) == {"AP_L1", "APH_L1", "AP_L2", "APH_L2"}
        assert all(0.0 <= v <= 1.0 for v in row.values())
        assert row["APH_L1"] <= row["AP_L1"] + 1e-9
    for level in (1, 2):
        for what in ("AP", "APH"):
            mean = np.mean([per[t][f"{what}_L{level}"] for t in per])
            assert mean == pytest.approx(rec["summary"][f"m{what}_L{level}"], abs=1e-5)
