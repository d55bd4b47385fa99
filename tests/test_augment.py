"""Augmentation: world transforms recorded for projection, unseen-only GT sampling and
per-object noise that never contradict the image, the GT database, deterministic order."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from trainkit import micro_cache, micro_preset

from aydiv_cli.cache import FrameCache
from aydiv_cli.data.augment import Augmenter, GTSampler, object_noise, world_transform
from aydiv_cli.data.config import AugmentConfig, GTSamplingConfig, ObjectNoiseConfig
from aydiv_cli.data.dataset import EpochBatchSampler, TrainDataset
from aydiv_cli.data.gtdb import GTDatabase, ensure_database
from aydiv_cli.data.visibility import unseen_by_cameras
from aydiv_cli.depth.sparse import sparse_depth
from aydiv_cli.frames import Boxes, CameraImage, Frame
from aydiv_cli.geometry.boxes import box_corners, count_points_in_boxes
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.geometry.iou import bev_intersection
from aydiv_cli.model.batch import SampleBuilder, collate, global_transform
from aydiv_cli.model.projection import project_to_cameras
from aydiv_cli.preset import loader

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def micro(tmp_path_factory):
    preset = micro_preset(tmp_path_factory)
    cache = micro_cache(tmp_path_factory)
    loaded = loader.load(str(preset))
    return loaded, FrameCache(cache / "synth-micro" / "train")


def _box_samples(boxes: np.ndarray, n: int = 5, fill: float = 1.0) -> np.ndarray:
    """n^3 points spread over each box (`fill` 1: its corners included): (M * n^3, 3)."""
    t = np.linspace(-0.5, 0.5, n) * fill
    g = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    local = g[None] * boxes[:, None, 3:6]
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return (np.stack([x, y, local[..., 2]], -1) + boxes[:, None, :3]).reshape(-1, 3)


def _visible(points: np.ndarray, cam: CameraImage) -> np.ndarray:
    _, _, valid = project_points(
        torch.from_numpy(points), cam.K, cam.dist, cam.T_cam_from_ego, cam.width, cam.height
    )
    return valid.numpy()


def _camera(dist=(0, 0, 0, 0, 0)) -> CameraImage:
    """A front camera like synth's: 90 deg, 256x128, 1.5 m ahead, 1.6 m up."""
    w, h, f = 256, 128, 128.0
    R = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float)  # ego -> OpenCV camera axes
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ np.array([1.5, 0.0, 1.6])
    K = [[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]
    return CameraImage("front", b"", "png", w, h, K, dist, T)


# -- visibility ---------------------------------------------------------------------------------


def test_unseen_rule_is_a_separating_plane_not_a_corner_test():
    cam = _camera()
    boxes = np.array([
        [10, 0, 0.8, 4, 2, 1.6, 0],  # ahead: seen
        [-10, 0, 0.8, 4, 2, 1.6, 0],  # behind: unseen
        [3, 15, 0.8, 4, 2, 1.6, 0],  # far to the left: unseen
        [12, 0, 0.8, 1, 60, 3, 0],  # a wall across the view, corners all outside the image
        [6, 5.0, 0.8, 4, 2, 1.6, 0.3],  # straddles the image border
    ])  # fmt: skip
    assert unseen_by_cameras(boxes, [cam]).tolist() == [False, True, True, False, False]
    corners = box_corners(torch.from_numpy(boxes[3:4])).numpy().reshape(-1, 3)
    assert not _visible(corners, cam).any()  # a corner test alone would call the wall unseen
    assert _visible(_box_samples(boxes[3:4], 9), cam).any()


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.25, 0.05, 0.001, -0.001, 0.0)])
def test_unseen_boxes_have_no_visible_point(dist):
    cam = _camera(dist)
    rng = np.random.default_rng(0)
    n = 600
    r, phi = rng.uniform(1, 40, n), rng.uniform(-math.pi, math.pi, n)
    boxes = np.c_[r * np.cos(phi), r * np.sin(phi), rng.uniform(-1, 3, n),
                  rng.uniform(0.5, 6, (n, 3)), rng.uniform(-math.pi, math.pi, n)]  # fmt: skip
    unseen = unseen_by_cameras(boxes, [cam])
    assert 0.4 < unseen.mean() < 0.95
    pts = _box_samples(boxes[unseen], 7)
    assert not _visible(pts, cam).any()
    # and boxes called seen mostly really show (the test is conservative, not blind)
    seen_pts = _box_samples(boxes[~unseen], 7).reshape((~unseen).sum(), -1, 3)
    shows = _visible(seen_pts.reshape(-1, 3), cam).reshape(len(seen_pts), -1).any(1)
    assert shows.mean() > 0.95


