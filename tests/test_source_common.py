"""Shared pieces of the dataset sources (and helpers the other test_source_* files import)."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from aydiv_cli.cache import FrameCache, split_dir
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.geometry.boxes import box_corners
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.preset import loader
from aydiv_cli.sources.av2_format import matrix_to_quat, nearest, quat_to_matrix, yaw_from_quat
from aydiv_cli.sources.common import BadFile, chunk_units, image_size, map_labels
from aydiv_cli.sources.waymo_format import (
    BOX_TYPES,
    CAMERA_NAMES,
    camera_to_opencv,
    decode_enum,
    opencv_to_camera,
)
from aydiv_cli.sources.waymo_range import (
    bin_points,
    column_azimuths,
    pixel_of,
    range_image_to_points,
    row_inclinations,
)

FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures"


def fixture(*parts: str) -> Path:
    """A path under shared/fixtures, or skip the test when it is absent."""
    path = FIXTURES.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real sample data not available: {path} is absent")
    return path


def convert(preset, source_dir, cache, split, overrides=(), on_error="fail", **kw):
    """Run the convert driver in-process; (summary, FrameCache or None when incomplete)."""
    loaded = loader.load(preset, list(overrides))
    summary = convert_split(
        loaded,
        Path(cache),
        split,
        Output(json_mode=True),
        source_dir=source_dir,
        on_error=on_error,
        **kw,
    )
    path = split_dir(cache, loaded.preset.dataset.name, split)
    return summary, FrameCache(path) if summary.complete else None


def project(points: np.ndarray, cam) -> np.ndarray:
    uv, _, _ = project_points(
        torch.from_numpy(np.asarray(points, np.float64)), cam.K, cam.dist, cam.T_cam_from_ego, 1, 1
    )
    return uv.numpy()


def corners(params: np.ndarray) -> np.ndarray:
    return box_corners(torch.from_numpy(np.asarray(params, np.float64))).numpy()


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, copy_function=shutil.copyfile)
    return dst


# -- tests of the shared pieces ---------------------------------------------------------------
def test_image_size_reads_png_and_jpeg_headers():
    img = np.zeros((37, 53, 3), np.uint8)
    for ext, fmt in ((".png", "png"), (".jpg", "jpeg")):
        data = cv2.imencode(ext, img)[1].tobytes()
        assert image_size(data, fmt, "x") == (53, 37)
    with pytest.raises(BadFile, match="not a JPEG"):
        image_size(b"GIF89a...", "jpeg", "x.jpg")
    with pytest.raises(BadFile, match="corrupt JPEG"):
        image_size(cv2.imencode(".jpg", img)[1].tobytes()[:20], "jpeg", "x.jpg")


def test_label_table_and_units():
    cats = np.array(["Car", "Van", "Car", "Tram"], object)
    assert list(map_labels(cats, {"Car": "Car", "Van": None})) == ["Car", None, "Car", None]
    units = chunk_units([f"{i:06d}" for i in range(5)], 2)
    assert [u.name for u, _ in units] == ["000000-000001", "000002-000003", "000004-000004"]
    assert [u.frames for u, _ in units] == [2, 2, 1]


def test_quaternions_scalar_first_and_yaw():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-12)
    yaw = rng.uniform(-np.pi, np.pi, 50)
    qz = np.c_[np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)]
    np.testing.assert_allclose(yaw_from_quat(qz), yaw, atol=1e-12)
    R = quat_to_matrix(np.array([[np.cos(0.3), 0, 0, np.sin(0.3)]]))[0]  # 0.6 rad about z
    np.testing.assert_allclose(R[:2, 0], [np.cos(0.6), np.sin(0.6)], atol=1e-12)


def test_nearest_timestamp_within_tolerance():
    ts = np.array([100, 150, 200, 250])
    got = nearest(ts, np.array([90, 124, 126, 260, 400, 10]), 25)
    assert got.tolist() == [0, 0, 1, 3, -1, -1]


def test_waymo_enums_accept_ints_and_names():
    import pyarrow as pa

    assert decode_enum(pa.array([1, 5], pa.int8()), CAMERA_NAMES, "f", "k").tolist() == [1, 5]
    names = pa.array(["FRONT", "SIDE_RIGHT", "front_left"])
    assert decode_enum(names, CAMERA_NAMES, "f", "k").tolist() == [1, 5, 2]
    types = pa.array(["TYPE_CYCLIST", "VEHICLE"]).dictionary_encode()
    assert decode_enum(types, BOX_TYPES, "f", "t").tolist() == [4, 1]
    with pytest.raises(BadFile, match="t: unknown value 'BUS'"):
        decode_enum(pa.array(["BUS"]), BOX_TYPES, "f", "t")


def test_waymo_camera_frame_to_opencv_and_back():
    E = np.eye(4)
    E[:3, 3] = [1.5, 0.2, 2.0]  # camera looking along vehicle +x
    K, dist, T = camera_to_opencv(np.array([2000, 2001, 960, 640, -0.3, 0.1, 1e-3, -1e-3, 0.02]), E)
    # A point 10 m ahead of the camera and 1 m to its left lands left of the centre, on the row.
    cam = T @ np.array([11.5, 1.2, 2.0, 1.0])
    assert cam[2] == pytest.approx(10.0) and cam[0] == pytest.approx(-1.0) and cam[1] == 0
    np.testing.assert_allclose(dist, [-0.3, 0.1, 1e-3, -1e-3, 0.02])
    intrinsic, E2 = opencv_to_camera(K, dist, T)
    np.testing.assert_allclose(E2, E, atol=1e-12)
    assert intrinsic.tolist() == [2000, 2001, 960, 640, -0.3, 0.1, 1e-3, -1e-3, 0.02]


def test_range_image_rows_columns_and_inverse():
    incl = row_inclinations(4, -0.2, 0.2)
    np.testing.assert_allclose(incl, [0.15, 0.05, -0.05, -0.15])  # row 0 highest
    az = column_azimuths(4, 0.0)
    np.testing.assert_allclose(az, [0.75 * np.pi, 0.25 * np.pi, -0.25 * np.pi, -0.75 * np.pi])
    # One return at row 1, column 2 with range 10: direction (incl 0.05, az -pi/4).
    ri = np.zeros((4, 4, 4), np.float32)
    ri[1, 2] = [10.0, 0.5, 0.1, -1]
    E = np.eye(4)
    E[:3, 3] = [1, 2, 3]
    xyz, ch, (rows, cols) = range_image_to_points(ri, E, incl)
    want = 10 * np.array([np.cos(0.05) * np.cos(-np.pi / 4), np.cos(0.05) * np.sin(-np.pi / 4)])
    np.testing.assert_allclose(xyz[0], [want[0] + 1, want[1] + 2, 10 * np.sin(0.05) + 3], atol=1e-5)
    assert ch.tolist() == [[0.5, pytest.approx(0.1), -1.0]] and (rows[0], cols[0]) == (1, 2)
    # The writer's binning puts that point back into the same pixel.
    r, c, inside = pixel_of(xyz - E[:3, 3], incl, 4, 0.0)
    assert (r[0], c[0], inside[0]) == (1, 2, True)
    rank, _ = bin_points(np.array([1, 1, 0]), np.array([2, 2, 2]), np.array([5.0, 3.0, 1.0]), 4, 4)
    assert rank.tolist() == [1, 0, 0]
