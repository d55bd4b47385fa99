"""`aydiv doctor` (versions, the spconv/CUDA match, broken stages) and `run.json`."""

from __future__ import annotations

import json
import os
import sys

import pytest
import torch
from conftest import run_aydiv
from trainkit import micro_cache, micro_preset

from aydiv_cli import environment, registry


def doctor(*args):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    return CliRunner().invoke(app, ["doctor", *map(str, args)])


def test_doctor_json_names_torch_spconv_and_the_stages(tmp_path):
    r = doctor("--json", "--cache-dir", tmp_path / "cache")
    assert r.exit_code == 0, r.stderr
    env = json.loads(r.stdout)
    assert env["torch"]["version"] == torch.__version__
    assert env["torch"]["cuda_build"] == torch.version.cuda
    assert env["spconv"]["name"].startswith("spconv") and env["spconv"]["version"]
    assert env["spconv"]["matches_torch"] is True and env["spconv"]["imports"] is True
    assert env["cuda"]["available"] == torch.cuda.is_available()
    assert len(env["cuda"]["gpus"]) == torch.cuda.device_count()
    assert env["stages"]["registered"] >= 20 and env["stages"]["broken"] == []
    assert env["cache"]["path"] == str(tmp_path / "cache") and env["cache"]["free_gib"] > 0
    assert env["cpu"]["cores"] == os.cpu_count() and env["problems"] == []
    human = doctor("--cache-dir", tmp_path / "cache")
    assert human.exit_code == 0 and f"spconv {env['spconv']['version']}" in human.stdout


@pytest.fixture
def broken_plugin(tmp_path):
    """A distribution registering image_backbone.broken, whose module raises on import."""
    (tmp_path / "aydiv_broken_plugin.py").write_text("raise ImportError('libfoo.so missing')\n")
    info = tmp_path / "aydiv_broken_plugin-1.0.dist-info"
    info.mkdir()
    meta = "Metadata-Version: 2.1\nName: aydiv-broken-plugin\nVersion: 1.0\n"
    (info / "METADATA").write_text(meta)
    (info / "entry_points.txt").write_text(
        "[aydiv.stages]\nimage_backbone.broken = aydiv_broken_plugin:Broken\n"
    )
    sys.path.insert(0, str(tmp_path))
    registry.refresh()
    yield tmp_path
    sys.path.remove(str(tmp_path))
    registry.refresh()


def test_doctor_exits_1_naming_a_stage_whose_import_raises(broken_plugin):
    r = doctor("--json")
    assert r.exit_code == 1
    doc = json.loads(r.stdout)  # the report is still complete
    broken = [(b["kind"], b["name"]) for b in doc["stages"]["broken"]]
    assert broken == [("image_backbone", "broken")]
    assert "libfoo.so missing" in doc["problems"][0]
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("aydiv: error:")]
    assert len(err) == 1 and "image_backbone.broken" in err[0] and "aydiv-broken-plugin" in err[0]
    assert "Traceback" not in r.stderr
    human = doctor()
    assert human.exit_code == 1 and "1 failing to import" in human.stdout


@pytest.mark.parametrize(
    "torch_cuda, expected",
    [(None, "spconv"), ("12.6", "spconv-cu126"), ("12.8", "spconv-cu126"),
     ("12.1", "spconv-cu121"), ("12.3", "spconv-cu121")],
)  # fmt: skip
def test_recommended_spconv_follows_the_torch_cuda_version(torch_cuda, expected):
    assert environment.recommended_spconv(torch_cuda) == expected


def test_no_spconv_build_for_cuda_13_is_said_plainly():
    assert environment.recommended_spconv("13.0").startswith("none for CUDA 13.0")


def test_spconv_cuda_major_must_match_torch(monkeypatch):
    class Dist:
        def __init__(self, name):
            self.metadata, self.version = {"Name": name}, "2.3.8"

    monkeypatch.setattr(environment.md, "distributions", lambda: [Dist("spconv-cu126")])
    info, problems = environment._spconv("12.8", cuda_usable=True)
    assert info["cuda"] == "12.6" and info["matches_torch"] and not problems[:-1]
    info, problems = environment._spconv("13.0", cuda_usable=True)
    assert not info["matches_torch"]
    assert (
        "spconv/torch CUDA mismatch: spconv is built for CUDA 12.6, torch for CUDA 13.0"
        in (problems[0])
    )
    monkeypatch.setattr(environment.md, "distributions", lambda: [Dist("spconv")])
    info, problems = environment._spconv("12.6", cuda_usable=True)
    assert not info["matches_torch"] and "CPU build of spconv" in problems[0]
    assert "install spconv-cu126" in problems[0]
    monkeypatch.setattr(
        environment.md, "distributions", lambda: [Dist("spconv"), Dist("spconv-cu126")]
    )
    _, problems = environment._spconv(None, cuda_usable=False)
    assert "several spconv distributions" in problems[0]


def test_a_new_run_directory_records_versions_and_the_command_line(tmp_path_factory, tmp_path):
    """`aydiv train --set train.amp=true --device cpu`: bfloat16 autocast, and run.json."""
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    run = tmp_path / "run"
    args = ["train", "--preset", preset, "--cache-dir", cache, "--out", run, "--workers", "0",
            "--max-steps", "2", "--set", "train.val.every=0", "--set", "train.amp=true",
            "--device", "cpu"]  # fmt: skip
    r = run_aydiv(*args, env_extra={"OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads((run / "run.json").read_text())
    assert rec["argv"][1:] == [str(a) for a in args]
    assert rec["command"].endswith("--set train.amp=true --device cpu")
    assert rec["cwd"] == os.getcwd()
    env = rec["environment"]
    assert env["torch"]["version"] == torch.__version__ and env["aydiv"]
    assert env["spconv"]["version"] and env["python"]["version"]
    assert env["stages"]["registered"] >= 20 and env["stages"]["imports_checked"] is False
    logs = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    start = next(x for x in logs if x.get("event") == "start")
    assert start["precision"] == "bfloat16"  # train.amp on a CPU: bfloat16 autocast
    steps = [x for x in logs if x["kind"] == "step"]
    assert len(steps) == 2 and all(0 < s["loss"]["total"] < 100 for s in steps)


def test_a_resume_appends_its_command_to_run_json(tmp_path):
    first = environment.write_run_record(tmp_path, ["aydiv", "train", "--out", "r"])
    environment.write_run_record(tmp_path, ["aydiv", "train", "--out", "r", "--resume"])
    rec = json.loads(first.read_text())
    assert rec["command"] == "aydiv train --out r" and rec["environment"]["aydiv"]
    assert [x["command"] for x in rec["resumed"]] == ["aydiv train --out r --resume"]
    assert rec["resumed"][0]["torch"] == torch.__version__
