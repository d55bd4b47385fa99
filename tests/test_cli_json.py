"""One --json contract in every command (stdout: one JSON document; stderr: the human output
of the same command without --json), progress lines off a terminal, and a run that
remembers its cache directory."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from trainkit import micro_cache, micro_preset
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.plain_progress import PERIOD_ENV

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FAST = {PERIOD_ENV: "0.000001"}  # a progress line at every step


def invoke(*args, env=None):
    r = CliRunner().invoke(app, [str(a) for a in args], env=env)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r


def ok_json(r) -> dict:
    assert r.exit_code == 0, r.stderr[-3000:]
    return json.loads(r.stdout)  # the whole of stdout is one document


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A one-step run of synth-micro (stderr of its --json call kept), and its cache."""
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    run = tmp_path_factory.mktemp("json") / "run"
    r = invoke("train", "--preset", preset, "--cache-dir", cache, "--out", run, "--max-steps",
               "1", "--loader-workers", "0", "--threads", "1", "--json", env=FAST)  # fmt: skip
    return {"preset": preset, "cache": cache, "run": run, "train": r}


def test_train_json_and_its_human_output_on_stderr(trained):
    r = trained["train"]
    doc = ok_json(r)
    assert doc["global_step"] == 1 and doc["stopped"] == "max_steps"
    assert "aydiv train: synth-micro" in r.stderr  # the table, as without --json
    assert "epoch 1/2: 2/8 frames (25%)" in r.stderr  # a progress line (not a terminal)
    assert "continue with: aydiv train --preset" in " ".join(r.stderr.split())


def test_infer_eval_ensemble_json_with_human_output(trained, tmp_path):
    run = trained["run"]
    r = invoke("infer", "--run", run, "--loader-workers", "0", "--json", env=FAST)
    doc = ok_json(r)
    assert doc["frames"] == 4 and doc["split"] == "val"
    assert "aydiv infer: synth-micro val" in r.stderr
    assert "infer val: 4/4 frames (100%)" in r.stderr and "done" in r.stderr
    r = invoke("eval", "--run", run, "--json")
    doc = ok_json(r)
    assert doc["headline"]["name"] == "mAPH_L2" and "ALL (L2) mAPH" in r.stderr
    pred = run / "predictions" / "val.parquet"
    r = invoke("ensemble", "--pred", pred, "--pred", pred, "--out", tmp_path / "e.parquet",
               "--json")  # fmt: skip
    doc = ok_json(r)
    assert [i["file"] for i in doc["inputs"]] == [str(pred)] * 2
    assert "aydiv ensemble" in r.stderr
    human = invoke("ensemble", "--pred", pred, "--pred", pred, "--out", tmp_path / "f.parquet")
    assert human.exit_code == 0 and "aydiv ensemble" in human.stdout


def test_convert_and_depth_json_with_human_output(trained, tmp_path):
    cache = tmp_path / "cache"
    r = invoke("convert", "--preset", trained["preset"], "--split", "val", "--cache-dir",
               cache, "--json", env=FAST)  # fmt: skip
    doc = ok_json(r)
    assert [(s["split"], s["frames"]) for s in doc["splits"]] == [("val", 4)]
    assert "aydiv convert: synth-micro" in r.stderr and "convert val: " in r.stderr
    r = invoke("convert", "--preset", trained["preset"], "--cache-dir", cache, "--status",
               "--json")  # fmt: skip
    doc = ok_json(r)
    assert {s["split"]: s["frames"] for s in doc["splits"]}["val"] == 4
    assert "aydiv convert --status" in r.stderr
    r = invoke("depth", "--preset", trained["preset"], "--split", "val", "--cache-dir", cache,
               "--json", env=FAST)  # fmt: skip
    doc = ok_json(r)
    assert doc["method"] == "ip_basic" and doc["splits"][0]["frames"] == 4
    assert "aydiv depth: synth-micro (ip_basic)" in r.stderr and "depth val (ip_basic): " in (
        r.stderr
    )
    r = invoke("depth", "eval", "--preset", trained["preset"], "--split", "val",
               "--cache-dir", cache, "--json")  # fmt: skip
    doc = ok_json(r)
    assert doc["overall"]["pixels"] > 0 and "aydiv depth eval: synth-micro val" in r.stderr
    small = ["depth.train.batch_size=1", "depth.train.crop=[32,64]",
             "depth.train.network.channels=[4,8]", "depth.train.steps=1"]  # fmt: skip
    small = [a for s in small for a in ("--set", s)]
    r = invoke("depth", "train", "--preset", trained["preset"], "--out", tmp_path / "depth-run",
               "--cache-dir", trained["cache"], "--device", "cpu", *small, "--json")  # fmt: skip
    doc = ok_json(r)
    assert doc["step"] == 1 and doc["complete"]
    assert "aydiv depth train: synth-micro" in r.stderr and "to score it:" in r.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["presets", "list"],
        ["stages", "list", "--kind", "metric"],
        ["ablate", "--preset", "synth-tiny", "--only", "full", "--dry-run"],
    ],
)
def test_json_stderr_is_the_human_output(args):
    human = invoke(*args)
    assert human.exit_code == 0, human.stderr
    r = invoke(*args, "--json")
    ok_json(r)
    assert r.stderr == human.stdout + human.stderr


