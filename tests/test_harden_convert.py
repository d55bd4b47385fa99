"""`aydiv convert` on crafted bad KITTI input: no silent success, skipped units that are
retried, value checks naming file and field, names from the data kept inside the cache."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from aydiv_cli.cache import FrameCache, Manifest
from aydiv_cli.cli import app
from aydiv_cli.frames import Frame
from aydiv_cli.safe_names import UnsafeName, file_stem, path_component
from aydiv_cli.testing import write_kitti_frame
from aydiv_cli.testing.scenes import kitti_cameras, synth_frames
from aydiv_cli.validate import ValueProblem, check_frame

DONT_CARE_ONLY = "DontCare -1 -1 -10 10.0 150.0 40.0 190.0 -1 -1 -1 -1000 -1000 -1000 -10\n"


@pytest.fixture(scope="module")
def clean_kitti(tmp_path_factory):
    """Two good KITTI training frames (000000, 000001) in one work unit."""
    root = tmp_path_factory.mktemp("kitti-clean")
    for i, frame in enumerate(synth_frames(2, kitti_cameras(), seed=3)):
        write_kitti_frame(root, "training", f"{i:06d}", frame)
    return root


@pytest.fixture
def kitti(clean_kitti, tmp_path):
    return shutil.copytree(clean_kitti, tmp_path / "kitti")


def convert(*args):
    r = CliRunner().invoke(app, ["convert", "--preset", "kitti", *[str(a) for a in args]])
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return r


def error_line(r) -> str:
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    errors = [x for x in lines if x.startswith("aydiv: error: ")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    return errors[0]


def files_under(root):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def set_field(label_file, field_index: int, value: str, line: int = 0):
    rows = label_file.read_text().splitlines()
    parts = rows[line].split()
    parts[field_index] = value
    rows[line] = " ".join(parts)
    label_file.write_text("\n".join(rows) + "\n")


def test_empty_and_dont_care_only_labels_are_valid_frames(kitti, tmp_path):
    (kitti / "training/label_2/000000.txt").write_text("")
    (kitti / "training/label_2/000001.txt").write_text(DONT_CARE_ONLY)
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c", "--json")
    assert r.exit_code == 0, r.stderr
    (split,) = json.loads(r.stdout)["splits"]
    assert split["frames"] == 2 and split["boxes"] == {} and split["skipped_units"] == {}
    cache = FrameCache(tmp_path / "c" / "kitti" / "training")
    assert [len(f.boxes) for f in cache] == [0, 0]
    assert len(cache[0].points) > 1000


def test_no_recognisable_splits_fails_naming_the_folder(tmp_path):
    (tmp_path / "src" / "velodyne").mkdir(parents=True)  # one level too deep: a typo
    r = convert("--source-dir", tmp_path / "src", "--cache-dir", tmp_path / "c")
    assert r.exit_code == 1
    line = error_line(r)
    assert f"{tmp_path / 'src'}: no kitti splits found here" in line and "velodyne" in line
    assert not (tmp_path / "c").exists()


def test_nan_label_fails_naming_file_and_field_nothing_written(kitti, tmp_path):
    label = kitti / "training/label_2/000001.txt"
    set_field(label, 8, "nan")  # the 9th field of a label line: height
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c")
    assert r.exit_code == 1
    assert error_line(r).endswith(f"{label}: line 1: field 'height' is nan")
    assert not [f for f in files_under(tmp_path / "c") if f.endswith(".parquet")]


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [(10, "0", "field 'length' is 0.0, not > 0"), (11, "inf", "field 'x' is inf")],
)
def test_bad_box_values_name_the_field(kitti, tmp_path, field, value, message):
    label = kitti / "training/label_2/000000.txt"
    set_field(label, field, value)
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c")
    assert r.exit_code == 1 and error_line(r).endswith(f"{label}: line 1: {message}")


def test_singular_rectification_matrix_is_one_line(kitti, tmp_path):
    calib = kitti / "training/calib/000000.txt"
    text = calib.read_text().splitlines()
    text = ["R0_rect: 1 0 0 0 0 0 0 0 1" if t.startswith("R0_rect") else t for t in text]
    calib.write_text("\n".join(text) + "\n")
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c")
    assert r.exit_code == 1
    assert error_line(r).endswith(f"{calib}: R0_rect: singular matrix (determinant 0)")


def test_points_beyond_the_bound_fail_the_frame_bound_configurable(kitti, tmp_path):
    velo = kitti / "training/velodyne/000001.bin"
    pts = np.fromfile(velo, "<f4").reshape(-1, 4)
    pts[7, 0] = 1e38  # what a damaged page decodes to
    pts.tofile(velo)
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c")
    assert r.exit_code == 1
    line = error_line(r)
    assert "frame 000001/0" in line and "points: point 7 lies 1e+38 m" in line
    assert "beyond the 1000 m bound" in line
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c", "--max-point-range", "1e39")
    assert r.exit_code == 0, r.stderr


def test_skip_records_the_unit_as_skipped_and_a_rerun_retries_it(kitti, tmp_path):
    cache = tmp_path / "c"
    label = kitti / "training/label_2/000000.txt"
    good = label.read_text()
    set_field(label, 8, "nan")
    r = convert("--source-dir", kitti, "--cache-dir", cache, "--on-error", "skip", "--json")
    assert r.exit_code == 0, r.stderr
    (split,) = json.loads(r.stdout)["splits"]
    assert split["frames"] == 1
    reason = {"file": str(label), "reason": "line 1: field 'height' is nan"}
    assert split["skipped_units"] == {"000000-000001": [reason]}
    rec = Manifest.read(cache / "kitti" / "training").shards["000000-000001"]
    assert rec["frames"] == 1 and rec["skipped"] == [reason]
    # --status lists it, without a source
    r = convert("--cache-dir", cache, "--status", "--json")
    assert r.exit_code == 0
    (st,) = json.loads(r.stdout)["splits"]
    assert st["skipped_units"] == {"000000-000001": [reason]} and st["frames"] == 1
    # a rerun does not call it done: it converts the unit again (still bad: still skipped)
    r = convert("--source-dir", kitti, "--cache-dir", cache, "--on-error", "skip", "--json")
    (split,) = json.loads(r.stdout)["splits"]
    assert split["units_converted"] == 1 and split["skipped_units"] == {"000000-000001": [reason]}
    label.write_text(good)  # repaired
    r = convert("--source-dir", kitti, "--cache-dir", cache, "--on-error", "skip", "--json")
    (split,) = json.loads(r.stdout)["splits"]
    assert split["units_converted"] == 1 and split["frames"] == 2
    assert split["skipped_units"] == {}
    assert len(FrameCache(cache / "kitti" / "training")) == 2


def test_every_unit_skipped_exits_1_then_converts_after_repair(kitti, tmp_path):
    cache = tmp_path / "c"
    velo = kitti / "training/velodyne"
    saved = {p.name: p.read_bytes() for p in velo.iterdir()}
    for p in velo.iterdir():
        p.write_bytes(p.read_bytes()[:-3])  # truncated: not a multiple of 16 bytes
    r = convert("--source-dir", kitti, "--cache-dir", cache, "--on-error", "skip")
    assert r.exit_code == 1
    line = error_line(r)
    assert "split 'training': zero frames written: every unit was skipped (1)" in line
    assert "000000.bin: truncated" in line
    m = Manifest.read(cache / "kitti" / "training")
    assert len(m.shards["000000-000001"]["skipped"]) == 2
    for name, data in saved.items():
        (velo / name).write_bytes(data)
    r = convert("--source-dir", kitti, "--cache-dir", cache, "--on-error", "skip", "--json")
    assert r.exit_code == 0 and json.loads(r.stdout)["splits"][0]["frames"] == 2


def test_an_empty_index_list_is_not_success(kitti, tmp_path):
    (kitti / "ImageSets").mkdir()
    (kitti / "ImageSets" / "val.txt").write_text("\n")
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "c", "--split", "val")
    assert r.exit_code == 1
    assert "split 'val': the source lists no frames for it" in error_line(r)


@pytest.mark.parametrize(
    ("file", "entry", "why"),
    [
        ("train.txt", "../../../../escaped", "contains a path separator"),
        ("train.txt", "/tmp/abs", "contains a path separator"),
        ("train.txt", "000000;rm", "contains the character ';'"),
        ("...txt", "000000", "names a folder"),  # the split '..'
    ],
)
def test_names_from_the_data_never_leave_the_cache(kitti, tmp_path, file, entry, why):
    sets = kitti / "ImageSets"
    sets.mkdir()
    (sets / file).write_text(f"000000\n{entry}\n")
    before = files_under(tmp_path)
    split = ["--split", "train"] if file == "train.txt" else []
    r = convert("--source-dir", kitti, "--cache-dir", tmp_path / "cache" / "c", *split)
    assert r.exit_code == 1
    line = error_line(r)
    assert str(sets / file) in line and why in line
    written = [f for f in files_under(tmp_path) if f not in before]
    assert all(f.startswith("cache/c/") for f in written), written
    assert not [f for f in written if f.endswith(".parquet")]


def test_path_component_and_file_stem():
    for ok in ("000000", "train", "10023947602400723454_1120_000_1140_000", "a.b-c+d=e"):
        assert path_component(ok, "name") == ok
    for bad in ("", ".", "..", "../x", "/abs", "a\\b", ".hidden", "-opt", "a b", "x\n", "é"):
        with pytest.raises(UnsafeName):
            path_component(bad, "name")
    assert file_stem("seg/123") == "seg_123" and file_stem("../..") == "frame"


def rigid_frame() -> Frame:
    return Frame("s/0", "s", 0, np.eye(4), np.zeros((3, 4), np.float32))


def test_check_frame_values():
    f = rigid_frame()
    f.points[1, 0] = np.nan
    assert check_frame(f) == 1 and len(f.points) == 2
    f = rigid_frame()
    f.T_world_from_ego = np.diag([2.0, 1, 1, 1])  # scaled: not a rigid transform
    with pytest.raises(ValueProblem, match="T_world_from_ego: not a rigid transform"):
        check_frame(f)
    f = rigid_frame()
    f.T_world_from_ego[:3, :3] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]  # a reflection
    with pytest.raises(ValueProblem, match="determinant -1"):
        check_frame(f)
    f = rigid_frame()
    f.points[0, :3] = 300
    with pytest.raises(ValueProblem, match="520 m from the sensor, beyond the 500 m"):
        check_frame(f, max_point_range=500)


def test_a_mistyped_parquet_column_is_one_line(tmp_path):
    from aydiv_cli.testing import write_av2_log
    from aydiv_cli.testing.scenes import av2_cameras

    log = write_av2_log(tmp_path / "av2" / "val", "log-a", synth_frames(1, av2_cameras(), seed=5))
    path = log / "annotations.feather"
    table = feather.read_table(path)
    i = table.schema.get_field_index("length_m")
    table = table.set_column(i, "length_m", pc.cast(table.column("length_m"), pa.string()))
    feather.write_feather(table, path)
    r = CliRunner().invoke(
        app, ["convert", "--preset", "av2", "--source-dir", tmp_path / "av2", "--cache-dir",
              tmp_path / "c"]
    )  # fmt: skip
    assert r.exit_code == 1
    assert error_line(r).endswith(f"{path}: column 'length_m' holds string, not numbers")


def test_a_mistyped_waymo_column_is_one_line(tmp_path):
    from aydiv_cli.testing import default_lasers, write_waymo_segment

    small = default_lasers(top_shape=(16, 128), short_shape=(8, 16))
    write_waymo_segment(tmp_path / "w" / "training", "seg", synth_frames(1, [], seed=1), small)
    path = tmp_path / "w" / "training" / "lidar_box" / "seg.parquet"
    table = pq.read_table(path)
    name = "[LiDARBoxComponent].box.size.x"
    i = table.schema.get_field_index(name)
    pq.write_table(table.set_column(i, name, pc.cast(table.column(name), pa.string())), path)
    r = CliRunner().invoke(
        app, ["convert", "--preset", "waymo", "--source-dir", tmp_path / "w", "--cache-dir",
              tmp_path / "c", "--set", "source.config.cameras=[]"]
    )  # fmt: skip
    assert r.exit_code == 1
    assert error_line(r).endswith(f"{path}: column {name!r} holds string, not numbers")
