"""benchmarks/bench_step_growth.py: windows of per-part CPU time on a micro synth run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from trainkit import micro_cache, micro_preset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_step_growth as G  # noqa: E402


@pytest.mark.usefixtures("one_torch_thread")
def test_windows_and_growth_of_a_micro_run(tmp_path_factory, capsys):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    argv = ["--preset", str(preset), "--variant", "lidar", "--steps", "6", "--every", "2",
            "--workers", "0", "--cache-dir", str(cache)]  # fmt: skip
    import aydiv_cli.model.detector as D
    import aydiv_cli.train.engine as E

    before = (E.build_detector, D.voxelize, D.encode_cameras)
    assert G.main(argv) == 0
    assert (E.build_detector, D.voxelize, D.encode_cameras) == before  # nothing left patched
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    windows = [r for r in lines if r["kind"] == "window"]
    assert [w["step"] for w in windows] == [0, 2, 4]  # the hook runs before steps 0..5
    timed = windows[1:]
    for w in timed:
        parts = w["parts_cpu_s_per_step"]
        assert {"backbone3d", "voxelize", "rpn_head", "rest"} <= set(parts)
        assert "image_backbone" not in parts  # LiDAR-only: no camera part ran
        assert all(v >= 0 for k, v in parts.items() if k != "rest")
        assert abs(sum(parts.values()) - w["cpu_s_per_step"]) < 2e-3
        assert w["tensors"] > 0 and w["tensor_mb"] > 0 and w["rss_mb"] > 0
    (growth,) = [r for r in lines if r["kind"] == "growth"]
    assert growth["steps"] == [[2, 2], [4, 4]] and growth["windows"] == 1
    assert growth["last_over_first"]["backbone3d"] > 0
    assert "train.val.every=0" in growth["sets"]
