"""3D weighted box fusion and NMS merging (boxfusion.py) on constructed boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aydiv_cli.boxfusion import MergeConfig, fuse_tables, parse_merge_iou
from aydiv_cli.errors import UsageError
from aydiv_cli.predictions import BoxTable

CAR = [4.5, 2.0, 1.6]


def table(rows, labels=None, frame="f0") -> BoxTable:
    """rows: (x, y, yaw, score) of cars of one frame, or full 8-value rows."""
    rows = [r if len(r) == 8 else [r[0], r[1], 0.8, *CAR, r[2], r[3]] for r in rows]
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    labels = labels or ["VEHICLE"] * len(a)
    return BoxTable(np.full(len(a), frame, object), np.array(labels, object), a[:, :7],
                    score=a[:, 7])  # fmt: skip


def by_x(t: BoxTable) -> BoxTable:
    return t.select(np.argsort(t.params[:, 0], kind="stable"))


def test_identical_files_give_back_the_same_boxes_and_scores():
    a = table([(10.0, 2.0, 0.3, 0.9), (25.0, -4.0, -1.2, 0.6), (10.5, 9.0, 2.0, 0.4)],
              ["VEHICLE", "VEHICLE", "PEDESTRIAN"])  # fmt: skip
    for method in ("wbf", "nms"):
        m = by_x(fuse_tables([a, a, a], [1, 1, 1], MergeConfig(method=method)))
        ref = by_x(a)
        assert len(m) == 3
        np.testing.assert_allclose(m.params, ref.params, atol=1e-9)
        np.testing.assert_allclose(m.score, ref.score, atol=1e-12)
        assert m.label.tolist() == ref.label.tolist()


def test_shifted_by_plus_and_minus_d_fuse_at_the_midpoint():
    d = np.array([0.3, -0.1])
    a = table([(10.0 + d[0], 3.0 + d[1], 0.05, 0.8)])
    b = table([(10.0 - d[0], 3.0 - d[1], 0.05, 0.8)])
    m = fuse_tables([a, b], [1, 1], MergeConfig())
    assert len(m) == 1
    np.testing.assert_allclose(m.params[0], [10.0, 3.0, 0.8, *CAR, 0.05], atol=1e-12)
    assert m.score[0] == pytest.approx(0.8)


def test_centre_is_score_weighted():
    a = table([(10.0, 0.0, 0.0, 0.9)])
    b = table([(11.0, 0.0, 0.0, 0.3)])
    m = fuse_tables([a, b], [1, 1], MergeConfig())
    assert m.params[0, 0] == pytest.approx(10.25)  # (0.9*10 + 0.3*11) / 1.2
    assert m.score[0] == pytest.approx(0.6)  # mean score, both sources voted


def test_headings_near_plus_and_minus_pi_fuse_near_pi():
    a = table([(10.0, 0.0, math.pi - 0.05, 0.8)])
    b = table([(10.0, 0.0, -math.pi + 0.03, 0.8)])
    m = fuse_tables([a, b], [1, 1], MergeConfig())
    assert len(m) == 1
    assert abs(abs(m.params[0, 6]) - (math.pi - 0.01)) < 1e-9  # not near 0


def test_a_box_flipped_by_pi_fuses_keeping_the_leaders_direction():
    lead = table([(10.0, 0.0, 0.4, 0.9)])
    back = table([(10.0, 0.0, 0.2 + math.pi, 0.3)])  # the same box seen back to front
    m = fuse_tables([lead, back], [1, 1], MergeConfig())
    assert len(m) == 1
    expected = 0.4 + math.atan2(0.3 * math.sin(-0.2), 0.9 + 0.3 * math.cos(-0.2))
    assert m.params[0, 6] == pytest.approx(expected, abs=1e-12)  # 0.35, not 0.35 + pi


def test_different_classes_never_fuse():
    a = table([(10.0, 0.0, 0.0, 0.9)], ["VEHICLE"])
    b = table([(10.0, 0.0, 0.0, 0.9)], ["CYCLIST"])
    for method in ("wbf", "nms"):
        m = fuse_tables([a, b], [1, 1], MergeConfig(method=method))
        assert sorted(m.label.tolist()) == ["CYCLIST", "VEHICLE"]


def test_boxes_of_different_frames_never_fuse():
    a = table([(10.0, 0.0, 0.0, 0.9)], frame="f0")
    b = table([(10.0, 0.0, 0.0, 0.9)], frame="f1")
    m = fuse_tables([a, b], [1, 1], MergeConfig())
    assert sorted(m.frame_id.tolist()) == ["f0", "f1"] and m.frames == ("f0", "f1")


def test_an_unmatched_box_keeps_its_place_with_its_score_scaled():
    a = table([(10.0, 0.0, 0.0, 0.9), (30.0, 8.0, 1.0, 0.7)])
    b = table([(10.1, 0.0, 0.0, 0.5)])
    m = by_x(fuse_tables([a, b], [2, 1], MergeConfig()))
    assert len(m) == 2
    np.testing.assert_allclose(m.params[1], a.params[1], atol=0)
    assert m.score[1] == pytest.approx(0.7 * 2 / 3)  # only A (weight 2 of 3) voted
    assert m.score[0] == pytest.approx((2 * 0.9 + 0.5) / 3)  # weighted mean x share 1
    m = by_x(fuse_tables([a, b], [1, 1], MergeConfig()))
    assert m.score[1] == pytest.approx(0.35)  # one of two equal sources: half the score


def test_two_boxes_of_one_source_in_a_cluster_count_it_once():
    a = table([(10.0, 0.0, 0.0, 0.8), (10.3, 0.0, 0.0, 0.6)])
    b = table([(40.0, 0.0, 0.0, 0.5)])
    m = by_x(fuse_tables([a, b], [1, 1], MergeConfig()))
    assert len(m) == 2
    assert m.score[0] == pytest.approx(0.7 * 0.5)  # mean 0.7, one source of two


def test_merge_iou_per_class_decides_who_fuses():
    a = table([(10.0, 0.0, 0.0, 0.9)])
    b = table([(11.5, 0.0, 0.0, 0.9)])  # BEV IoU (3.0 x 2) / (2 x 9 - 6) = 0.5
    assert len(fuse_tables([a, b], [1, 1], MergeConfig(iou=0.55))) == 2
    cfg = parse_merge_iou("VEHICLE=0.45", MergeConfig())
    assert cfg.threshold("VEHICLE") == 0.45 and cfg.threshold("CYCLIST") == 0.55
    assert len(fuse_tables([a, b], [1, 1], cfg)) == 1
    nms = fuse_tables([a, b], [1, 1], cfg.model_copy(update={"method": "nms"}))
    assert len(nms) == 1 and nms.params[0, 0] in (10.0, 11.5)


def test_nms_scales_by_weight_and_keeps_the_best():
    a = table([(10.0, 0.0, 0.0, 0.6)])
    b = table([(10.2, 0.0, 0.0, 0.5)])
    m = fuse_tables([a, b], [1, 2], MergeConfig(method="nms"))
    assert len(m) == 1 and m.params[0, 0] == 10.2 and m.score[0] == pytest.approx(0.5)


def test_one_source_is_returned_unchanged():
    a = table([(10.0, 0.0, 0.0, 0.8), (10.3, 0.0, 0.0, 0.6)])
    m = fuse_tables([a], [1], MergeConfig())
    np.testing.assert_array_equal(m.params, a.params)


@pytest.mark.parametrize("text", ["1.5", "VEHICLE=", "=0.5", "x", "0"])
def test_bad_merge_iou(text):
    with pytest.raises(UsageError, match="--merge-iou"):
        parse_merge_iou(text, MergeConfig())