# -- world transforms ---------------------------------------------------------------------------


def test_world_augmentation_moves_points_and_boxes_together_and_projects_back(micro):
    loaded, cache = micro
    frame = cache[3]  # 8 labelled objects
    builder = SampleBuilder(loaded.preset.dataset.classes, loaded.preset.model, True, False)
    s = builder(frame)
    T = global_transform(rotation=0.6, flip_y=True, scale=1.04, translation=(0.5, -0.3, 0.1))
    a = s.augmented(T)
    assert np.allclose(a.T_aug_from_ego, T)
    before = count_points_in_boxes(torch.from_numpy(s.points[:, :3]).double(),
                                   torch.from_numpy(s.boxes))  # fmt: skip
    after = count_points_in_boxes(torch.from_numpy(a.points[:, :3]).double(),
                                  torch.from_numpy(a.boxes))  # fmt: skip
    assert before.sum() > 50 and torch.equal(before, after)
    # the boxes' corners went where the points went (a mirror permutes the corner order)
    c0 = box_corners(torch.from_numpy(s.boxes))  # (M, 8, 3)
    moved = c0 @ torch.from_numpy(T[:3, :3]).T + torch.from_numpy(T[:3, 3])
    c1 = box_corners(torch.from_numpy(a.boxes))
    assert float(torch.cdist(moved, c1).min(-1).values.max()) < 1e-6
    # and each corner projects to the same pixel before and after, through T_aug_from_ego
    c0, moved = c0.reshape(-1, 3), moved.reshape(-1, 3)
    cams = collate([a]).cameras
    uv1, _, vis1 = project_to_cameras(moved, torch.zeros(len(moved), dtype=torch.long), cams)
    w, h = s.image_size[0]
    uv0, _, vis0 = project_points(c0, s.K[0], s.dist[0], s.T_cam_from_ego[0], w, h)
    assert vis0.sum() > 8 and torch.equal(vis0, vis1[:, 0])
    assert torch.allclose(uv0[vis0], uv1[vis1[:, 0], 0].double(), atol=1e-4)


def test_world_transform_draws_within_the_configured_ranges():
    cfg = AugmentConfig().world
    flips, scales, yaws = [], [], []
    for i in range(200):
        T = world_transform(cfg, np.random.default_rng(i))
        A = T[:3, :3]
        det = np.linalg.det(A)
        scales.append(abs(det) ** (1 / 3))
        flips.append(det < 0)
        yaws.append(math.atan2(A[1, 0], A[0, 0]) if det > 0 else 0.0)
    assert 0.35 < np.mean(flips) < 0.65
    assert min(scales) >= 0.95 and max(scales) <= 1.05
    assert max(np.abs(yaws)) <= math.pi / 4 * 1.05 + 1e-9


# -- the ground-truth database and GT sampling --------------------------------------------------


