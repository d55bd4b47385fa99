"""Training-time augmentation: ground-truth sampling, per-object noise, world transforms.

Rule that keeps LiDAR and image consistent (`region: unseen`, the default): a pasted object,
and an object moved by per-object noise, must lie wholly outside the view of every camera of
the frame (`visibility.unseen_by_cameras`, a conservative separating-plane test) both where
it lands and, for moved objects, where it was. The target frame's points inside a pasted or
moved box are removed. Nothing any camera can see changes: the image, the sparse LiDAR depth
projected into it and any completed depth map stay true to the augmented point cloud.
(Pasting image patches instead would need depth-consistent masks and occlusion handling; this
implementation does not do that.) Consequence: on rigs whose cameras see all around (AV2),
GT sampling and object noise find no room and leave frames as they are; `region: anywhere`
lifts the rule for models without an image branch (checked by `check_region`).

Placement of pasted objects: each database object is rotated about the sensor's z axis by a
random angle (its range, height and the side the LiDAR sees stay as recorded, so its point
pattern remains physically plausible), `tries` angles per object, the first valid one kept.
Valid: box centre inside the model's BEV point range, unseen (rule above), no BEV overlap
(with a 0.1 m clearance) with any box of the frame, distractors and unlabelled boxes
included; pasted objects that overlap each other are thinned greedily in draw order. Objects
from the target frame itself are not pasted. Per-object noise moves each movable labelled
object by N(0, translation_std) and a uniform yaw about its centre, `tries` draws, the first
valid one kept, with the same validity test against every other box.

World transforms (mirror y, rotate about z, scale, translate) are applied to the model's
`Sample` via `Sample.augmented`, which records them in `T_aug_from_ego`.

Randomness is explicit: callers pass one `numpy.random.Generator` per augmentation, seeded
from (seed, epoch, frame index), so a run is reproducible and resumable with any number of
DataLoader workers.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from aydiv_cli.data.config import AugmentConfig, GTSamplingConfig, ObjectNoiseConfig
from aydiv_cli.data.gtdb import GTDatabase
from aydiv_cli.data.visibility import unseen_by_cameras
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import Boxes, Frame, wrap_angle
from aydiv_cli.geometry.boxes import points_in_boxes_index
from aydiv_cli.geometry.iou import bev_intersection
from aydiv_cli.geometry.nms import rotated_nms
from aydiv_cli.model.batch import Sample, global_transform

CLEARANCE = 0.1  # metres added to length and width for collision tests
_EPS_AREA = 1e-9


def concat_boxes(a: Boxes, b: Boxes) -> Boxes:
    return Boxes(
        np.concatenate([a.params, b.params]),
        np.concatenate([a.label, b.label]),
        np.concatenate([a.category, b.category]),
        np.concatenate([a.num_points, b.num_points]),
        np.concatenate([a.difficulty, b.difficulty]),
        np.concatenate([a.track_id, b.track_id]),
        np.concatenate([a.truncation, b.truncation]),
        np.concatenate([a.occlusion, b.occlusion]),
        np.concatenate([a.alpha, b.alpha]),
        np.concatenate([a.bbox2d, b.bbox2d]),
    )


def in_bev_range(boxes: np.ndarray, point_range) -> np.ndarray:
    """(M,) bool: the box centre lies inside the x/y extent of the point range."""
    r = point_range
    x, y = boxes[:, 0], boxes[:, 1]
    return (x >= r[0]) & (x <= r[3]) & (y >= r[1]) & (y <= r[4])


def _grown(boxes: np.ndarray) -> torch.Tensor:
    g = np.array(boxes, dtype=np.float64, copy=True).reshape(-1, 7)
    g[:, 3:5] += CLEARANCE
    return torch.from_numpy(g)


def _collides(cand: np.ndarray, others: np.ndarray, ignore: np.ndarray | None = None):
    """(N,) bool: candidate n overlaps (BEV, with clearance) some box of `others`.
    `ignore` (N, M) bool masks pairs that do not count (an object and its own old place)."""
    if len(cand) == 0 or len(others) == 0:
        return np.zeros(len(cand), dtype=bool)
    hit = bev_intersection(_grown(cand), _grown(others)).numpy() > _EPS_AREA
    if ignore is not None:
        hit &= ~ignore
    return hit.any(1)


def _thin(boxes: np.ndarray) -> np.ndarray:
    """Indices of a greedy overlap-free subset, earlier boxes first (rotated NMS at IoU 0)."""
    if len(boxes) <= 1:
        return np.arange(len(boxes))
    priority = torch.arange(len(boxes), 0, -1, dtype=torch.float64)
    keep = rotated_nms(_grown(boxes), priority, 0.0).numpy()
    return np.sort(keep)


def _rotate_z(xy: np.ndarray, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def _first_valid(ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ok (K, T): whether any try is valid, and the first valid try."""
    return ok.any(1), ok.argmax(1)


