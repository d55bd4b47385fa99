"""The synthetic world: geometry checked against an independent brute-force ray caster.

The reference here intersects every ray with every box face plane (not the slab method the
module uses) and with the ground, so agreement is evidence, not a tautology.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pydantic
import pytest
import shapely

from aydiv_cli import registry
from aydiv_cli.cache.schema import frames_to_batch, table_to_frames
from aydiv_cli.depthmap import MAX_DEPTH, decode_depth_png
from aydiv_cli.preset import loader
from aydiv_cli.synth import SynthConfig, SynthWorld
from aydiv_cli.synth.config import LidarConfig
from aydiv_cli.synth.lidar import scan
from aydiv_cli.synth.render import CameraModel, render
from aydiv_cli.synth.scene import CATEGORIES, DEFAULT_LABELS, sample_scene, scene_from_boxes

SMALL = {
    "seed": 7,
    "frames": {"train": 5, "val": 2},
    "frames_per_shard": 2,
    "world": {
        "range_m": 30.0,
        "objects": {"car": 5, "pedestrian": 4, "cyclist": 2},
        "distractors": {"container": 1, "post": 1, "barrier": 1},
    },
    "lidar": {
        "beams": 32,
        "azimuth_steps": 512,
        "max_range": 35.0,
        "range_noise": 0.03,
        "dropout": 0.05,
    },
    "cameras": [{"name": "front", "width": 192, "height": 96, "hfov_deg": 90.0}],
}
DISTRACTORS = {"container", "post", "mailbox", "barrier"}


def small_config(**changes) -> SynthConfig:
    raw = {**SMALL, **changes}
    return SynthConfig.model_validate(raw)


@pytest.fixture(scope="module")
def world() -> SynthWorld:
    return SynthWorld(small_config())


@pytest.fixture(scope="module")
def samples(world):
    return [world.sample("train", i) for i in range(3)]


# -- independent reference -----------------------------------------------------------------


def to_local(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Points (N, 3) in each box frame: (N, M, 3)."""
    d = p[:, None, :] - boxes[None, :, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)


def ref_cast(origin: np.ndarray, dirs: np.ndarray, boxes: np.ndarray):
    """Nearest hit t (R,) along `origin + t d` and what was hit (box index, -1 ground, -2 none),
    by intersecting the 6 face planes of every box and keeping hits inside the face."""
    R = len(dirs)
    best = np.full(R, np.inf)
    what = np.full(R, -2)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.inf)
    best = np.where(np.isfinite(tg), tg, best)
    what = np.where(np.isfinite(tg), -1, what)
    if len(boxes) == 0:
        return best, what
    o = to_local(origin[None], boxes)[0]  # (M, 3)
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    d = np.stack(
        [
            c[None] * dirs[:, :1] + s[None] * dirs[:, 1:2],
            -s[None] * dirs[:, :1] + c[None] * dirs[:, 1:2],
            np.broadcast_to(dirs[:, 2:3], (R, len(boxes))),
        ],
        -1,
    )  # (R, M, 3)
    half = boxes[:, 3:6] / 2
    tb = np.full((R, len(boxes)), np.inf)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (sign * half[None, :, axis] - o[None, :, axis]) / d[..., axis]
            q = o[None] + t[..., None] * d
            inside = np.ones_like(t, bool)
            for other in range(3):
                if other != axis:
                    inside &= np.abs(q[..., other]) <= half[None, :, other] + 1e-9
            tb = np.where(inside & (t > 0) & (t < tb), t, tb)
    k = tb.argmin(1)
    tk = tb[np.arange(R), k]
    closer = tk < best
    return np.where(closer, tk, best), np.where(closer, k, what)


