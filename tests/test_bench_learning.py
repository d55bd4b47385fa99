"""benchmarks/bench_learning.py: a 4-step curve with two validations on a micro synth world,
and the plot drawn again from a crafted results file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from trainkit import micro_preset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_learning as B  # noqa: E402

pytest.importorskip("matplotlib")

PER_CLASS_KEYS = {"AP_L1", "APH_L1", "AP_L2", "APH_L2"}


@pytest.mark.usefixtures("one_torch_thread")
def test_curve_of_one_variant_and_seed(tmp_path_factory, tmp_path):
    preset = micro_preset(tmp_path_factory)  # 2-frame batches, LiDAR-only model
    out = tmp_path / "res" / "learning.jsonl"
    args = B.parse_args([
        "--preset", str(preset), "--variants", "lidar", "--seeds", "3", "--steps", "4",
        "--val-every", "1", "--set", "source.config.frames.train=4",
        "--set", "dataset.name=synth-micro-lb", "--cache-dir", str(tmp_path / "cache"),
        "--runs", str(tmp_path / "runs"), "--out", str(out),
    ])  # fmt: skip
    lines, png = B.run(args)
    assert [json.loads(x) for x in out.read_text().splitlines()] == lines
    points = [r for r in lines if r["bench"] == "learning"]
    # 4 training frames, batch 2: 2 steps an epoch; train.steps=4 -> validations at 2 and 4
    assert [(p["epoch"], p["steps"]) for p in points] == [(1, 2), (2, 4)]
    assert all(p["variant"] == "lidar" and p["seed"] == 3 for p in points)
    assert 0 < points[0]["minutes"] < points[1]["minutes"]
    for p in points:
        assert list(p["per_class"]) == ["VEHICLE", "PEDESTRIAN", "CYCLIST"]
        assert all(set(row) == PER_CLASS_KEYS for row in p["per_class"].values())
        assert p["vehicle_APH_L1"] == round(p["per_class"]["VEHICLE"]["APH_L1"], 4)
        assert p["vehicle_AP_L1"] == round(p["per_class"]["VEHICLE"]["AP_L1"], 4)
        assert 0.0 <= p["mAPH_L2"] <= 1.0
    log = tmp_path / "runs" / preset.stem / "lidar-seed3" / "metrics.jsonl"
    vals = [json.loads(x) for x in log.read_text().splitlines() if '"kind": "val"' in x]
    assert [round(v["summary"]["mAPH_L2"], 4) for v in vals] == [p["mAPH_L2"] for p in points]
    (summary,) = [r for r in lines if r["bench"] == "learning-summary"]
    assert summary["variant"] == "lidar" and summary["seeds"] == [3] and summary["steps"] == [4]
    assert summary["mAPH_L2"]["mean"] == points[-1]["mAPH_L2"]
    assert summary["mAPH_L2"]["std"] == 0.0
    assert png == out.with_suffix(".png") and cv2.imread(str(png)).shape == (700, 1000, 3)

    # the same run read back as one trained elsewhere: the same points, its seed from preset.yaml
    again = tmp_path / "again" / "learning.jsonl"
    B.main(["--from-run", f"lidar={log.parent}", "--out", str(again)])
    read = [json.loads(x) for x in again.read_text().splitlines()]
    trained_here = ("run_seconds", "stopped", "threads", "world_seed")
    strip = [{k: v for k, v in p.items() if k not in trained_here} for p in points]
    assert [{k: v for k, v in p.items() if k not in trained_here} for p in read[:-1]] == strip
    assert read[-1] == summary and again.with_suffix(".png").is_file()


def _point(variant, seed, steps, minutes, maph, vehicle):
    return {"bench": "learning", "preset": "p", "variant": variant, "seed": seed,
            "steps": steps, "minutes": minutes, "mAPH_L2": maph, "vehicle_APH_L1": vehicle,
            "vehicle_AP_L1": vehicle}  # fmt: skip


def test_plot_from_crafted_jsonl(tmp_path):
    points = [
        _point("full", 0, 10, 1.0, 0.1, 0.2), _point("full", 0, 20, 2.0, 0.3, 0.4),
        _point("full", 1, 10, 1.2, 0.2, 0.1), _point("full", 1, 20, 2.2, 0.5, 0.6),
        _point("lidar", 0, 10, 0.8, 0.0, 0.0), _point("lidar", 0, 20, 1.6, 0.1, 0.2),
    ]  # fmt: skip
    xs, mean, lo, hi = B.curves(points, "full", "minutes", "mAPH_L2")
    np.testing.assert_allclose(xs, [1.1, 2.1])
    np.testing.assert_allclose(mean, [0.15, 0.4])
    np.testing.assert_allclose(lo, [0.1, 0.3])
    np.testing.assert_allclose(hi, [0.2, 0.5])
    (full, lidar) = B.summaries(points)
    assert full["mAPH_L2"] == {"mean": 0.4, "min": 0.3, "max": 0.5, "std": 0.1}
    assert lidar["vehicle_APH_L1"]["mean"] == 0.2 and lidar["seeds"] == [0]

    path = tmp_path / "learning-p.jsonl"
    path.write_text("".join(json.dumps(p) + "\n" for p in points) + json.dumps(full) + "\n")
    B.main(["--from-jsonl", str(path)])
    assert cv2.imread(str(tmp_path / "learning-p.png")).shape == (700, 1000, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["learning-p.jsonl", "learning-p.png"]


def test_from_jsonl_bad_files_name_the_line(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps(_point("full", 0, 1, 0.1, 0.0, 0.0)) + "\n{oops\n")
    with pytest.raises(SystemExit, match=r"bad.jsonl:2: not a JSON line"):
        B.main(["--from-jsonl", str(bad)])
    bad.write_text(json.dumps({"bench": "learning", "variant": "full"}) + "\n")
    with pytest.raises(SystemExit, match=r"bad.jsonl:1: learning line without 'seed'"):
        B.main(["--from-jsonl", str(bad)])
    with pytest.raises(SystemExit, match=r"no `learning` lines"):
        bad.write_text("{}\n")
        B.main(["--from-jsonl", str(bad)])
    assert not (tmp_path / "bad.png").exists()


def test_from_run_that_is_not_a_run_folder_says_so(tmp_path):
    with pytest.raises(SystemExit, match=r"--from-run .*empty: cannot read .*preset.yaml"):
        B.main(["--from-run", f"full={tmp_path / 'empty'}", "--out", str(tmp_path / "x.jsonl")])
    with pytest.raises(SystemExit, match=r"2"):  # argparse: VARIANT=DIR expected
        B.main(["--from-run", "nothing"])
    assert list(tmp_path.iterdir()) == []
