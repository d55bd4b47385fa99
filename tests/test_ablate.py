"""`aydiv ablate`: a matrix of rows trained, inferred and evaluated end to end on synth-tiny.

The runs are tiny (8 training frames, 2 epochs of 4 steps, LiDAR + one 256x128 camera) and
use a loose 3D IoU threshold of 0.1 (a global `--set` like any other), so a few steps of
training give non-zero APH numbers to compare between the reports and the runs' own
metrics.json. A distinct dataset name keeps the cache apart from other tests'.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import run_aydiv
from trainkit import one_thread, read_jsonl

from aydiv_cli.ablate import build_plan, load_matrix, report
from aydiv_cli.ablate.matrix import builtin_names
from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader

TINY = [
    "dataset.name=synth-ablate-test",
    "source.config.frames.train=8",
    "source.config.frames.val=4",
    "source.config.frames_per_shard=4",
    "train.epochs=2",
    "train.val.every=0",
    "train.log_every=1",
    "eval.metric.config.iou_thresholds={VEHICLE: 0.1, PEDESTRIAN: 0.1, CYCLIST: 0.1}",
]
KEYS = [
    "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2/APH",
    "OBJECT_TYPE_TYPE_PEDESTRIAN_LEVEL_2/APH",
    "OBJECT_TYPE_TYPE_CYCLIST_LEVEL_2/APH",
    "mAPH_L2",
]
MATRIX = """
description: the test matrix
reference: full
rows:
  full: [model.image_backbone.name=gcfat, model.fusion.name=sffa, model.roi_fusion.name=vga]
  lidar_only:
    [model.image_backbone.name=none, model.fusion.name=none, model.roi_fusion.name=none]
  same_as_full: [model.roi_fusion.name=vga]
tables:
  - {title: "Main", rows: [full, lidar_only]}
