"""benchmarks/probe_sampler.py: look-alike exposure per sampler and the head's separation."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from trainkit import one_thread

from aydiv_cli.model.batch import SampleBuilder
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import probe_sampler as P  # noqa: E402


def test_auc_is_the_mann_whitney_share_with_ties_half():
    assert P.auc(torch.tensor([0.9, 0.8]), torch.tensor([0.1, 0.2])) == 1.0
    assert P.auc(torch.tensor([0.1]), torch.tensor([0.9])) == 0.0
    assert P.auc(torch.tensor([0.5, 0.9]), torch.tensor([0.5, 0.1])) == pytest.approx(0.875)
    assert P.auc(torch.tensor([]), torch.tensor([0.5])) is None


def test_a_fresh_model_on_frames_with_lookalikes():
    with one_thread():
        loaded = loader.load("synth-tiny", ["source.config.world.distractors.container=4.0"])
        frames = list(loaded.preset.source.create("source").frames("train", "00000", limit=2))
        batches = P.batches_of(frames, SampleBuilder.for_preset(loaded))
        (batch, looks) = batches[0]
        assert sum(len(la) for la in looks) > 0  # the world placed look-alikes
        torch.manual_seed(0)
        rec = P.probe(build_detector(loaded), batches)
    assert rec["frames"] == 2 and rec["rois_per_frame"] == 64
    per = rec["per_sampler"]
    # the same number of easy draws either way; by score at least as many on look-alikes
    assert per["uniform"]["sampled_easy"] == per["score"]["sampled_easy"] > 0
    assert per["score"]["sampled_on_lookalike"] >= per["uniform"]["sampled_on_lookalike"]
    heads = rec["heads"]
    assert heads["auc"] is None or 0.0 <= heads["auc"] <= 1.0


def test_a_folder_that_is_not_a_run_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        P.main([str(tmp_path)])
    assert e.value.code != 0
    err = capsys.readouterr().err
    assert err.startswith("probe_sampler: error:") and "not an aydiv run directory" in err