def test_database_holds_each_object_with_its_points(micro):
    _, cache = micro
    db = ensure_database(cache)
    meta = json.loads((db.path / "meta.json").read_text())
    assert len(db) == meta["num_objects"] > 10 and set(db.label) <= {"VEHICLE", "PEDESTRIAN",
                                                                        "CYCLIST"}  # fmt: skip
    pts, owner = db.points_of(np.arange(len(db)))
    assert len(pts) == db.count.sum() == meta["num_points"]
    assert np.array_equal(np.bincount(owner), db.count)
    box = db.params[owner]  # every point lies in its own object's box
    d = pts[:, :3] - box[:, :3]
    c, s = np.cos(box[:, 6]), np.sin(box[:, 6])
    local = np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c, d[:, 2]], 1)
    assert np.all(np.abs(local) <= box[:, 3:6] / 2 + 1e-5)
    # a stale database (its split changed) is rebuilt; a current one is reused
    stamp = (db.path / "points.f32").stat().st_mtime_ns
    assert (ensure_database(cache).path / "points.f32").stat().st_mtime_ns == stamp
    meta["identity"] = "stale"
    (db.path / "meta.json").write_text(json.dumps(meta))
    again = ensure_database(cache)
    assert json.loads((again.path / "meta.json").read_text())["identity"] != "stale"
    assert not list(db.path.parent.glob(".*"))  # no temporary folders left


def test_gt_sampling_pastes_only_where_no_camera_looks(micro):
    loaded, cache = micro
    point_range = loaded.preset.model.voxel.point_range
    db = GTDatabase.open(ensure_database(cache).path)
    sampler = GTSampler(
        db,
        GTSamplingConfig(default_per_frame=12),
        ["VEHICLE", "PEDESTRIAN", "CYCLIST"],
        point_range,
    )
    total = 0
    for i in range(len(cache)):  # a loop over frames
        frame = cache[i]
        out, n = sampler(frame, np.random.default_rng(i))
        total += n
        m = len(frame.boxes)
        assert len(out.boxes) == m + n
        pasted = out.boxes.params[m:]
        cam = frame.cameras[0]
        # nothing the camera sees changed: the image and its LiDAR depth agree as before
        assert np.array_equal(sparse_depth(frame.points, cam), sparse_depth(out.points, cam))
        if n == 0:
            continue
        assert not _visible(_box_samples(pasted, 7), cam).any()
        assert np.all((pasted[:, 0] >= point_range[0]) & (pasted[:, 0] <= point_range[3]))
        assert np.all(np.abs(pasted[:, 1]) <= point_range[4])
        # no BEV overlap with any box, distractors included, nor between pasted boxes
        inter = bev_intersection(torch.from_numpy(pasted), torch.from_numpy(out.boxes.params))
        inter[torch.arange(n), m + torch.arange(n)] = 0
        assert float(inter.max()) < 1e-9
        # each pasted box holds exactly the pasted object's points (the frame's were removed)
        inside = count_points_in_boxes(torch.from_numpy(out.points[:, :3]).double(),
                                       torch.from_numpy(pasted)).numpy()  # fmt: skip
        assert np.array_equal(inside, out.boxes.num_points[m:])
        assert set(out.boxes.label[m:]) <= {"VEHICLE", "PEDESTRIAN", "CYCLIST"}
    assert total >= 8  # the unseen sides of the BEV range have room


# -- per-object noise ----------------------------------------------------------------------------


def _scene() -> Frame:
    rng = np.random.default_rng(1)
    boxes = np.array([
        [10, 0, 0.8, 4.2, 1.9, 1.6, 0.1],  # seen: must stay
        [4, 14, 0.8, 4.2, 1.9, 1.6, 0.5],  # unseen (left): may move
        [2, -12, 0.9, 0.9, 0.9, 1.8, 0.0],  # unseen (right): may move
        [6, -16, 0.6, 1.0, 1.0, 1.2, 0.0],  # unseen distractor (no label): stays
    ])  # fmt: skip
    pts = [_box_samples(boxes, 6, fill=0.9) + rng.normal(0, 0.005, (4 * 216, 3))]
    g = np.stack(np.meshgrid(np.arange(0, 30, 0.5), np.arange(-25, 25, 0.5)), -1).reshape(-1, 2)
    pts.append(np.c_[g, np.full(len(g), -0.05)])  # ground just below the boxes' bottoms
    pts = np.concatenate(pts)
    pts = np.c_[pts, rng.uniform(0, 1, len(pts))].astype(np.float32)
    b = Boxes(boxes, ["VEHICLE", "VEHICLE", "PEDESTRIAN", None], ["car", "car", "ped", "post"],
              [0, 0, 0, 0], [0, 0, 0, 0], ["a", "b", "c", "d"])  # fmt: skip
    return Frame("s/1", "s", 1, np.eye(4), pts, cameras=[_camera()], boxes=b)


