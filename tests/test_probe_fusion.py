"""benchmarks/probe_fusion.py: a live camera path reads as varying, a constant one as ~0."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from trainkit import one_thread

from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import probe_fusion as P  # noqa: E402


@pytest.fixture(scope="module")
def model_and_batches():
    with one_thread():
        loaded = loader.load("synth-tiny", ["model.fusion.config.similarity=relu_features"])
        frames = list(loaded.preset.source.create("source").frames("val", "00000", limit=2))
        torch.manual_seed(0)
        det = build_detector(loaded)
        yield det, [collate([SampleBuilder.for_preset(loaded)(f) for f in frames])]


def test_a_fresh_model_varies_and_a_constant_camera_path_reads_zero(model_and_batches):
    det, batches = model_and_batches
    with one_thread():
        fresh = P.probe_model(det, batches)
        assert fresh["sffa_visible_voxels"] > 100 and fresh["sffa_dead_share"] == 0.0
        assert fresh["image_variation"] > 0.5 and fresh["sffa_variation"] > 0.1
        assert fresh["sffa_cosine_to_mean"] < 0.99
        with torch.no_grad():
            det.fusion.v.weight.zero_()  # attended = (sum_j a_j) b_v: one direction for all
            det.image_backbone.merge.norm.weight.zero_()  # the map is the LN's bias everywhere
        flat = P.probe_model(det, batches)
    assert flat["image_variation"] == 0.0
    assert flat["sffa_variation"] < 1e-3 and flat["sffa_cosine_to_mean"] == 1.0


def test_variation_of_rows():
    assert P.variation(torch.ones(5, 3)) == 0.0
    assert P.variation(torch.ones(1, 3)) is None
    x = torch.tensor([[1.0, -1.0], [-1.0, 1.0]])
    assert P.variation(x) == pytest.approx(2**0.5)  # std (ddof 1) sqrt(2) over RMS 1


def test_a_folder_that_is_not_a_run_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        P.main([str(tmp_path)])
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert err.startswith("probe_fusion: error:") and "not an aydiv run directory" in err


def test_step_zero_gradient_at_the_image_map():
    with one_thread():
        loaded = loader.load("synth-tiny")
        frames = list(loaded.preset.source.create("source").frames("train", "00000", limit=2))
        batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames])
        torch.manual_seed(0)
        g = P.gradient_at_image(build_detector(loaded), batch)
        assert 0 < g["image_map_grad_rms"] < g["image_params_grad_rms"] < 1e3
        lidar = ["model.image_backbone.name=none", "model.fusion.name=none",
                 "model.roi_fusion.name=none"]  # fmt: skip
        det = build_detector(loader.load("synth-tiny", lidar))
        assert P.gradient_at_image(det, batch) == {
            "image_map_grad_rms": None,
            "image_params_grad_rms": None,
        }


def test_the_cache_defaults_to_the_one_the_run_trained_on(tmp_path, capsys):
    import json

    import yaml

    run, cache = tmp_path / "run", tmp_path / "elsewhere-cache"
    run.mkdir()
    cache.mkdir()  # recorded and present, but without the split
    (run / "preset.yaml").write_text(yaml.safe_dump(loader.load("synth-tiny").resolved))
    (run / "run.json").write_text(json.dumps({"cache_dir": str(cache)}))
    with pytest.raises(SystemExit) as e:
        P.main([str(run)])
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert f"not in the cache {cache} " in err  # not aydiv-data/cache of the working directory
    cache.rmdir()  # a recorded cache that is gone is named, not replaced by the default
    with pytest.raises(SystemExit):
        P.main([str(run)])
    assert f"the run's cache directory {cache} no longer exists" in capsys.readouterr().err