"""


def sets(extra=()):
    return [a for t in [*TINY, *extra] for a in ("--set", t)]


def write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("ablate-cache")


@pytest.fixture(scope="module")
def e2e(tmp_path_factory, cache):
    """The test matrix with --seeds 2, as a user runs it."""
    d = tmp_path_factory.mktemp("ablate-e2e")
    matrix = write(d / "matrix.yaml", MATRIX)
    out = d / "out"
    args = ["ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out", out,
            "--cache-dir", cache, "--seeds", "2", "--workers", "0", *sets(), "--json"]  # fmt: skip
    t = time.perf_counter()
    r = run_aydiv(*args, env_extra={"OMP_NUM_THREADS": "1"})
    seconds = time.perf_counter() - t
    assert r.returncode == 0, r.stderr[-3000:]
    return {"args": args, "out": out, "doc": json.loads(r.stdout), "r": r, "seconds": seconds}


def _metrics(run_dir) -> dict:
    return json.loads((Path(run_dir) / "metrics.json").read_text())


def _value(doc, key):
    if key in doc["summary"]:
        return doc["summary"][key]
    head, _, tail = key.rpartition("/")
    return doc["metrics"][head][tail]


def test_writes_the_four_files_with_each_runs_own_numbers(e2e):
    out, doc = e2e["out"], e2e["doc"]
    for name in report.FILES:
        assert (out / name).is_file(), name
    assert json.loads((out / "ablation.json").read_text()) == doc
    assert doc["complete"] and doc["seeds"] == 2 and doc["metric"]["name"] == "waymo"
    assert [c["key"] for c in doc["metric"]["columns"]] == KEYS
    rows = {r["name"]: r for r in doc["rows"]}
    assert list(rows) == ["full", "lidar_only", "same_as_full"]
    values = []
    for row in doc["rows"]:
        assert [r["seed"] for r in row["runs"]] == [0, 1]
        for run in row["runs"]:
            m = _metrics(run["run_dir"])
            assert m["inputs"]["preset_hash"] == run["preset_hash"]
            assert run["metrics"] == m["metrics"] and run["summary"] == m["summary"]
            for key in KEYS:
                assert run["values"][key] == _value(m, key)
                values.append(run["values"][key])
            # the headline is the mean of the three classes
            assert run["values"]["mAPH_L2"] == pytest.approx(np.mean(
                [run["values"][k] for k in KEYS[:3]]))  # fmt: skip
            assert run["overrides"][: len(TINY)] == TINY
            assert f"train.seed={run['seed']}" in run["overrides"]
            stored = yaml.safe_load((Path(run["run_dir"]) / "preset.yaml").read_text())
            assert stored["train"]["seed"] == run["seed"]
    assert max(values) > 0, "the loose IoU threshold should give some non-zero APH"
    # a row whose resolved preset is the full model's shares its runs
    same = rows["same_as_full"]["runs"]
    assert [r["shared_with"] for r in same] == ["full", "full"]
    assert [r["run_dir"] for r in same] == [r["run_dir"] for r in rows["full"]["runs"]]
    assert not (out / "same_as_full").exists()
    # csv: one line per row and seed, the same numbers
    lines = list(csv.DictReader((out / "ablation.csv").open()))
    assert [(x["row"], x["seed"]) for x in lines] == [(r, s) for r in rows for s in ("0", "1")]
    for x in lines:
        run = rows[x["row"]]["runs"][int(x["seed"])]
        for key in KEYS:
            assert float(x[key]) == pytest.approx(run["values"][key], abs=1e-12)
    # the chart is a picture with a bar group per row
    img = cv2.imread(str(out / "ablation.png"))
    assert img is not None and img.shape[0] == 540 and img.shape[1] >= 720
    assert (img != 255).any(axis=2).mean() > 0.02


def test_seeds_give_mean_spread_and_paired_drop(e2e):
    out, doc = e2e["out"], e2e["doc"]
    rows = {r["name"]: r for r in doc["rows"]}
    md = (out / "ablation.md").read_text()
    assert "mean ± sample std over 2 seeds" in md and "## Main" in md and "## Other rows" in md
    for name, row in rows.items():
        for key in KEYS:
            v = [r["values"][key] for r in row["runs"]]
            agg = row["aggregate"][key]
            assert agg["n"] == 2
            assert agg["mean"] == pytest.approx(np.mean(v))
            assert agg["std"] == pytest.approx(np.std(v, ddof=1))
            assert (agg["min"], agg["max"]) == (min(v), max(v))
            ref = [r["values"][key] for r in rows["full"]["runs"]]
            d = np.subtract(v, ref)
            assert row["drop"][key]["mean"] == pytest.approx(d.mean(), abs=1e-12)
            assert row["drop"][key]["std"] == pytest.approx(np.std(d, ddof=1), abs=1e-12)
        mean = row["aggregate"]["mAPH_L2"]
        cell = f"{mean['mean'] * 100:.2f} ± {mean['std'] * 100:.2f}"
        line = next(x for x in md.splitlines() if x.startswith(f"| `{name}` |"))
        assert cell in line, (cell, line)
    lo = next(x for x in md.splitlines() if x.startswith("| `lidar_only` |"))
    assert f"{rows['lidar_only']['drop']['mAPH_L2']['mean'] * 100:+.2f}" in lo
    assert "| none | - | none | none |" in lo
    # different seeds train different models
    full = [r["values"] for r in rows["full"]["runs"]]
    assert full[0] != full[1]


def test_rerun_skips_finished_rows(e2e, cache):
    runs = [Path(r["run_dir"]) for row in e2e["doc"]["rows"] for r in row["runs"]]
    before = {p: (p / "metrics.json").stat().st_mtime_ns for p in runs}
    logs = {p: (p / "metrics.jsonl").read_text() for p in runs}
    t = time.perf_counter()
    r = run_aydiv(*e2e["args"], env_extra={"OMP_NUM_THREADS": "1"})
    seconds = time.perf_counter() - t
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    for old_row, row in zip(e2e["doc"]["rows"], doc["rows"], strict=True):
        for old, new in zip(old_row["runs"], row["runs"], strict=True):
            assert new["values"] == old["values"] and new["status"] == "done"
    assert r.stderr.count("skipped") == 4  # four distinct runs (same_as_full shares)
    for p in runs:
        assert (p / "metrics.json").stat().st_mtime_ns == before[p]
        assert (p / "metrics.jsonl").read_text() == logs[p]  # no training happened
    assert seconds < e2e["seconds"] / 2


def _wait_for(proc, cond, what, timeout=240):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if cond():
            return
        assert proc.poll() is None, f"ablate ended before {what}"
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _steps(log: Path) -> list[int]:
    try:
        return [x["global_step"] for x in read_jsonl(log) if x["kind"] == "step"]
    except (OSError, ValueError):  # not there yet, or a line being written
        return []


def _events(run: Path) -> list[dict]:
    return [x for x in read_jsonl(run / "metrics.jsonl") if x["kind"] == "event"]


def test_interrupt_then_kill_then_rerun_resumes_the_row(tmp_path, cache):
    """Ctrl-C mid-epoch saves a checkpoint (exit 130); a rerun resumes from it; SIGKILL in a
    later epoch loses only the steps after the last epoch checkpoint; the next rerun resumes
    from there and finishes the row: one continuous step count, never restarted from 0."""
    matrix = write(tmp_path / "m.yaml", "rows:\n  lidar_only: [model.image_backbone.name=none, "
                   "model.fusion.name=none, model.roi_fusion.name=none]\n")  # fmt: skip
    out = tmp_path / "out"
    args = ["-m", "aydiv_cli", "ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out",
            out, "--cache-dir", cache, "--workers", "0", *sets(["train.epochs=3"])]  # fmt: skip
    run = out / "lidar_only" / "seed-0"
    log = run / "metrics.jsonl"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def start():
        err = open(tmp_path / "stderr", "a")  # noqa: SIM115
        return subprocess.Popen([sys.executable, *map(str, args)], stdout=subprocess.DEVNULL,
                                stderr=err, start_new_session=True, env=env), err  # fmt: skip

    # 1. Ctrl-C (to the process group, as a terminal does) during epoch 1
    proc, err = start()
    try:
        _wait_for(proc, lambda: len(_steps(log)) >= 2, "two training steps")
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=120) == 130
    finally:
        proc.kill() if proc.poll() is None else None
        err.close()
    stderr = (tmp_path / "stderr").read_text()
    assert "Traceback" not in stderr and "Rerun the same command to continue" in stderr
    k1 = _steps(log)[-1]
    assert 2 <= k1 <= 4, k1
    assert json.loads((out / "ablation.json").read_text())["complete"] is False

    # 2. rerun: resumes at k1; SIGKILL once epoch 2 is checkpointed and epoch 3 has begun
    proc, err = start()
    try:
        _wait_for(proc, lambda: max(_steps(log), default=0) >= 9, "a step of epoch 3")
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        err.close()
    events = _events(run)
    assert [e["event"] for e in events[:3]] == ["start", "stop", "resume"]
    assert events[2]["global_step"] == k1
    assert not (run / "metrics.json").exists()

    # 3. rerun: resumes from the epoch-2 checkpoint (step 8) and completes the row
    r = run_aydiv(*args[2:], "--json", env_extra={"OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    events = _events(run)
    assert [e["event"] for e in events][-3:] == ["resume", "resume", "stop"]
    assert events[-2]["global_step"] == 8 and events[-1]["reason"] == "completed"
    steps = _steps(log)
    assert steps[-1] == 12 and steps[steps.index(8) + 1] == 9  # after the kill: 9, 10, ...
    doc = json.loads(r.stdout)
    run_doc = doc["rows"][0]["runs"][0]
    assert doc["complete"] and run_doc["train"]["global_step"] == 12
    assert run_doc["values"]["mAPH_L2"] == _metrics(run)["summary"]["mAPH_L2"]


def test_dry_run_lists_every_run_and_trains_nothing(tmp_path, cache):
    out = tmp_path / "out"
    r = run_aydiv("ablate", "--preset", "synth-tiny", "--out", out, "--cache-dir", cache,
                  "--dry-run", "--seeds", "2", "--only", "full,depth_learned", *sets(),
                  "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert not out.exists()
    doc = json.loads(r.stdout)
    rows = {x["name"]: x for x in doc["rows"]}
    assert list(rows) == list(load_matrix("paper")[0].rows)
    assert set(rows) == {
        "full", "no_sffa", "no_gcfat", "lidar_only", "swinv2", "gcvit", "concat",
        "depth_ip_basic", "depth_learned", "depth_sparse",
    }  # fmt: skip
    assert [n for n, x in rows.items() if x["selected"]] == ["full", "depth_learned"]
    for x in rows.values():
        assert [r["seed"] for r in x["runs"]] == [0, 1]
        for run in x["runs"]:
            assert run["overrides"][: len(TINY)] == TINY
    full = rows["full"]["runs"][0]
    assert full["state"] == "new" and full["components"] == {
        "image_backbone": "gcfat", "depth": "ip_basic", "fusion": "sffa", "roi_fusion": "vga"
    }  # fmt: skip
    # synth-tiny's depth method is ip_basic already: that row is the full model
    assert rows["depth_ip_basic"]["runs"][0]["shared_with"] == "full"
    learned = rows["depth_learned"]["runs"]
    ckpts = [next(t for t in r["overrides"] if t.startswith("depth.method.config.checkpoint="))
             for r in learned]  # fmt: skip
    assert len(set(ckpts)) == 2 and all("_depth/seed-" in c for c in ckpts)
    assert [f"depth.train.seed={s}" in r["overrides"] for s, r in enumerate(learned)] == [1, 1]
    # another backbone keeps the sizes both share (synth-tiny's toy GCFAT sizes)
    gcvit = rows["gcvit"]["runs"][0]["row_overrides"]
    assert "model.image_backbone.config.embed_dim=8" in gcvit
    assert "model.image_backbone.config.window=4" in gcvit
    assert not any("depth_dim" in t for t in gcvit)
    assert rows["gcvit"]["runs"][0]["components"]["depth"] == "-"


def _invoke(*args):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    with one_thread():
        return CliRunner().invoke(app, [str(a) for a in args])


BAD = {
    "unknown key": (
        "rowz:\n  a: []\n",
        ["bad.yaml: rows: required key is missing", "rowz: unknown key"],
    ),  # fmt: skip
    "duplicate row": (
        "rows:\n  full: []\n  x: [train.epochs=1]\n  full: [train.epochs=2]\n",
        ["rows.full: duplicate row name (lines 2 and 4)"],
    ),
    "row not a list": ("rows:\n  a: train.epochs=1\n", ["rows.a: Input should be a valid list"]),
    "item not key=value": (
        "rows:\n  a: [train.epochs=1, nonsense, 3]\n",
        [
            "rows.a.1: Value error, expected a dotted.key=value override (got 'nonsense')",
            "rows.a.2: Input should be a valid string",
        ],
    ),  # fmt: skip
    "unknown table row": (
        "rows:\n  a: []\ntables:\n  - {title: T, rows: [a, b]}\n",
        ["tables.0.rows.1: no row named 'b'"],
    ),
    "rejected overrides": (
        "rows:\n  ok: []\n  typo: [model.fusion.nme=3]\n  stage: [model.fusion.name=sfa]\n"
        "  value: [train.epochs=many]\n",
        [
            "row typo: model.fusion.nme: unknown key",
            "row stage: model.fusion.name: unknown fusion stage 'sfa'",
            "row value: train.epochs: Input should be a valid integer",
        ],
    ),  # fmt: skip
    "refused combination": (
        "rows:\n  a: [model.image_backbone.name=none, model.roi_fusion.name=none]\n",
        ["row a: model.fusion sffa needs an image_backbone"],
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_matrix_fails_before_training(case, tmp_path, cache):
    text, expected = BAD[case]
    matrix = write(tmp_path / "bad.yaml", text)
    out = tmp_path / "out"
    r = _invoke("ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out", out,
                "--cache-dir", cache, *sets())  # fmt: skip
    assert r.exit_code == 2, r.output
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert all(x.startswith("aydiv: error: ") for x in lines), r.stderr
    assert "Traceback" not in r.output
    assert len(lines) == len(expected), lines
    for line, want in zip(lines, expected, strict=True):
        assert want in line, (want, line)
    assert not out.exists()


def test_only_and_matrix_names_are_checked(tmp_path, cache):
    r = _invoke("ablate", "--preset", "synth-tiny", "--only", "full,nope", "--out", tmp_path / "o",
                "--cache-dir", cache)  # fmt: skip
    assert r.exit_code == 2 and "--only nope: no such row" in r.stderr
    assert "rows: full, no_sffa" in r.stderr
    r = _invoke("ablate", "--preset", "synth-tiny", "--matrix", "papr", "--out", tmp_path / "o")
    assert r.exit_code == 2 and "unknown matrix (shipped: paper" in r.stderr
    r = _invoke("ablate", "--preset", "synth-tiny", "--set", "train.epochs=0", "--dry-run")
    assert r.exit_code == 2 and "train.epochs" in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()
    r = _invoke("ablate", "-h")
    assert r.exit_code == 0 and "Example: aydiv ablate --preset synth-tiny" in r.stdout


def test_stale_run_directory_is_refused(tmp_path):
    matrix, path = load_matrix("paper")
    out = tmp_path / "out"
    plan = build_plan("synth-tiny", matrix, path, out, ["lidar_only"], 1, TINY)
    spec = plan.runs_of("lidar_only")[0]
    other = loader.load("synth-tiny", [*spec.overrides, "train.epochs=5"])
    from aydiv_cli.rundir import RunDir

    RunDir(spec.run_dir).write_preset(other)
    (spec.run_dir / "checkpoints").mkdir()
    (spec.run_dir / "checkpoints" / "last.pt").write_bytes(b"x")
    with pytest.raises(UsageError) as e:
        build_plan("synth-tiny", matrix, path, out, ["lidar_only"], 1, TINY)
    assert str(e.value).startswith("row lidar_only: ")
    assert "holds a run of another preset (differs in train.epochs)" in str(e.value)


def test_paper_matrix_and_shared_settings():
    assert "paper" in builtin_names()
    matrix, path = load_matrix("paper")
    assert path.parent.name == "ablations" and matrix.reference_row == "full"
    assert [t.rows for t in matrix.tables][:2] == [
        ["full", "no_sffa", "no_gcfat", "lidar_only"], ["full", "swinv2", "gcvit"]
    ]  # fmt: skip
    plan = build_plan("synth-tiny", matrix, path, Path("o"), seeds=1, global_overrides=TINY)
    by = {r.row: r for r in plan.runs}
    comp = {n: tuple(r.components.values()) for n, r in by.items()}
    assert comp["no_gcfat"] == ("conv", "-", "sffa", "vga")  # a plain CNN takes no depth
    assert comp["swinv2"] == ("swinv2", "-", "sffa", "vga")
    assert comp["depth_sparse"] == ("gcfat", "none", "sffa", "vga")
    gcfat = by["full"].loaded.preset.model.image_backbone.config
    for row in ("gcvit", "swinv2", "no_gcfat"):
        cfg = by[row].loaded.preset.model.image_backbone.config
        assert (cfg.embed_dim, cfg.depths, cfg.out_channels) == (8, [1, 2], 16), row
        if row != "no_gcfat":
            assert (cfg.heads, cfg.window) == (gcfat.heads, gcfat.window) == (2, 4)
    assert by["concat"].loaded.preset.model.roi_fusion.config.filters == 32
    # without keep_shared_config the other stage takes its own defaults
    matrix.keep_shared_config = False
    plan = build_plan("synth-tiny", matrix, path, Path("o"), ["gcvit"], 1, TINY)
    assert plan.runs_of("gcvit")[0].loaded.preset.model.image_backbone.config.embed_dim == 64


def test_presets_list_ignores_the_matrices():
    assert "paper" not in loader.builtin_names()
    assert (loader.builtin_dir() / "ablations" / "paper.yaml").is_file()


@pytest.mark.parametrize("jobs", [1, 2])
def test_learned_depth_row_trains_its_network_first(tmp_path, cache, jobs):
    """With --jobs the networks are trained here before the runs start in their children."""
    r = _invoke("ablate", "--preset", "synth-tiny", "--only", "depth_learned", "--out",
                tmp_path / "out", "--cache-dir", cache, "--workers", "0", "--jobs", jobs,
                *sets(["train.epochs=1", "depth.train.steps=6"]), "--json")  # fmt: skip
    assert r.exit_code == 0, r.output[-3000:]
    doc = json.loads(r.stdout)
    (job,) = doc["depth"]
    assert job["steps"] == 6 and Path(job["checkpoint"]).is_file()
    row = next(x for x in doc["rows"] if x["name"] == "depth_learned")
    run = row["runs"][0]
    stored = yaml.safe_load((Path(run["run_dir"]) / "preset.yaml").read_text())
    assert stored["depth"]["method"] == {
        "name": "learned", "config": {"checkpoint": job["checkpoint"], "device": "cpu",
                                      "batch_size": 4}}  # fmt: skip
    assert run["values"]["mAPH_L2"] == _metrics(run["run_dir"])["summary"]["mAPH_L2"]
    assert not doc["complete"]  # the other rows were not selected
    assert {x["runs"][0]["status"] for x in doc["rows"] if x["name"] != "depth_learned"} == {
        "not run"
    }


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failing_run_does_not_stop_the_others(tmp_path, cache, jobs):
    """The same one-line error whether the run trained here or in a child (--jobs 2)."""
    lidar = "model.image_backbone.name=none, model.fusion.name=none, model.roi_fusion.name=none"
    matrix = write(tmp_path / "m.yaml", f"rows:\n  big: [{lidar}, train.batch_size=64]\n"
                   f"  ok: [{lidar}]\n")  # fmt: skip
    r = _invoke("ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out", tmp_path / "o",
                "--cache-dir", cache, "--workers", "0", "--jobs", jobs,
                *sets(["train.epochs=1"]))  # fmt: skip
    assert r.exit_code == 2, r.output[-3000:]  # the failure is a preset value (exit 2)
    assert "Traceback" not in r.output
    errors = [x for x in r.stderr.splitlines() if x.startswith("aydiv: error:")]
    assert errors == [
        "aydiv: error: run failed: big seed 0: train.batch_size 64 exceeds the 8 frames of "
        f"{cache}/synth-ablate-test/train"
    ]
    doc = json.loads((tmp_path / "o" / "ablation.json").read_text())
    assert [x["runs"][0]["status"] for x in doc["rows"]] == ["failed", "done"]
    assert doc["rows"][1]["runs"][0]["values"]["mAPH_L2"] is not None and not doc["complete"]


@pytest.mark.slow
def test_rows_train_under_torchrun(tmp_path, cache):
    """--nproc-per-node 2: each row's training is `torchrun ... aydiv train` (gloo on CPU)."""
    matrix = write(tmp_path / "m.yaml", "rows:\n  lidar_only: [model.image_backbone.name=none, "
                   "model.fusion.name=none, model.roi_fusion.name=none]\n")  # fmt: skip
    r = run_aydiv("ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out", tmp_path / "o",
                  "--cache-dir", cache, "--workers", "0", "--nproc-per-node", "2", *sets(),
                  "--json", env_extra={"OMP_NUM_THREADS": "1"})  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    run = json.loads(r.stdout)["rows"][0]["runs"][0]
    assert run["train"]["world_size"] == 2 and run["train"]["global_step"] == 8
    assert run["values"]["mAPH_L2"] == _metrics(run["run_dir"])["summary"]["mAPH_L2"]