def surface_distance(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance (N,) of points to the nearest surface: the ground z = 0 or a box's boundary."""
    dist = np.abs(p[:, 2])
    if len(boxes):
        q = np.abs(to_local(p, boxes))
        h = boxes[None, :, 3:6] / 2
        outside = np.linalg.norm(np.maximum(q - h, 0), axis=-1)
        inside = (h - q).min(-1)
        d_box = np.where((q <= h).all(-1), inside, outside)
        dist = np.minimum(dist, d_box.min(1))
    return dist


def pixel_rays_ego(model: CameraModel) -> np.ndarray:
    K, T = model.K, model.T_cam_from_ego
    v, u = np.mgrid[0 : model.height, 0 : model.width]
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    return d_cam.reshape(-1, 3) @ T[:3, :3]  # R_ego_from_cam = R_cam_from_ego^T


def ego_origin(model: CameraModel) -> np.ndarray:
    T = model.T_cam_from_ego
    return -T[:3, :3].T @ T[:3, 3]


# -- LiDAR -----------------------------------------------------------------------------------


def test_noise_free_points_lie_exactly_on_surfaces():
    world = SynthWorld(small_config(lidar={**SMALL["lidar"], "range_noise": 0.0}))
    for i in range(2):
        s = world.sample("train", i)
        p = s.lidar.points[:, :3].astype(np.float64)
        assert len(p) > 5000
        d = surface_distance(p, s.scene.boxes)
        assert d.max() < 1e-4  # float32 rounding only
        assert (s.lidar.hit_box >= 0).sum() > 200  # objects are hit, not only ground


def test_noisy_points_within_range_noise_of_a_surface(samples):
    sigma = SMALL["lidar"]["range_noise"]
    residuals = []
    for s in samples:
        p = s.lidar.points[:, :3].astype(np.float64)
        # Noise is along the ray, so moving a surface point by e along it leaves it within |e|
        # of that surface: distance to the nearest surface <= |e| <= 6 sigma.
        assert surface_distance(p, s.scene.boxes).max() <= 6 * sigma
        # Re-cast the point's own ray independently: measured - true range is the noise.
        o = s.lidar.origin
        r = np.linalg.norm(p - o, axis=1)
        t, _ = ref_cast(o, (p - o) / r[:, None], s.scene.boxes)
        residuals.append(r - t)
    res = np.concatenate(residuals)
    assert np.mean(np.abs(res) <= 6 * sigma) > 0.999
    ok = res[np.abs(res) <= 6 * sigma]
    assert abs(ok.std() / sigma - 1) < 0.05
    assert abs(ok.mean()) < 5 * sigma / np.sqrt(len(ok))


def test_lidar_hits_match_reference_and_dropout(samples):
    s = samples[0]
    cfg = SMALL["lidar"]
    o, d = s.lidar.origin, s.lidar.directions
    t, what = ref_cast(o, d, s.scene.boxes)
    returns = t <= cfg["max_range"]
    # Points come from rays with a return; hit labels agree with the reference.
    assert returns[s.lidar.ray].all()
    agree = what[s.lidar.ray] == s.lidar.hit_box
    assert agree.all()
    np.testing.assert_allclose(s.lidar.true_range[agree], t[s.lidar.ray][agree], atol=1e-9)
    kept = len(s.lidar.ray) / returns.sum()
    n = returns.sum()
    assert abs(kept - (1 - cfg["dropout"])) < 4 * np.sqrt(cfg["dropout"] / n)
    assert s.lidar.points.dtype == np.float32
    inten = s.lidar.points[:, 3]
    assert inten.min() >= 0 and inten.max() <= 1
    # Objects are brighter than asphalt on average (reflectivity 0.15-0.7 vs 0.12).
    assert inten[s.lidar.hit_box >= 0].mean() > 1.5 * inten[s.lidar.hit_box < 0].mean()


def test_num_points_and_labels_match_independent_count(world, samples):
    for s in samples:
        b = world.boxes(s)
        p = s.lidar.points[:, :3].astype(np.float64)
        labels = b.params
        q = to_local(p, labels)
        inside = (np.abs(q) <= labels[None, :, 3:6] / 2).all(-1)
        np.testing.assert_array_equal(b.num_points, inside.sum(0))
        np.testing.assert_array_equal(b.difficulty, np.where(b.num_points <= 5, 2, 1))
        np.testing.assert_allclose(b.params[:, 2], b.params[:, 5] / 2)
        assert (b.params[:, 6] >= -np.pi).all() and (b.params[:, 6] < np.pi).all()
        assert len(set(b.track_id)) == len(b)
        for cat, lab in zip(b.category, b.label, strict=True):
            assert lab == DEFAULT_LABELS.get(cat)
    assert sum(world.boxes(s).num_points.sum() for s in samples) > 500


def test_label_boxes_enclose_the_returns_of_their_object(world, samples):
    m = world.label_margin
    assert m == pytest.approx(3 * world.config.lidar.range_noise)
    hits = inside_own = 0
    for s in samples:
        b = world.boxes(s)
        np.testing.assert_allclose(b.params[:, 3:5], s.scene.boxes[:, 3:5] + 2 * m)
        np.testing.assert_allclose(b.params[:, 5], s.scene.boxes[:, 5] + m)
        own = s.lidar.hit_box >= 0
        k = s.lidar.hit_box[own]
        q = to_local(s.lidar.points[own, :3].astype(np.float64), b.params)
        q = q[np.arange(len(k)), k]
        inside_own += (np.abs(q) <= b.params[k, 3:6] / 2).all(-1).sum()
        hits += len(k)
    assert hits > 500 and inside_own / hits > 0.99  # 3 sigma each side: ~99.7 %


# -- cameras ----------------------------------------------------------------------------------


def test_depth_gt_is_reference_z_depth(world, samples):
    frame = world.to_frame(samples[0], "seg", 0)
    cam = frame.cameras[0]
    model = world.camera_models[0]
    depth = decode_depth_png(cam.depth_gt)
    assert depth.shape == (cam.height, cam.width)
    o = ego_origin(model)
    t, what = ref_cast(o, pixel_rays_ego(model), samples[0].scene.boxes)
    hit = o + pixel_rays_ego(model) * np.where(np.isfinite(t), t, 0)[:, None]
    z = (hit @ cam.T_cam_from_ego[:3, :3].T + cam.T_cam_from_ego[:3, 3])[:, 2]
    z = np.where(np.isfinite(t) & (z <= MAX_DEPTH), z, 0.0).reshape(depth.shape)
    err = np.abs(depth - z)
    assert err.max() <= 0.5 / 256 + 1e-6  # rounding to the nearest 1/256 m
    assert (depth > 0).mean() > 0.3 and (depth == 0).mean() > 0.2  # ground and sky
    np.testing.assert_array_equal(samples[0].cameras[0].instance.reshape(-1), what)


def test_projected_centres_land_on_their_instance(world):
    inside = hits = 0
    for i in range(5):
        s = world.sample("val", i)
        cam = s.cameras[0]
        K, T = cam.model.K, cam.model.T_cam_from_ego
        c = s.scene.boxes[:, :3] @ T[:3, :3].T + T[:3, 3]
        front = c[:, 2] > 1.0
        u = np.rint(K[0, 0] * c[:, 0] / np.where(front, c[:, 2], 1) + K[0, 2]).astype(int)
        v = np.rint(K[1, 1] * c[:, 1] / np.where(front, c[:, 2], 1) + K[1, 2]).astype(int)
        ok = front & (u >= 0) & (u < cam.model.width) & (v >= 0) & (v < cam.model.height)
        k = np.flatnonzero(ok)
        seen = cam.instance[v[k], u[k]]
        # Independent visibility of the centre pixel: the reference cast of its ray.
        rays = pixel_rays_ego(cam.model).reshape(cam.model.height, cam.model.width, 3)
        _, what = ref_cast(ego_origin(cam.model), rays[v[k], u[k]], s.scene.boxes)
        np.testing.assert_array_equal(seen[what == k], k[what == k])
        inside += len(k)
        hits += int((seen == k).sum())
    assert inside >= 10
    assert hits / inside > 0.7


def hand_scene():
    boxes = [
        [12.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0],  # car straight ahead, rear face at x = 9.75
        [8.0, 3.0, 0.875, 0.8, 0.8, 1.75, 0.4],  # pedestrian front-left
        [20.0, -4.0, 0.85, 1.8, 0.7, 1.7, 1.2],  # cyclist front-right
        [16.0, -9.0, 0.8, 4.5, 1.9, 1.6, 0.0],  # container (vehicle-shaped distractor)
        [20.0, 0.0, 0.5, 0.3, 0.3, 1.0, 0.0],  # post hidden behind the car
    ]
    cats = ["car", "pedestrian", "cyclist", "container", "post"]
    return scene_from_boxes(np.array(boxes), cats, np.random.default_rng(1))


def test_hand_placed_scene_centres_depth_and_appearance():
    scene = hand_scene()
    cfg = small_config().cameras[0]
    model = CameraModel.from_config(cfg)
    cam = render(np.random.default_rng(0), scene, model, noise_sigma=0.0)
    K, T = model.K, model.T_cam_from_ego
    c = scene.boxes[:, :3] @ T[:3, :3].T + T[:3, 3]
    u = np.rint(K[0, 0] * c[:, 0] / c[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * c[:, 1] / c[:, 2] + K[1, 2]).astype(int)
    np.testing.assert_array_equal(cam.instance[v, u], [0, 1, 2, 3, 0])  # post occluded by car
    # Points on the car's rear face (ego x = 9.75; the camera at x = 1.5 looks along +x, so
    # their z-depth is 8.25 m): body colour low, the rear window band higher up, both
    # ambient-only shaded (the face looks away from the sun).
    face = np.array([[9.75, 0.1, 0.6], [9.75, 0.1, 1.2]]) @ T[:3, :3].T + T[:3, 3]
    fu = np.rint(K[0, 0] * face[:, 0] / face[:, 2] + K[0, 2]).astype(int)
    fv = np.rint(K[1, 1] * face[:, 1] / face[:, 2] + K[1, 2]).astype(int)
    np.testing.assert_array_equal(cam.instance[fv, fu], [0, 0])
    np.testing.assert_allclose(cam.depth[fv, fu], 8.25, atol=1e-9)
    expected = np.rint(np.stack([scene.color_a[0], scene.color_b[0]]) * 0.45)
    np.testing.assert_allclose(cam.rgb[fv, fu], expected, atol=1)
    # Appearance by class: vehicle pixels saturated, the look-alike container grey.
    rgb = cam.rgb.reshape(-1, 3).astype(float)
    inst = cam.instance.reshape(-1)
    sat = lambda m: (rgb[inst == m].max(1) - rgb[inst == m].min(1)).mean()  # noqa: E731
    assert sat(3) < 15 < sat(0)
    # LiDAR: the car is hit, the hidden post is not.
    sweep = scan(np.random.default_rng(0), scene, LidarConfig(beams=32, azimuth_steps=512))
    counts = np.bincount(sweep.hit_box[sweep.hit_box >= 0], minlength=5)
    assert counts[0] > 100 and counts[4] == 0


def test_awkward_boxes_match_reference_exactly():
    """Boxes across the LiDAR's +-pi azimuth seam, hugging the ego, and straddling the
    camera plane: candidate rectangles must stay conservative."""
    boxes = np.array(
        [
            [-10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.1],  # behind: spans azimuth +-pi
            [0.5, 3.4, 0.8, 4.5, 1.9, 1.6, 0.0],  # beside the ego, across the camera plane
            [3.6, -1.4, 0.875, 0.8, 0.8, 1.75, 0.7],  # just ahead and right, very close
            [-4.0, -6.0, 1.65, 8.5, 2.55, 3.3, 2.0],  # a truck taller than the LiDAR
        ]
    )
    scene = scene_from_boxes(boxes, ["car", "car", "pedestrian", "truck"])
    cfg = LidarConfig(beams=48, azimuth_steps=720, range_noise=0.0, dropout=0.0)
    sweep = scan(np.random.default_rng(0), scene, cfg)
    t, what = ref_cast(sweep.origin, sweep.directions, scene.boxes)
    np.testing.assert_array_equal(what[sweep.ray], sweep.hit_box)
    assert len(sweep.ray) == int((t <= cfg.max_range).sum())
    assert (np.bincount(sweep.hit_box[sweep.hit_box >= 0], minlength=4) > 50).all()
    for spec in ({"yaw_deg": 0.0}, {"yaw_deg": 60.0, "pitch_deg": 10.0}):
        model = CameraModel.from_config(small_config().cameras[0].model_copy(update=spec))
        cam = render(np.random.default_rng(0), scene, model, 0.0)
        _, ref = ref_cast(ego_origin(model), pixel_rays_ego(model), scene.boxes)
        np.testing.assert_array_equal(cam.instance.reshape(-1), ref)
    assert (cam.instance == 1).mean() > 0.1  # the straddling car fills much of the view


def test_multiple_cameras_and_calibration():
    cams = [
        {"name": "front_left", "width": 128, "height": 64, "yaw_deg": 40.0},
        {"name": "front_right", "width": 128, "height": 64, "yaw_deg": -40.0, "pitch_deg": 5},
    ]
    world = SynthWorld(small_config(cameras=cams))
    f = world.frame("train", 0, "seg", 0)
    assert [c.name for c in f.cameras] == ["front_left", "front_right"]
    for c, spec in zip(f.cameras, cams, strict=True):
        assert c.format == "jpeg" and c.decode().shape == (64, 128, 3)
        assert c.K[0, 0] == pytest.approx(64 / np.tan(np.deg2rad(45)))
        assert (c.dist == 0).all()
        R = c.T_cam_from_ego[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        # The optical axis points along the mount yaw, pitched down by pitch_deg.
        axis = R.T @ [0, 0, 1]
        yaw, pitch = np.deg2rad(spec["yaw_deg"]), np.deg2rad(spec.get("pitch_deg", 0))
        np.testing.assert_allclose(
            axis, [np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)],
            atol=1e-12,
        )  # fmt: skip
        np.testing.assert_allclose(R @ [1.5, 0, 1.6] + c.T_cam_from_ego[:3, 3], 0, atol=1e-12)


# -- scenes -----------------------------------------------------------------------------------


def test_scene_priors_placement_and_yaw():
    cfg = SynthConfig().world
    rng = np.random.default_rng(3)
    scenes = [sample_scene(rng, cfg) for _ in range(30)]
    boxes = np.concatenate([s.boxes for s in scenes])
    cats = np.concatenate([s.category for s in scenes])
    r = np.hypot(boxes[:, 0], boxes[:, 1])
    assert r.max() <= cfg.range_m
    assert 0.4 < np.mean(r > 0.7 * cfg.range_m) < 0.62  # area-uniform: 0.51
    mean = sum(cfg.objects.values()) + sum(cfg.distractors.values())
    assert abs(len(boxes) / 30 - mean) < 3
    cars = boxes[cats == "car"]
    np.testing.assert_allclose(cars[:, 3:6].mean(0), CATEGORIES["car"].size, atol=0.15)
    peds = boxes[cats == "pedestrian"]
    np.testing.assert_allclose(peds[:, 3:6].mean(0), CATEGORIES["pedestrian"].size, atol=0.06)
    for s in scenes:
        rect = lambda b: shapely.affinity.rotate(  # noqa: E731
            shapely.box(b[0] - b[3] / 2, b[1] - b[4] / 2, b[0] + b[3] / 2, b[1] + b[4] / 2),
            b[6],
            use_radians=True,
        )
        polys = [rect(b) for b in s.boxes]
        ego = shapely.box(-2.4, -1.05, 2.4, 1.05)
        for i, p in enumerate(polys):
            assert p.distance(ego) >= cfg.min_spacing - 1e-9
            for q in polys[i + 1 :]:
                assert p.distance(q) >= cfg.min_spacing - 1e-9

    def road_aligned(b, road):
        dev = np.mod(b[:, 6] - road + np.pi / 4, np.pi / 2) - np.pi / 4
        return np.abs(dev) < 0.3

    roads = np.concatenate([np.full(len(s), s.road_yaw) for s in scenes])
    veh = np.isin(cats, ["car", "van", "truck"])
    ped = cats == "pedestrian"
    assert road_aligned(boxes[veh], roads[veh]).mean() > 0.85
    assert road_aligned(boxes[ped], roads[ped]).mean() < 0.55


def test_distractors_mimic_lidar_but_not_camera(samples, world):
    for name in DISTRACTORS:
        cat = CATEGORIES[name]
        ref = CATEGORIES[cat.mimic]
        for attr in ("size", "size_std", "yaw", "reflectivity"):
            assert getattr(cat, attr) == getattr(ref, attr)
        assert cat.style != ref.style
    found = 0
    for s in samples:
        b = world.boxes(s)
        d = np.isin(b.category, list(DISTRACTORS))
        assert all(lab is None for lab in b.label[d])
        assert all(lab is not None for lab in b.label[~d])
        found += int(d.sum())
    assert found >= 3


def test_far_objects_exist(samples, world):
    rng_max = SMALL["world"]["range_m"]
    far = [
        (np.hypot(b.params[:, 0], b.params[:, 1]) > 0.7 * rng_max) & (b.label != None)  # noqa: E711
        for b in (world.boxes(s) for s in samples)
    ]
    assert sum(int(f.sum()) for f in far) >= 3


# -- stage API, determinism, config --------------------------------------------------------------


def test_stage_units_frames_and_determinism():
    src = registry.create("source", "synth", SMALL)
    assert not src.needs_source_dir and src.source_dir is None
    assert src.splits() == ["train", "val"]
    assert src.point_features() == ("x", "y", "z", "intensity")
    units = src.units("train")
    assert [(u.name, u.frames) for u in units] == [("00000", 2), ("00001", 2), ("00002", 1)]
    frames = list(src.frames("train", "00001"))
    assert [f.segment for f in frames] == ["synth-train-00001"] * 2
    assert frames[0].timestamp_us < frames[1].timestamp_us
    assert all(f.frame_id == f"{f.segment}/{f.timestamp_us}" for f in frames)
    assert len(list(src.frames("train", "00001", limit=1))) == 1
    T = frames[0].T_world_from_ego
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert T[2, 3] == 0 and T[2, 2] == 1

    again = next(registry.create("source", "synth", SMALL).frames("train", "00001"))
    a = frames[0]
    assert a.points.tobytes() == again.points.tobytes()
    assert a.cameras[0].image == again.cameras[0].image
    assert a.cameras[0].depth_gt == again.cameras[0].depth_gt
    np.testing.assert_array_equal(a.boxes.params, again.boxes.params)

    other = next(registry.create("source", "synth", {**SMALL, "seed": 8}).frames("train", "00001"))
    assert other.points.shape != a.points.shape or not np.array_equal(other.points, a.points)
    assert other.cameras[0].image != a.cameras[0].image
    assert len(other.boxes) != len(a.boxes) or not np.allclose(other.boxes.params, a.boxes.params)
    val = next(src.frames("val", "00000"))
    assert val.points.shape != a.points.shape or not np.array_equal(val.points, a.points)


def test_frames_round_trip_through_the_cache_schema():
    src = registry.create("source", "synth", SMALL)
    frames = list(src.frames("val", "00000"))
    batch = frames_to_batch(frames, src.point_features())
    back = table_to_frames(pa.Table.from_batches([batch]), src.point_features())
    for a, b in zip(frames, back, strict=True):
        assert a.frame_id == b.frame_id and a.points.tobytes() == b.points.tobytes()
        assert a.cameras[0].image == b.cameras[0].image
        assert a.cameras[0].depth_gt == b.cameras[0].depth_gt
        np.testing.assert_array_equal(a.boxes.params, b.boxes.params)
        assert list(a.boxes.label) == list(b.boxes.label)
        np.testing.assert_array_equal(a.boxes.num_points, b.boxes.num_points)


def test_config_validation_and_operating_points():
    with pytest.raises(pydantic.ValidationError):
        SynthConfig.model_validate({"nope": 1})
    with pytest.raises(pydantic.ValidationError, match="unknown category"):
        SynthConfig.model_validate({"world": {"objects": {"spaceship": 1}}})
    with pytest.raises(pydantic.ValidationError, match="unlabelled"):
        SynthConfig.model_validate({"labels": {**DEFAULT_LABELS, "post": "PEDESTRIAN"}})
    renamed = SynthConfig.model_validate({"labels": {"car": "Car", "truck": None}})
    world = SynthWorld(renamed.model_copy(update={"world": small_config().world}))
    assert {"Car"} >= set(l for l in world.boxes(world.sample("train", 0)).label if l)  # noqa: E741
    tiny = loader.load("synth-tiny").preset.source.config
    assert (tiny.lidar.beams, tiny.lidar.azimuth_steps, tiny.world.range_m) == (32, 512, 30.0)
    scenes = [sample_scene(np.random.default_rng(i), tiny.world) for i in range(20)]
    b = np.concatenate([s.boxes for s in scenes])
    az = np.rad2deg(np.arctan2(b[:, 1], b[:, 0]))
    assert (az >= -50).all() and (az <= 50).all() and 4 < len(b) / 20 < 8
    default = SynthConfig()
    assert (default.lidar.beams, default.cameras[0].width, default.cameras[0].height) == (
        64,
        1024,
        512,
    )


def test_heading_cues_front_faces_return_strongly_and_show_lamps():
    # LiDAR: the front face of cars and cyclists is retro-reflective, pedestrians symmetric.
    w = SynthWorld(small_config(world={**SMALL["world"], "objects": {"car": 12, "cyclist": 4}}))
    front_i, rear_i = [], []
    for i in range(3):
        s = w.sample("train", i)
        own = s.lidar.hit_box >= 0
        k = s.lidar.hit_box[own]
        true_pts = (
            s.lidar.origin + s.lidar.directions[s.lidar.ray[own]] * s.lidar.true_range[own, None]
        )
        q = to_local(true_pts, s.scene.boxes)[np.arange(len(k)), k]
        half_l = s.scene.boxes[k, 3] / 2
        inten = s.lidar.points[own, 3]
        front_i.append(inten[q[:, 0] > half_l - 1e-6])
        rear_i.append(inten[q[:, 0] < -half_l + 1e-6])
    front_i, rear_i = np.concatenate(front_i), np.concatenate(rear_i)
    assert len(front_i) > 50 and len(rear_i) > 50
    assert front_i.mean() > rear_i.mean() + 0.3
    assert CATEGORIES["container"].front_reflectivity == CATEGORIES["car"].front_reflectivity
    assert CATEGORIES["pedestrian"].front_reflectivity == 0
    # Camera: a car facing the camera shows pale head lamps, one facing away red tail lamps.
    model = CameraModel.from_config(small_config().cameras[0])
    for yaw in (np.pi, 0.0):
        scene = scene_from_boxes([[8.0, 0.0, 0.8, 4.5, 1.9, 1.6, yaw]], ["car"])
        img = render(np.random.default_rng(0), scene, model, 0.0).rgb.astype(float)
        red = (img[..., 0] > 180) & (img[..., 1] < 60) & (img[..., 2] < 60)
        pale = (img.min(-1) > 200) & (img[..., 0] - img[..., 2] > 15)
        assert (red.sum() > 4) == (yaw == 0.0) and (pale.sum() > 4) == (yaw == np.pi)
