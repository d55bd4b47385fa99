"""Integrity and the one-line policy through the CLI: shard checksums, checkpoint content
hashes and fields, disk full on save, a non-UTF-8 preset, the catch-all for the unexpected;
`infer --set` (test-time settings of a run's preset)."""

from __future__ import annotations

import errno
import json
import shutil
import struct
import zipfile

import pyarrow.parquet as pq
import pytest
import torch
from trainkit import fresh_checkpoint, micro_cache, micro_preset, one_thread
from typer.testing import CliRunner

from aydiv_cli.cache import Manifest
from aydiv_cli.cache import verify as V
from aydiv_cli.checkpoint import save_checkpoint
from aydiv_cli.cli import app
from aydiv_cli.preset import loader
from aydiv_cli.rundir import RunDir


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    return micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def run(micro, tmp_path_factory):
    preset, cache = micro
    loaded = loader.load(str(preset))
    rd = RunDir(tmp_path_factory.mktemp("run"))
    rd.write_preset(loaded)
    state = fresh_checkpoint(loaded, rd.last_checkpoint, seed=3)
    return rd, cache, state


def invoke(*args, env=None):
    with one_thread():
        return CliRunner().invoke(app, [str(a) for a in args], env=env)


def error_line(r, code: int) -> str:
    assert r.exit_code == code, (r.stdout, r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    errors = [x for x in lines if x.startswith("aydiv: error: ")]
    assert len(errors) == 1 and "Traceback" not in r.stderr + r.stdout, r.stderr
    return errors[0]


def flip_byte(path, offset: int) -> None:
    with open(path, "r+b") as fh:
        fh.seek(offset)
        b = fh.read(1)
        fh.seek(offset)
        fh.write(bytes([b[0] ^ 0xFF]))


def test_a_changed_shard_is_an_error_naming_it_and_its_rebuild(micro, tmp_path):
    preset, cache = micro
    copy = shutil.copytree(cache, tmp_path / "cache")
    split = copy / "synth-micro" / "val"
    m = Manifest.read(split)
    unit, rec = next(iter(m.shards.items()))
    shard = split / rec["file"]
    size = shard.stat().st_size
    flip_byte(shard, size // 2)  # same size, different bytes
    assert shard.stat().st_size == size
    depth = ["depth", "--preset", preset, "--method", "none", "--split", "val"]
    line = error_line(invoke(*depth, "--cache-dir", copy), 1)
    assert f"{shard}: checksum mismatch" in line
    rebuild = f"aydiv convert --preset synth-micro --split val --segments {unit} --cache-dir {copy}"
    assert line.endswith(f"rebuild it with: {rebuild}")
    # the command it names rebuilds exactly that shard (for a file preset, with its path)
    r = invoke("convert", "--preset", preset, "--split", "val", "--segments", unit,
               "--cache-dir", copy, "--json")  # fmt: skip
    assert r.exit_code == 0, r.stderr
    assert V.sha256_file(shard) == rec["sha256"]
    assert invoke(*depth, "--cache-dir", copy).exit_code == 0


def test_fast_verification_hashes_a_shard_once_until_it_changes(micro, tmp_path, monkeypatch):
    _, cache = micro
    split = shutil.copytree(cache / "synth-micro" / "train", tmp_path / "train")
    calls = []
    real = V.sha256_file
    monkeypatch.setattr(V, "sha256_file", lambda p: calls.append(p) or real(p))
    V._seen.clear()
    V.verify_shards(Manifest.read(cache / "synth-micro" / "val"), "x", mode="fast")
    assert calls == []  # convert stamped what it wrote: a first open hashes nothing
    n = len(Manifest.read(split).shards)
    for _ in range(2):
        V._seen.clear()  # a new process
        V.verify_shards(Manifest.read(split), "x", mode="fast")
    assert len(calls) == n and (split / V.STAMPS).is_file()
    V._seen.clear()
    V.verify_shards(Manifest.read(split), "x", mode="full")
    assert len(calls) == 2 * n
    rec = next(iter(Manifest.read(split).shards.values()))
    flip_byte(split / rec["file"], 100)
    V._seen.clear()
    V.verify_shards(Manifest.read(split), "x", mode="off")  # trusts the files
    with pytest.raises(V.DataError, match="checksum mismatch"):
        V.verify_shards(Manifest.read(split), "x", mode="fast")
    monkeypatch.setenv(V.VERIFY_ENV, "sometimes")
    with pytest.raises(V.UsageError, match="AYDIV_VERIFY='sometimes'"):
        V.verify_mode()


def test_root_verify_option_is_checked():
    r = invoke("--verify", "never", "presets", "list")
    assert r.exit_code == 2 and "--verify" in r.stderr


def tensor_entry(path) -> int:
    """A byte offset inside the first sizeable tensor's data of a torch.save zip."""
    with zipfile.ZipFile(path) as z:
        info = next(i for i in z.infolist() if "/data/" in i.filename and i.file_size > 64)
    with open(path, "rb") as fh:  # the local header's own name and extra (padding) lengths
        fh.seek(info.header_offset + 26)
        n, extra = struct.unpack("<HH", fh.read(4))
    return info.header_offset + 30 + n + extra + 32


def test_a_checkpoint_with_flipped_bytes_is_refused(run, tmp_path):
    rd, cache, _ = run
    bad = tmp_path / "flipped.pt"
    shutil.copyfile(rd.last_checkpoint, bad)
    flip_byte(bad, tensor_entry(bad))
    line = error_line(
        invoke("infer", "--run", rd.path, "--cache-dir", cache, "--checkpoint", bad), 1
    )
    assert f"{bad}: checkpoint content does not match the hash it was saved with" in line
    assert not rd.predictions("val").exists()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("epoch", "abc", "field 'epoch' is 'abc', expected a whole number >= 0"),
        ("model", None, "field 'model' is None, expected a dict of tensors"),
        ("best", 3.5, "field 'best' is 3.5, expected null or a dict with name and value"),
    ],
)
def test_malformed_checkpoint_fields_are_one_line(run, tmp_path, field, value, message):
    rd, cache, state = run
    bad = tmp_path / "bad.pt"
    save_checkpoint(bad, {**state, field: value})
    r = invoke("infer", "--run", rd.path, "--cache-dir", cache, "--checkpoint", bad)
    assert error_line(r, 1).endswith(f"{bad}: malformed checkpoint: {message}")


