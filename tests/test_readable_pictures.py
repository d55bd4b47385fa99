"""Pictures people can read: camera images enlarged with class / score labels, the score
threshold written on the picture, depth panels with a colour bar in metres, PR curves with
AP in the legend, the ablation chart with its reference row marked."""

from __future__ import annotations

import numpy as np
import pytest
from aydiv_stages.metrics.av2 import Av2Metric
from aydiv_stages.metrics.kitti import KittiConfig, KittiMetric
from test_metrics_av2 import RV, worked_example
from test_metrics_kitti import EASY, scene

from aydiv_cli.contracts.metric import Curve
from aydiv_cli.depth.viz import depth_picture
from aydiv_cli.depth_colours import colour_bar, depth_bgr
from aydiv_cli.frames import CameraImage
from aydiv_cli.metrics.plots import COLOURS, MARK_COLOUR, TOP, render, render_bars
from aydiv_cli.viz import GT_COLOUR, bev_picture, camera_picture, camera_scale, class_colour

LABEL_BOX = (25, 25, 25)  # the dark box behind every text label


def pixels(img, colour) -> np.ndarray:
    return (img.reshape(-1, 3) == colour).all(1).reshape(img.shape[:2])


def camera(width=200, height=100) -> CameraImage:
    """A forward camera 1.5 m above the ego origin, grey image."""
    import cv2

    T = np.array([[0, -1, 0, 0], [0, 0, -1, 1.5], [1, 0, 0, 0], [0, 0, 0, 1]], float)
    K = np.array([[100, 0, width / 2], [0, 100, height / 2], [0, 0, 1]], float)
    png = cv2.imencode(".png", np.full((height, width, 3), 120, np.uint8))[1].tobytes()
    return CameraImage("front", png, "png", width, height, K, np.zeros(5), T)


BOX = np.array([[10.0, 0.0, -0.5, 4.0, 2.0, 1.6, 0.0]])


def test_camera_picture_enlarged_with_labels_and_threshold():
    cam = camera()
    assert camera_scale(200) == 6 and camera_scale(1024) == 1 and camera_scale(1600) == 1
    gt_only = camera_picture(cam, BOX, None, None, None, ["car"], gt_names=["car"])
    assert gt_only.shape == (600, 1200, 3)
    assert pixels(gt_only, GT_COLOUR).sum() > 500  # the box, drawn at the enlarged size
    label = pixels(gt_only, LABEL_BOX)
    assert label.sum() > 200  # "car" on its dark box, at the box's top-left
    rows, cols = np.nonzero(label)
    assert rows.min() > 0 and cols.min() < 600  # left half: the box's left side
    assert not label[:30, -260:].any()  # no threshold note without predictions
    pred = camera_picture(cam, BOX, BOX + [0, 0.3, 0, 0, 0, 0, 0], [0], [0.87], ["car"],
                          min_score=0.5, gt_names=["car"])  # fmt: skip
    assert (pred[:30, -300:] >= 200).all(-1).sum() > 30  # the threshold note's text
    hidden = camera_picture(cam, BOX, BOX, [0], [0.3], ["car"], min_score=0.5)
    assert not (np.abs(hidden.astype(int) - class_colour(0)).max(-1) < 30).any()


def test_camera_picture_lidar_by_depth_with_colour_bar():
    cam = camera()
    near = np.c_[np.full(50, 5.0), np.linspace(-1, 1, 50), np.zeros(50)]
    far = np.c_[np.full(50, 60.0), np.linspace(-8, 8, 50), np.zeros(50)]
    pic = camera_picture(cam, np.zeros((0, 7)), None, None, None, [], points=np.r_[near, far])
    assert pic.shape == (600 + 44, 1200, 3)
    img = pic[:600]
    assert pixels(img, depth_bgr(np.array([5.0]), 80.0)[0]).sum() >= 50 * 4  # 2x2 dots
    assert pixels(img, depth_bgr(np.array([60.0]), 80.0)[0]).sum() >= 50 * 4
    assert np.array_equal(pic[600:], colour_bar(1200, 80.0))


def test_colour_bar_reads_in_metres():
    bar = colour_bar(880, 80.0)
    row = bar[10, 80:856]  # the ramp: near (left) to far (right)
    assert np.array_equal(row[0], depth_bgr(np.array([1e-6]), 80.0)[0])
    assert np.array_equal(row[-1], depth_bgr(np.array([80.0]), 80.0)[0])
    ticks = np.nonzero((bar[4 + 14 + 2] == 0).all(-1))[0]  # tick marks under the ramp
    assert len(ticks) == 9  # 0, 10, ..., 80 m


def test_bev_threshold_note_and_labels():
    args = (np.zeros((0, 4)), [0, -20, -2, 40, 20, 4], BOX)
    plain = bev_picture(*args, None, None, None, ["car"], 400, gt_names=["car"])
    pred = bev_picture(*args, BOX, np.array([0]), np.array([0.9]), ["car"], 400)
    assert plain.shape == pred.shape == (400, 400, 3)

    def note(img):  # light text in the top-right corner
        return int((img[:24, -220:] >= 200).all(-1).sum())

    assert note(plain) == 0 and note(pred) > 30  # "predictions: score >= 0.30"
    assert pixels(plain, LABEL_BOX).sum() > 30  # the GT's class name


