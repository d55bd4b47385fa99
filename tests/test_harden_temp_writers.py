"""The ground-truth database's folder and the run log's rewrite use the atomic writer's
temporary names, so that the next write into their directory cleans what a killed run left
(a dead writer's folder as a whole tree, without following a link), and nothing else."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from trainkit import micro_cache

from aydiv_cli.cache import FrameCache
from aydiv_cli.data.gtdb import ensure_database
from aydiv_cli.stale_temps import HOST, STARTED, TEMP_NAME, clean_stale
from aydiv_cli.train.logging import RunLog

OLD = STARTED - 86400  # a day before this process started
FOREIGN = ("0" if HOST[0] != "0" else "1") + HOST[1:]


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _age(path: Path) -> Path:
    os.utime(path, (OLD, OLD), follow_symlinks=False)
    return path


def _left_folder(parent: Path, target: str, who: str, user_file: Path) -> Path:
    """A half-written folder as a killed build leaves it, with a link out to `user_file`."""
    d = parent / f".{target}.{who}.abcdefgh.tmp"
    (d / "sub").mkdir(parents=True)
    (d / "points.f32").write_bytes(b"\0" * 64)
    os.symlink(user_file, d / "sub" / "link")
    os.symlink(user_file.parent, d / "dirlink")
    return _age(d)


@pytest.fixture
def replaced(monkeypatch):
    """The source names of every os.replace while the test runs."""
    names: list[str] = []
    real = os.replace

    def spy(src, dst, *a, **kw):
        names.append(Path(src).name)
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", spy)
    return names


def _ours(name: str) -> bool:
    m = TEMP_NAME.match(name)
    return m is not None and int(m["pid"]) == os.getpid() and m["host"] == HOST


def test_a_dead_writers_folder_goes_as_a_tree_and_no_link_is_followed(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    keep = user / "precious.txt"
    keep.write_text("mine")
    work = tmp_path / "work"
    work.mkdir()
    pid = _dead_pid()
    dead = f"{pid}-{HOST}"
    stale = _left_folder(work, "db", dead, keep)
    legacy = work / ".old.k3j_x9q2.tmp"  # an older aydiv's name: only files are judged so
    legacy.mkdir()
    kept = [
        _left_folder(work, "live", f"{os.getpid()}-{HOST}", keep),  # this process writes it
        _left_folder(work, "foreign", f"{pid}-{FOREIGN}", keep),  # another machine's
        _age(legacy),
    ]
    link = work / f".ln.{dead}.abcdefgh.tmp"  # a link of the pattern, to a user's folder
    os.symlink(user, link)
    _age(link)

    assert clean_stale(work) == [stale]
    assert not stale.exists()
    assert all(p.exists() for p in kept) and link.is_symlink()
    assert keep.read_text() == "mine" and sorted(p.name for p in user.iterdir()) == [keep.name]


@pytest.fixture
def split(tmp_path_factory, tmp_path) -> FrameCache:
    """A copy of the micro train split in a directory no test has written to yet."""
    src = micro_cache(tmp_path_factory) / "synth-micro" / "train"
    dst = tmp_path / "cache" / "synth-micro" / "train"
    shutil.copytree(src, dst)
    return FrameCache(dst)


def test_the_next_gt_database_build_cleans_a_killed_builds_folder(
    split, tmp_path, replaced, one_torch_thread
):
    parent = split.path.parent / "gt_database"
    parent.mkdir()
    user = tmp_path / "precious.txt"
    user.write_text("mine")
    pid = _dead_pid()
    stale = _left_folder(parent, "train", f"{pid}-{HOST}", user)
    live = _left_folder(parent, "train", f"{os.getpid()}-{HOST}", user)
    foreign = _left_folder(parent, "train", f"{pid}-{FOREIGN}", user)

    db = ensure_database(split)
    assert json.loads((db.path / "meta.json").read_text())["num_objects"] == len(db.count) > 0
    assert not stale.exists() and live.exists() and foreign.exists()
    assert user.read_text() == "mine"
    assert sorted(p.name for p in parent.iterdir()) == sorted(["train", live.name, foreign.name])
    assert replaced and all(_ours(n) for n in replaced)  # the folder's temporary name


def test_a_resumed_run_log_cleans_a_killed_rewrite_and_writes_under_its_own_name(
    tmp_path, replaced
):
    run = tmp_path / "run"
    run.mkdir()
    log = run / "metrics.jsonl"
    log.write_text(
        "".join(json.dumps({"kind": "step", "global_step": s}) + "\n" for s in [1, 2, 3])
    )
    pid = _dead_pid()
    stale = run / f".metrics.jsonl.{pid}-{HOST}.abcdefgh.tmp"
    live = run / f".metrics.jsonl.{os.getpid()}-{HOST}.zzzzzzzz.tmp"
    foreign = run / f".metrics.jsonl.{pid}-{FOREIGN}.abcdefgh.tmp"
    for p in (stale, live, foreign):
        p.write_text('{"kind": "step", "global_step": 1')  # torn by a kill -9
        _age(p)

    RunLog(log, None, resume_step=2).close()
    assert [json.loads(line)["global_step"] for line in log.read_text().splitlines()] == [1, 2]
    assert not stale.exists() and live.exists() and foreign.exists()
    assert sorted(p.name for p in run.iterdir()) == sorted([log.name, live.name, foreign.name])
    assert replaced and all(_ours(n) for n in replaced)