def test_jobs_run_side_by_side_with_the_same_numbers(e2e, tmp_path, cache):
    """--jobs 2: two runs at a time, each as `aydiv train | infer | eval` children; every
    run's numbers equal the in-process, one-at-a-time e2e run's (same seeds, one thread)."""
    out = tmp_path / "out"
    args = [a if a != e2e["out"] else out for a in e2e["args"]]
    r = run_aydiv(*args, "--jobs", "2", env_extra={"OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert doc["complete"] and doc["options"]["jobs"] == 2
    for old_row, row in zip(e2e["doc"]["rows"], doc["rows"], strict=True):
        for old, new in zip(old_row["runs"], row["runs"], strict=True):
            assert new["status"] == "done" and new["values"] == old["values"]
            assert new["train"]["global_step"] == old["train"]["global_step"] == 8
    assert [r["shared_with"] for r in doc["rows"][2]["runs"]] == ["full", "full"]
    # four distinct runs, two at a time: full and lidar_only of seed 0 trained together
    spans = {}
    for name in ("full", "lidar_only"):
        ev = _events(out / name / "seed-0")
        spans[name] = (ev[0]["time"], ev[-1]["time"])
        assert [e["event"] for e in ev] == ["start", "stop"]
    (a0, a1), (b0, b1) = spans.values()
    assert max(a0, b0) < min(a1, b1), spans
    assert "[full seed 1]" in r.stderr and "Traceback" not in r.stderr


def test_jobs_sigterm_stops_every_child_resumably(tmp_path, cache):
    """SIGTERM to `aydiv ablate --jobs 2` alone (as SLURM sends it): both trainings get it,
    save a resumable checkpoint, ablate exits 143; the rerun resumes both and completes."""
    lidar = "model.image_backbone.name=none, model.fusion.name=none, model.roi_fusion.name=none"
    matrix = write(
        tmp_path / "m.yaml", f"rows:\n  a: [{lidar}]\n  b: [{lidar}, train.optimizer.lr=0.002]\n"
    )
    out = tmp_path / "out"
    args = ["-m", "aydiv_cli", "ablate", "--preset", "synth-tiny", "--matrix", matrix, "--out",
            out, "--cache-dir", cache, "--workers", "0", "--jobs", "2",
            *sets(["train.epochs=5"])]  # fmt: skip
    # 20 steps per run: both are still training when the signal comes (after 2 steps each)
    runs = [out / "a" / "seed-0", out / "b" / "seed-0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with open(tmp_path / "stderr", "w") as err:
        proc = subprocess.Popen([sys.executable, *map(str, args)], stdout=subprocess.DEVNULL,
                                stderr=err, env=env)  # fmt: skip
        try:
            _wait_for(proc, lambda: all(len(_steps(r / "metrics.jsonl")) >= 2 for r in runs),
                      "two training steps in both runs")  # fmt: skip
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=120) == 143
        finally:
            proc.kill() if proc.poll() is None else None
    stderr = (tmp_path / "stderr").read_text()
    assert "Traceback" not in stderr and "Rerun the same command to continue" in stderr
    stopped = []
    for run in runs:
        ev = _events(run)
        assert [e["event"] for e in ev] == ["start", "stop"] and ev[1]["reason"] == "interrupted"
        assert (run / "checkpoints" / "last.pt").is_file() and not (run / "metrics.json").exists()
        stopped.append(ev[1]["global_step"])
    r = run_aydiv(*args[2:], "--json", env_extra={"OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(r.stdout)
    assert doc["complete"]
    for run, k in zip(runs, stopped, strict=True):
        ev = _events(run)
        assert [e["event"] for e in ev] == ["start", "stop", "resume", "stop"]
        assert ev[2]["global_step"] == k and ev[3]["reason"] == "completed"
        assert _steps(run / "metrics.jsonl")[-1] == 20