def test_object_noise_moves_only_unseen_labelled_objects_with_their_points():
    frame = _scene()
    point_range = (0.0, -25.6, -1.0, 32.0, 25.6, 3.0)
    cam = frame.cameras[0]
    moved_any = 0
    for seed in range(6):
        out, n = object_noise(frame, ObjectNoiseConfig(), point_range, np.random.default_rng(seed))
        old, new = frame.boxes.params, out.boxes.params
        assert np.array_equal(old[[0, 3]], new[[0, 3]])  # seen / unlabelled: untouched
        moved = ~np.all(np.isclose(old, new), 1)
        assert moved.sum() == n
        moved_any += n
        assert np.array_equal(sparse_depth(frame.points, cam), sparse_depth(out.points, cam))
        assert unseen_by_cameras(new[moved], [cam]).all()
        before = count_points_in_boxes(torch.from_numpy(frame.points[:, :3]).double(),
                                       torch.from_numpy(old)).numpy()  # fmt: skip
        after = count_points_in_boxes(torch.from_numpy(out.points[:, :3]).double(),
                                      torch.from_numpy(new)).numpy()  # fmt: skip
        assert np.array_equal(before[moved], after[moved])
        inter = bev_intersection(torch.from_numpy(new), torch.from_numpy(new))
        inter.fill_diagonal_(0)
        assert float(inter.max()) < 1e-9
    assert moved_any >= 6


def test_seen_objects_are_never_moved_by_noise_or_covered_by_pastes(micro):
    loaded, cache = micro
    frame = cache[3]
    seen = ~unseen_by_cameras(frame.boxes.params, frame.cameras)
    out, _ = object_noise(replace(frame), ObjectNoiseConfig(), (0, -25.6, -1, 32, 25.6, 3),
                          np.random.default_rng(0))  # fmt: skip
    assert seen.sum() >= 3
    assert np.array_equal(out.boxes.params[seen], frame.boxes.params[seen])


# -- deterministic data ---------------------------------------------------------------------------


def test_items_are_deterministic_per_seed_epoch_index(micro):
    loaded, cache = micro
    p = loaded.preset
    db = ensure_database(cache)
    aug = Augmenter(p.augment, p.dataset.classes, p.model.voxel.point_range, db)
    builder = SampleBuilder(p.dataset.classes, p.model, False, False)
    ds = TrainDataset(cache, builder, aug, 0, p.model.voxel.point_range)
    a, b, c = ds[(0, 3)], ds[(0, 3)], ds[(1, 3)]
    assert np.array_equal(a.points, b.points) and np.array_equal(a.T_aug_from_ego, b.T_aug_from_ego)
    assert not np.array_equal(a.T_aug_from_ego, c.T_aug_from_ego)
    other = TrainDataset(cache, builder, aug, 7, p.model.voxel.point_range)[(0, 3)]
    assert not np.array_equal(a.T_aug_from_ego, other.T_aug_from_ego)


def test_sampler_slices_are_disjoint_and_independent_of_the_world_size():
    one = list(EpochBatchSampler(10, 4, seed=3, epoch=2))
    two = [list(EpochBatchSampler(10, 4, seed=3, epoch=2, rank=r, world=2)) for r in (0, 1)]
    assert len(one) == 2 and all(len(b) == 4 for b in one)  # the incomplete batch is dropped
    for step, batch in enumerate(one):
        r0, r1 = two[0][step], two[1][step]
        assert r0 + r1 == batch and not set(r0) & set(r1)
    assert {e for b in one for e, _ in b} == {2}
    assert list(EpochBatchSampler(10, 4, seed=3, epoch=2, start=1)) == one[1:]
    assert list(EpochBatchSampler(10, 4, seed=3, epoch=3)) != one
    with pytest.raises(ValueError, match="does not divide"):
        EpochBatchSampler(10, 3, 0, 0, world=2)