def test_doctor_json_with_human_output(tmp_path):
    r = invoke("doctor", "--cache-dir", tmp_path, "--json")
    assert r.exit_code in (0, 1)  # 1: something a run needs is broken here
    doc = json.loads(r.stdout)
    assert doc["cache"]["path"] == str(tmp_path) and "aydiv doctor" in r.stderr


def test_progress_seconds_option_and_bad_value(trained, monkeypatch):
    monkeypatch.setenv(PERIOD_ENV, "30")  # restored after: the option writes the variable
    r = invoke("--progress-seconds", "0", "infer", "--run", trained["run"],
               "--loader-workers", "0", "--out", trained["run"] / "p0.parquet")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    assert "infer val:" not in r.stderr  # 0: no progress lines
    r = invoke("infer", "--run", trained["run"], "--loader-workers", "0",
               "--out", trained["run"] / "p1.parquet", env={PERIOD_ENV: "soon"})  # fmt: skip
    assert r.exit_code == 2 and f"{PERIOD_ENV}='soon'" in r.stderr
    r = invoke("infer", "--run", trained["run"], "--workers", "0",
               "--out", trained["run"] / "p2.parquet")  # fmt: skip
    assert r.exit_code == 0 and "--workers is deprecated here: use --loader-workers" in r.stderr


def test_the_run_remembers_its_cache_dir(trained, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where a default cache would appear
    run, cache = trained["run"], trained["cache"]
    record = json.loads((run / "run.json").read_text())
    assert record["cache_dir"] == str(Path(cache).resolve())

    # infer/eval without --cache-dir used the recorded one (the fixture's calls)
    r = invoke("eval", "--run", run, "--json")
    assert ok_json(r)["inputs"]["ground_truth"].startswith(str(Path(cache).resolve()))
    # an explicit --cache-dir wins, with a note
    other = tmp_path / "other"
    shutil.copytree(Path(cache) / "synth-micro" / "val", other / "synth-micro" / "val")
    r = invoke("eval", "--run", run, "--cache-dir", other, "--json")
    assert ok_json(r)["inputs"]["ground_truth"].startswith(str(other))
    assert f"note: using --cache-dir {other}; {run} was trained on" in " ".join(r.stderr.split())

    # a recorded directory that is gone is an error, never a fresh synthetic cache
    moved = tmp_path / "moved"
    shutil.copytree(run, moved)
    gone = tmp_path / "gone"
    record["cache_dir"] = str(gone)
    (moved / "run.json").write_text(json.dumps(record))
    for cmd in (["infer", "--run", moved], ["eval", "--run", moved]):
        r = invoke(*cmd)
        assert r.exit_code == 1
        lines = [x for x in r.stderr.splitlines() if x.strip()]
        assert len(lines) == 1 and "no longer exists" in lines[0], r.stderr
        assert f"{moved / 'run.json'}: the run's cache directory {gone}" in lines[0]
    assert not gone.exists() and not (tmp_path / "aydiv-data").exists()

    # --resume without --cache-dir reads the recorded cache too
    again = tmp_path / "again"
    shutil.copytree(run, again)
    r = invoke("train", "--out", again, "--resume", "--max-steps", "2", "--loader-workers", "0",
               "--threads", "1", "--json")  # fmt: skip
    assert ok_json(r)["global_step"] == 2
    assert json.loads((again / "run.json").read_text())["cache_dir"] == str(Path(cache).resolve())
    assert not (tmp_path / "aydiv-data").exists()
