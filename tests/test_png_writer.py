"""One PNG writer for every picture: OpenCV's default bytes, atomic, one error naming the file."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from test_readable_pictures import BOX, camera

from aydiv_cli import png, viz
from aydiv_cli.contracts.metric import Curve
from aydiv_cli.depth import evaluate as depth_evaluate
from aydiv_cli.depth import viz as depth_viz
from aydiv_cli.errors import DataError
from aydiv_cli.frames import Boxes, Frame
from aydiv_cli.metrics import breakdown_report, plots


def _encoded(img: np.ndarray) -> bytes:
    return cv2.imencode(".png", img)[1].tobytes()


@pytest.mark.parametrize(
    "img",
    [
        np.arange(5 * 7 * 3, dtype=np.uint8).reshape(5, 7, 3),  # BGR
        np.arange(35, dtype=np.uint8).reshape(5, 7),  # grey
        np.full((3, 4, 4), 200, np.uint8),  # BGRA
        (np.arange(12, dtype=np.uint16) * 5000).reshape(3, 4),  # 16-bit grey
    ],
)
def test_writes_opencvs_default_png_bytes_and_returns_the_path(tmp_path, img):
    path = tmp_path / "sub" / "a.png"
    assert png.write_png(path, img) == path
    assert path.read_bytes() == _encoded(img)
    decoded = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(decoded, img)
    assert [p.name for p in path.parent.iterdir()] == ["a.png"]  # no temporary left


@pytest.mark.parametrize("shape", [(0, 0, 3), (4, 4, 2), (4, 4, 5)])
def test_a_picture_opencv_cannot_encode_is_one_error_naming_the_file(tmp_path, shape):
    path = tmp_path / "pictures" / "frame_bev.png"
    with pytest.raises(DataError) as err:
        png.write_png(path, np.zeros(shape, np.uint8))
    shown = "x".join(map(str, shape))
    assert str(err.value) == f"{path}: cannot encode a {shown} picture as PNG"
    assert not path.parent.exists() or not list(path.parent.iterdir())  # nothing written


def test_every_picture_writer_uses_the_one_function():
    users = [viz, plots, breakdown_report, depth_evaluate]
    assert all(m.write_png is png.write_png for m in users)
    assert not hasattr(depth_viz, "write_picture")


def test_frame_pictures_and_pr_curves_keep_their_bytes(tmp_path):
    cam = camera()
    frame = Frame("seg/1", "seg", 1, np.eye(4), np.zeros((0, 4), np.float32), cameras=[cam],
                  boxes=Boxes(BOX, ["car"], ["car"], [10], [1], ["a"]))  # fmt: skip
    cfg = SimpleNamespace(bev_pixels=200, ring_every=10.0, min_score=0.3)
    pred = (BOX + [0, 0.3, 0, 0, 0, 0, 0], np.array([0]), np.array([0.8]))
    paths = viz.write_frame_pictures(tmp_path, frame, [-40, -40, -3, 40, 40, 3], *pred,
                                     ["car"], cfg)  # fmt: skip
    assert [p.name for p in paths] == ["seg_1_bev.png", "seg_1_front.png"]
    cam_pic = viz.camera_picture(cam, BOX, *pred, ["car"], 0.3)
    assert paths[1].read_bytes() == _encoded(cam_pic)
    r = np.linspace(0, 1, 20)
    curve = Curve("car L1", {"P": r}, {"P": 1 - r**2}, {"P": "AP 0.67"})
    (written,) = plots.write_plots({"car L1": curve}, tmp_path)
    assert written.name == "pr_car_L1.png" and written.read_bytes() == _encoded(plots.render(curve))