def test_disk_full_on_checkpoint_save_names_the_file_and_loses_nothing(
    micro, tmp_path, monkeypatch
):
    preset, cache = micro
    out = tmp_path / "run"
    args = ["train", "--preset", preset, "--cache-dir", cache, "--out", out, "--max-steps", "1",
            "--workers", "0", "--set", "train.val.every=0"]  # fmt: skip

    def full(obj, f, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    real = torch.save
    monkeypatch.setattr(torch, "save", full)
    line = error_line(invoke(*args), 1)
    assert "cannot write the checkpoint (No space left on device)" in line
    assert f"{out / 'checkpoints'}" in line
    ckpts = out / "checkpoints"
    assert not [p for p in ckpts.rglob("*") if p.is_file()]  # nothing half-written
    monkeypatch.setattr(torch, "save", real)
    r = invoke(*args)  # the same command once there is space again
    assert r.exit_code == 0, r.stderr
    assert [p.name for p in ckpts.iterdir()] == ["last.pt"]
    assert torch.load(ckpts / "last.pt", weights_only=True)["global_step"] == 1


def test_a_preset_that_is_not_utf8_is_one_line(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes("description: caf\xe9\n".encode("latin-1"))
    line = error_line(invoke("convert", "--preset", bad), 2)
    assert line.endswith(f"{bad}: not a UTF-8 text file (byte 16)")


def test_the_unexpected_is_one_line_with_the_debug_hint(monkeypatch, tmp_path):
    import aydiv_cli.cli.convert_cmd as convert_cmd

    def boom(*a, **k):
        raise ZeroDivisionError("division by zero\nsecond line")

    monkeypatch.setattr(convert_cmd, "convert_split", boom)
    args = ["convert", "--preset", "synth-tiny", "--cache-dir", tmp_path]
    line = error_line(invoke(*args), 1)
    assert line == (
        "aydiv: error: unexpected ZeroDivisionError: division by zero "
        "(run with AYDIV_DEBUG=1 for the traceback)"
    )
    r = invoke(*args, env={"AYDIV_DEBUG": "1"})
    assert isinstance(r.exception, ZeroDivisionError)


def test_infer_set_changes_test_time_settings_only(run, tmp_path):
    rd, cache, _ = run
    base = ["infer", "--run", rd.path, "--cache-dir", cache, "--workers", "0", "--json"]
    preset_text = (rd.path / "preset.yaml").read_text()
    counts = {}
    for name, sets in {
        "one_per_frame": ["--set", "model.roi_head.max_detections=1"],
        "nothing_passes": ["--set", "model.roi_head.score_thresh=1.0"],
    }.items():
        out = tmp_path / f"{name}.parquet"
        r = invoke(*base, "--out", out, *sets)
        assert r.exit_code == 0, r.stderr
        doc = json.loads(r.stdout)
        table = pq.read_table(out)
        assert doc["boxes"] == table.num_rows
        counts[name] = (table.num_rows, len(set(table.column("frame_id").to_pylist())))
    assert counts["one_per_frame"][0] == counts["one_per_frame"][1] == 4  # one in every frame
    assert counts["nothing_passes"][0] == 0
    assert (rd.path / "preset.yaml").read_text() == preset_text  # the run is unchanged


def test_infer_set_mistakes_are_one_line(run):
    rd, cache, _ = run
    base = ["infer", "--run", rd.path, "--cache-dir", cache, "--workers", "0"]
    line = error_line(invoke(*base, "--set", "model.roi_head.score_thresh=2"), 2)
    assert "model.roi_head.score_thresh" in line
    line = error_line(invoke(*base, "--set", "model.bev.num_filters=[16,32]"), 1)
    assert "checkpoint does not fit" in line and "module bev" in line