def _points_in(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    bi, pi = points_in_boxes_index(
        torch.from_numpy(points[:, :3].astype(np.float64)), torch.from_numpy(boxes)
    )
    return bi.numpy(), pi.numpy()


def check_region(cfg: AugmentConfig, uses_images: bool) -> None:
    if cfg.enabled and uses_images and cfg.gt_sampling.region == "anywhere":
        raise UsageError(
            "augment.gt_sampling.region anywhere would paste LiDAR objects the camera does not "
            "show; it is allowed only for models without an image branch (use unseen)"
        )


class GTSampler:
    """Pastes database objects into frames (module docstring)."""

    def __init__(self, db: GTDatabase, cfg: GTSamplingConfig, classes, point_range):
        self.db, self.cfg = db, cfg
        self.classes = list(classes)
        self.point_range = tuple(point_range)
        ok = db.count >= cfg.min_points
        self.pools = {c: np.flatnonzero(ok & (db.label == c)) for c in self.classes}

    def __call__(self, frame: Frame, rng: np.random.Generator) -> tuple[Frame, int]:
        cfg, db = self.cfg, self.db
        if tuple(db.point_features) != tuple(frame.point_features):
            raise ValueError(
                f"frame {frame.frame_id}: point features {frame.point_features} differ from the "
                f"ground-truth database's {db.point_features}"
            )
        labels = frame.boxes.label
        picks = []
        for c in self.classes:  # a loop over classes
            need = cfg.target(c) - int(np.sum(labels == c))
            pool = self.pools[c]
            if need > 0 and len(pool):
                picks.append(rng.choice(pool, min(need, len(pool)), replace=False))
        idx = np.concatenate(picks) if picks else np.zeros(0, np.int64)
        idx = idx[db.frame_id[idx] != frame.frame_id]
        if len(idx) == 0:
            return frame, 0
        k, t = len(idx), cfg.tries
        phi = rng.uniform(-math.pi, math.pi, (k, t))
        src = db.params[idx]
        cand = np.broadcast_to(src[:, None], (k, t, 7)).copy()
        cand[..., :2] = _rotate_z(src[:, None, :2], phi)
        cand[..., 6] = wrap_angle(src[:, None, 6] + phi)
        flat = cand.reshape(-1, 7)
        ok = in_bev_range(flat, self.point_range)
        if cfg.region == "unseen":
            ok &= unseen_by_cameras(flat, frame.cameras)
        ok[ok] &= ~_collides(flat[ok], frame.boxes.params)
        has, first = _first_valid(ok.reshape(k, t))
        if not has.any():
            return frame, 0
        rows = np.flatnonzero(has)
        chosen, angle, idx = cand[rows, first[rows]], phi[rows, first[rows]], idx[rows]
        keep = _thin(chosen)
        chosen, angle, idx = chosen[keep], angle[keep], idx[keep]

        pts, owner = db.points_of(idx)
        pts = pts.copy()
        pts[:, :2] = _rotate_z(pts[:, :2].astype(np.float64), angle[owner]).astype(np.float32)
        _, inside = _points_in(frame.points, chosen)
        keep_pts = np.ones(len(frame.points), dtype=bool)
        keep_pts[inside] = False
        n = len(idx)
        pasted = Boxes(
            chosen,
            db.label[idx],
            db.category[idx],
            db.count[idx],
            db.difficulty[idx],
            np.full(n, "", dtype=object),
        )
        out = replace(
            frame,
            points=np.concatenate([frame.points[keep_pts], pts]),
            boxes=concat_boxes(frame.boxes, pasted),
        )
        return out, n


def object_noise(
    frame: Frame,
    cfg: ObjectNoiseConfig,
    point_range,
    rng: np.random.Generator,
    region: str = "unseen",
) -> tuple[Frame, int]:
    """Per-object rotation + translation noise of labelled objects (module docstring)."""
    b = frame.boxes
    movable = np.array([lb is not None for lb in b.label], dtype=bool)
    if movable.any() and region == "unseen":
        movable[movable] = unseen_by_cameras(b.params[movable], frame.cameras)
    idx = np.flatnonzero(movable)
    if len(idx) == 0:
        return frame, 0
    k, t = len(idx), cfg.tries
    shift = rng.normal(0.0, 1.0, (k, t, 3)) * np.asarray(cfg.translation_std)
    turn = rng.uniform(cfg.rotation[0], cfg.rotation[1], (k, t))
    old = b.params[idx]
    new = np.broadcast_to(old[:, None], (k, t, 7)).copy()
    new[..., :3] += shift
    new[..., 6] = wrap_angle(old[:, None, 6] + turn)
    flat = new.reshape(-1, 7)
    ok = in_bev_range(flat, point_range)
    if region == "unseen":
        ok &= unseen_by_cameras(flat, frame.cameras)
    own = np.zeros((k * t, len(b)), dtype=bool)
    own[np.arange(k * t), np.repeat(idx, t)] = True  # an object may overlap its own old place
    ok &= ~_collides(flat, b.params, own)
    has, first = _first_valid(ok.reshape(k, t))
    rows = np.flatnonzero(has)
    if len(rows) == 0:
        return frame, 0
    moved, dxyz, dyaw = new[rows, first[rows]], shift[rows, first[rows]], turn[rows, first[rows]]
    keep = _thin(moved)  # moved objects that now overlap each other: later ones stay put
    rows, moved, dxyz, dyaw = rows[keep], moved[keep], dxyz[keep], dyaw[keep]
    which = idx[rows]

    pts = frame.points.copy()
    bi, pi = _points_in(pts, b.params[which])
    first_owner = np.full(len(pts), -1)
    uniq, at = np.unique(pi, return_index=True)  # pairs run by box: a point in two boxes
    first_owner[uniq] = bi[at]  # belongs to the first
    mine = first_owner >= 0
    o = first_owner[mine]
    centre = b.params[which][o, :3]
    local = pts[mine, :3].astype(np.float64) - centre
    local[:, :2] = _rotate_z(local[:, :2], dyaw[o])
    pts[mine, :3] = (local + centre + dxyz[o]).astype(np.float32)
    _, covered = _points_in(frame.points, moved)  # background at the new places goes
    drop = np.zeros(len(pts), dtype=bool)
    drop[covered] = True
    drop &= ~mine
    params = b.params.copy()
    params[which] = moved
    return replace(frame, points=pts[~drop], boxes=replace(b, params=params)), len(which)


def world_transform(cfg, rng: np.random.Generator) -> np.ndarray:
    """The 4x4 world augmentation of one sample: mirror y and/or x, rotate, scale, translate.

    A mirror of x equals a mirror of y followed by a half turn, so it is folded into those.
    """
    rotation = rng.uniform(cfg.rotation[0], cfg.rotation[1])
    flip_y = bool(rng.random() < cfg.flip_y)
    flip_x = bool(rng.random() < cfg.flip_x)
    scale = rng.uniform(cfg.scale[0], cfg.scale[1])
    translation = rng.normal(0.0, 1.0, 3) * np.asarray(cfg.translation_std)
    if flip_x:
        rotation += math.pi
    return global_transform(rotation, flip_y != flip_x, scale, translation)


class Augmenter:
    """All training augmentation of one preset; `frame()` before the sample, `sample()` after."""

    def __init__(self, cfg: AugmentConfig, classes, point_range, db: GTDatabase | None):
        self.cfg = cfg
        self.point_range = tuple(point_range)
        gs = cfg.gt_sampling
        self.gt = (
            GTSampler(db, gs, classes, point_range)
            if cfg.enabled and gs.enabled and db is not None
            else None
        )

    def frame(self, frame: Frame, rngs) -> tuple[Frame, dict[str, int]]:
        stats = {"pasted": 0, "moved": 0}
        if not self.cfg.enabled:
            return frame, stats
        if self.gt is not None:
            frame, stats["pasted"] = self.gt(frame, rngs[0])
        if self.cfg.object_noise.enabled:
            frame, stats["moved"] = object_noise(
                frame, self.cfg.object_noise, self.point_range, rngs[1],
                self.cfg.gt_sampling.region,
            )  # fmt: skip
        return frame, stats

    def sample(self, sample: Sample, rng: np.random.Generator) -> Sample:
        if not self.cfg.enabled:
            return sample
        return sample.augmented(world_transform(self.cfg.world, rng))