def test_depth_panels_enlarged_with_colour_bar():
    sparse = np.zeros((64, 128), np.float32)
    sparse[::8, ::8] = 20.0
    dense = np.linspace(1, 70, 64 * 128, dtype=np.float32).reshape(64, 128)
    img = np.full((64, 128, 3), 90, np.uint8)
    pic = depth_picture(img, sparse, dense, None, 80.0, "ip_basic")
    k = 4  # two 128-px cells reach 1024 px
    assert pic.shape == (2 * 64 * k + 44, 2 * 128 * k, 3)
    assert np.array_equal(pic[-44:], colour_bar(1024, 80.0))
    wide = depth_picture(None, np.zeros((300, 600)), np.ones((300, 600)), None, 80.0, "none")
    assert wide.shape == (600 + 44, 1200, 3)  # already wide enough: not enlarged


def legend_left(img) -> int:
    """Where the legend box's top border (row TOP + 4) starts."""
    return int(np.nonzero(pixels(img[TOP + 4 : TOP + 5], (160, 160, 160)).any(0))[0].min())


def test_pr_curve_legend_carries_ap():
    r = np.linspace(0, 1, 20)
    plain = Curve("t", {"P L1": r}, {"P L1": 1 - r})
    with_ap = Curve("t", {"P L1": r}, {"P L1": 1 - r}, {"P L1": "APH 0.712"})
    assert legend_left(render(with_ap)) < legend_left(render(plain)) - 60  # longer text


def test_metric_stages_put_their_ap_in_the_curves():
    gt, dt = worked_example()
    res = Av2Metric(Av2Metric.Config(categories=[RV])).evaluate(gt, dt)
    ap = res.details["ap_per_threshold"][RV]
    assert res.curves[f"av2_{RV}"].ap == {t: f"AP {v:.3f}" for t, v in ap.items()}
    gt = scene([("f", "car", 15, 0, 60, EASY), ("f", "car", 30, 5, 60, EASY)], True)
    pred = scene([("f", "car", 15, 0, 60, 0.9)], False)
    res = KittiMetric(KittiConfig(classes={"car": "Car"})).evaluate(gt, pred)
    curve = res.curves["kitti_Car_3d"]
    assert curve.ap["moderate"] == f"AP {res.metrics['Car_3d']['moderate_R40']:.2f} %"
    assert set(curve.ap) == set(curve.precision)


def test_waymo_curves_ap_and_aph(tmp_path):
    from aydiv_cli.cache import FrameCache
    from aydiv_cli.console import Output
    from aydiv_cli.convert import convert_split
    from aydiv_cli.evaluate import evaluate_cache, gt_from_cache
    from aydiv_cli.predictions import BoxTable
    from aydiv_cli.preset import loader

    loaded = loader.load("synth-tiny")
    convert_split(loaded, tmp_path, "val", Output(json_mode=True))
    cache = tmp_path / "synth-tiny" / "val"
    gt = gt_from_cache(FrameCache(cache))
    keep = np.array([lb is not None for lb in gt.label]) & (gt.num_points > 0)
    params = gt.params[keep].copy()
    params[:, 6] += np.pi  # backwards: the same IoU (AP 1), heading accuracy 0 (APH 0)
    pred = BoxTable(gt.frame_id[keep], gt.label[keep], params, score=np.full(keep.sum(), 0.9))
    res = evaluate_cache(loaded, cache, pred)
    key = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2"
    ap = res.curves["waymo_VEHICLE"].ap
    assert ap["P L2"] == f"AP {res.metrics[key]['AP']:.3f}"
    assert ap["P_H L2"] == f"APH {res.metrics[key]['APH']:.3f}"
    assert (ap["P L2"], ap["P_H L2"]) == ("AP 1.000", "APH 0.000")


@pytest.mark.parametrize("marked", [0, 2])
def test_ablation_bars_mark_the_reference_group(marked):
    values = np.array([[40.0, 30.0], [35.0, 20.0], [38.0, 25.0]])
    img = render_bars("APH", ["full", "no_sffa", "no_vga"], ["VEH", "PED"], values, marked=marked)
    band = pixels(img, MARK_COLOUR)
    lo, hi = np.nonzero(band.any(0))[0][[0, -1]]
    assert band.sum() > 10_000  # a shaded band behind the marked group's bars only
    bar_cols = np.nonzero(pixels(img[TOP + 30 :], COLOURS[0]).any(0))[0]  # series 0's bars
    runs = np.split(bar_cols, np.nonzero(np.diff(bar_cols) > 1)[0] + 1)
    assert len(runs) == 3
    for g, run in enumerate(runs):
        assert (lo <= run.min() and run.max() <= hi) == (g == marked)
    plain = render_bars("APH", ["full", "no_sffa", "no_vga"], ["VEH", "PED"], values)
    assert not pixels(plain, MARK_COLOUR).any()  # ... only on the marked group


def test_ablation_chart_marks_the_matrix_reference():
    from aydiv_cli.ablate.report import chart

    class Columns:  # what chart reads of the report's columns
        metric, what, scale = "waymo", "APH L2", 100
        all = [type("C", (), {"key": "m", "label": "mAPH_L2"})()]

    agg = {"m": {"mean": 0.5, "std": 0.0, "n": 1}}
    doc = {
        "rows": [{"name": n, "aggregate": agg} for n in ("no_vga", "full")],
        "seeds": 1,
        "matrix": {"reference": "full"},
    }
    band = np.nonzero(pixels(chart(doc, Columns), MARK_COLOUR).any(0))[0]
    assert band.min() > 300  # the second group, "full", is the marked one
