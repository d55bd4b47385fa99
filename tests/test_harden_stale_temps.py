"""Temporary files that killed runs left: the next run cleans its own pattern, nothing else."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from aydiv_cli.stale_temps import HOST, STARTED, TEMP_NAME, clean_stale, prefix


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _touch(path, mtime):
    path.write_bytes(b"half a shard")
    os.utime(path, (mtime, mtime))
    return path


def test_the_atomic_writers_names_match_the_pattern():
    name = prefix("frames-u00.parquet") + "k3j_x9q2.tmp"
    m = TEMP_NAME.match(name)
    assert (m["target"], int(m["pid"]), m["host"]) == ("frames-u00.parquet", os.getpid(), HOST)
    assert TEMP_NAME.match(".manifest.json.12345678.tmp")["pid"] is None  # older, no pid
    assert TEMP_NAME.match(".notes.tmp") is None and TEMP_NAME.match("a.b.abcdefgh.tmp") is None


def test_convert_cleans_stale_temps_where_it_writes_and_nothing_else(plugin_dir, tmp_path):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    split = tmp_path / "cache" / "counting" / "train"
    other = tmp_path / "cache" / "counting" / "val"  # not written by this run
    split.mkdir(parents=True)
    other.mkdir()
    pid, old, new = _dead_pid(), STARTED - 86400, time.time() + 3600
    dead, elsewhere = f"{pid}-{HOST}", f"{pid}-{'0' if HOST[0] != '0' else '1'}{HOST[1:]}"
    stale = [
        _touch(split / f".frames-u00.parquet.{dead}.abcdefgh.tmp", old),
        _touch(split / ".manifest.json.k3j_x9q2.tmp", old),  # no pid: written by an older aydiv
    ]
    kept = [
        _touch(split / f".manifest.json.{os.getpid()}-{HOST}.zzzzzzzz.tmp", old),  # live writer
        _touch(split / f".manifest.json.{elsewhere}.abcdefgh.tmp", old),  # another machine's
        _touch(split / f".frames-u01.parquet.{dead}.freshnew.tmp", new),  # newer than the run
        _touch(split / ".notes.tmp", old),  # not our pattern
        _touch(split / f"frames-u02.parquet.{dead}.abcdefgh.tmp", old),
        _touch(split / ".user.abcdefgh.txt", old),
        _touch(other / f".frames-u00.parquet.{dead}.abcdefgh.tmp", old),
    ]
    (split / f".x.{dead}.abcdefgh.tmp").mkdir()  # a folder newer than the run is kept
    link = split / f".link.{dead}.abcdefgh.tmp"  # nor a link (to a file of the user's)
    os.symlink(kept[5], link)
    os.utime(link, (old, old), follow_symlinks=False)
    before = {p.name for p in split.iterdir()}

    args = ["convert", "--preset", plugin_dir / "counting.yaml", "--split", "train",
            "--cache-dir", tmp_path / "cache", "--json"]  # fmt: skip
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["splits"][0]["complete"]
    assert not [p for p in stale if p.exists()]
    assert all(p.exists() for p in kept)
    written = {"manifest.json", "manifest.lock", ".verified.json"} | {
        f"frames-u0{i}.parquet" for i in range(3)
    }
    after = {p.name for p in split.iterdir()}
    assert after - written == before - {p.name for p in stale}


def test_clean_stale_judges_by_the_start_of_the_cleaning_process(tmp_path):
    f = _touch(tmp_path / f".run.json.{_dead_pid()}-{HOST}.abcdefgh.tmp", time.time() - 10)
    assert clean_stale(tmp_path, started=time.time() - 60) == []  # written after that start
    assert clean_stale(tmp_path, started=time.time()) == [f] and not f.exists()
