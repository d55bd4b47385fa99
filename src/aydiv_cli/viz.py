"""Pictures of a frame with its boxes, drawn with OpenCV (`aydiv infer --viz`, `aydiv show`).

- `bev_picture`: bird's-eye view of the model's point range, x (forward) up and y (left) to
  the left, equal scale on both axes, the longer side `bev_pixels` pixels. Points coloured by
  height, range rings around the ego origin every `ring_every` metres (labelled), ground truth
  in green (boxes of categories the preset does not train on in grey) with its class name,
  predictions in a colour per class with class and score, an arrow from each box's centre to
  its front marking the heading.
- `camera_picture`: the camera's image enlarged by a whole factor to at least
  `MIN_CAMERA_WIDTH` pixels (small synthetic cameras become readable; real ones stay as
  they are), the 3D boxes' corners projected (`geometry.box_corners` +
  `geometry.camera.project_points`, OpenCV distortion included; an edge is drawn when both
  of its corners are in front of the camera) and labelled at their top-left; optionally the
  LiDAR points projected and coloured by depth (`depth_colours`, colour bar in metres under
  the image) — what a calibration check looks at.

When predictions are drawn, their score threshold (`infer.viz.min_score`) is written on
the picture. Boxes are in the ego frame. Drawing loops only over classes and text labels.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from aydiv_cli.depth_colours import colour_bar, depth_bgr
from aydiv_cli.frames import CameraImage
from aydiv_cli.geometry.boxes import bev_corners, box_corners
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.png import write_png
from aydiv_cli.safe_names import file_stem

GT_COLOUR = (60, 200, 60)  # BGR
UNMAPPED_COLOUR = (150, 150, 150)  # ground truth of a category the preset does not train on
MIN_CAMERA_WIDTH = 1024
FONT = cv2.FONT_HERSHEY_SIMPLEX
CLASS_COLOURS = [(40, 90, 255), (255, 160, 30), (230, 60, 230), (0, 220, 255), (255, 80, 80)]
_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]
)


def class_colour(index: int) -> tuple[int, int, int]:
    return CLASS_COLOURS[int(index) % len(CLASS_COLOURS)]


def safe_name(frame_id: str) -> str:
    return file_stem(frame_id)


class BevCanvas:
    """Metric BEV coordinates <-> pixels for a point range."""

    def __init__(self, point_range, pixels: int):
        x0, y0, _, x1, y1, _ = point_range
        self.x1, self.y1 = x1, y1
        self.scale = pixels / max(x1 - x0, y1 - y0)
        self.width = max(1, int(round((y1 - y0) * self.scale)))
        self.height = max(1, int(round((x1 - x0) * self.scale)))

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) ego x, y -> (..., 2) pixel column, row (float)."""
        col = (self.y1 - xy[..., 1]) * self.scale
        row = (self.x1 - xy[..., 0]) * self.scale
        return np.stack([col, row], -1)


def _draw_bev_boxes(img, canvas: BevCanvas, boxes: np.ndarray, colour, thickness=2):
    if len(boxes) == 0:
        return
    t = torch.from_numpy(np.asarray(boxes, dtype=np.float64).reshape(-1, 7))
    corners = canvas.to_px(bev_corners(t).numpy())  # (M, 4, 2)
    cv2.polylines(img, np.round(corners).astype(np.int32), True, colour, thickness, cv2.LINE_AA)
    centre = corners.mean(1)
    front = (corners[:, 0] + corners[:, 3]) / 2  # front-left, front-right
    back = front - centre  # the arrow's head: two strokes 25 degrees off its shaft
    c, s = np.cos(np.radians(25)), np.sin(np.radians(25))
    left = front - 0.4 * (back @ np.array([[c, s], [-s, c]]))
    right = front - 0.4 * (back @ np.array([[c, -s], [s, c]]))
    arrows = np.stack([centre, front, left, front, right], 1)
    cv2.polylines(img, np.round(arrows).astype(np.int32), False, colour, thickness, cv2.LINE_AA)
    return corners


def put_label(img, text: str, org, colour, scale: float = 0.45) -> None:
    """`text` at `org` (bottom-left) in `colour` on a dark box, readable on any background."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    x = int(min(max(org[0], 0), max(img.shape[1] - tw - 2, 0)))
    y = int(min(max(org[1], th + 2), img.shape[0] - base - 1))
    cv2.rectangle(img, (x - 1, y - th - 2), (x + tw + 1, y + base), (25, 25, 25), -1)
    cv2.putText(img, text, (x, y), FONT, scale, colour, 1, cv2.LINE_AA)


def _put_labels(img, anchors, texts, colours, scale: float) -> None:
    for (u, v), text, colour in zip(anchors, texts, colours, strict=True):  # text labels
        put_label(img, text, (int(u) + 3, int(v) - 3), colour, scale)


def threshold_note(img, min_score: float, scale: float = 0.45) -> None:
    """`predictions: score >= T` in the picture's top-right corner."""
    text = f"predictions: score >= {min_score:.2f}"
    (tw, _), _ = cv2.getTextSize(text, FONT, scale, 1)
    put_label(img, text, (img.shape[1] - tw - 8, 18), (235, 235, 235), scale)


def _gt_style(gt_names, gt_mapped, n):
    """Per GT box: its text and colour (mapped: GT_COLOUR; others grey)."""
    mapped = np.ones(n, bool) if gt_mapped is None else np.asarray(gt_mapped, bool)
    names = list(gt_names) if gt_names is not None else [""] * n
    colours = [GT_COLOUR if m else UNMAPPED_COLOUR for m in mapped]
    return names, colours, mapped


def _pred_texts(classes, labels, scores) -> list[str]:
    return [f"{classes[int(c)]} {s:.2f}" for c, s in zip(labels, scores, strict=True)]


def _selected(pred_boxes, pred_labels, pred_scores, min_score):
    """Predictions at or above the threshold (empty arrays when there are none)."""
    if pred_boxes is None:
        return np.zeros((0, 7)), np.zeros(0, np.int64), np.zeros(0)
    keep = np.asarray(pred_scores) >= min_score
    return (
        np.asarray(pred_boxes, np.float64).reshape(-1, 7)[keep],
        np.asarray(pred_labels, np.int64)[keep],
        np.asarray(pred_scores, np.float64)[keep],
    )


def bev_picture(
    points: np.ndarray,
    point_range,
    gt_boxes: np.ndarray,
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    classes: list[str],
    pixels: int = 800,
    ring_every: float = 10.0,
    min_score: float = 0.3,
    gt_names=None,
    gt_mapped=None,
) -> np.ndarray:
    """The bird's-eye picture (H, W, 3) uint8 BGR (module docstring). `pred_boxes` None:
    ground truth only (no threshold note); `gt_names` text per GT box; `gt_mapped` False
    for GT boxes of categories outside `classes` (drawn grey)."""
    canvas = BevCanvas(point_range, pixels)
    img = np.full((canvas.height, canvas.width, 3), 18, np.uint8)
    # range rings
    origin = np.round(canvas.to_px(np.zeros(2))).astype(int)
    x0, y0, z0, x1, y1, z1 = point_range
    far = float(np.max(np.hypot([x0, x0, x1, x1], [y0, y1, y0, y1])))
    for r in np.arange(ring_every, far + 1e-9, ring_every):  # a loop over rings
        rad = int(round(r * canvas.scale))
        cv2.circle(img, tuple(int(v) for v in origin), rad, (70, 70, 70), 1, cv2.LINE_AA)
        label = np.round(canvas.to_px(np.array([r * 0.7071, r * 0.7071]))).astype(int)
        cv2.putText(img, f"{r:g} m", tuple(int(v) for v in label), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (110, 110, 110), 1, cv2.LINE_AA)  # fmt: skip
    # points, coloured by height
    if len(points):
        px = np.floor(canvas.to_px(points[:, :2])).astype(np.int64)
        ok = (px[:, 0] >= 0) & (px[:, 0] < canvas.width) & (px[:, 1] >= 0)
        ok &= px[:, 1] < canvas.height
        z = np.clip((points[ok, 2] - z0) / max(z1 - z0, 1e-6), 0, 1)
        colours = cv2.applyColorMap((z * 255).astype(np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)
        colours = colours.reshape(-1, 3)
        col, row = px[ok, 0], px[ok, 1]
        dot = 2 if canvas.scale >= 8 else 1  # points as 2x2 dots on fine canvases
        for dr in range(dot):  # a loop over the dot's pixel offsets
            for dc in range(dot):
                img[np.minimum(row + dr, canvas.height - 1),
                    np.minimum(col + dc, canvas.width - 1)] = colours  # fmt: skip
    gt_boxes = np.asarray(gt_boxes, np.float64).reshape(-1, 7)
    names, colours, mapped = _gt_style(gt_names, gt_mapped, len(gt_boxes))
    _draw_bev_boxes(img, canvas, gt_boxes[~mapped], UNMAPPED_COLOUR, 2)
    _draw_bev_boxes(img, canvas, gt_boxes[mapped], GT_COLOUR, 2)
    pb, pl, ps = _selected(pred_boxes, pred_labels, pred_scores, min_score)
    for c in range(len(classes)):  # a loop over classes
        _draw_bev_boxes(img, canvas, pb[pl == c], class_colour(c), 1)
    if gt_names is not None and len(gt_boxes):  # class names at the box's rear-left corner
        rear = canvas.to_px(bev_corners(torch.from_numpy(gt_boxes)).numpy())[:, 1]
        _put_labels(img, np.round(rear + [0, 14]), names, colours, 0.35)
    anchor = np.round(canvas.to_px(pb[:, :2]))
    _put_labels(img, anchor, _pred_texts(classes, pl, ps), [class_colour(c) for c in pl], 0.35)
    _legend(img, classes, other=not mapped.all())
    if pred_boxes is not None:
        threshold_note(img, min_score, 0.4)
    return img


def _legend(img, classes, other: bool = False) -> None:
    items = [("ground truth", GT_COLOUR)] + [(c, class_colour(i)) for i, c in enumerate(classes)]
    if other:  # ground truth of categories outside the preset's classes
        items.insert(1, ("(other category)", UNMAPPED_COLOUR))
    for i, (name, colour) in enumerate(items):
        y = 16 + 16 * i
        cv2.rectangle(img, (8, y - 9), (20, y + 1), colour, -1)
        cv2.putText(img, name, (26, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (230, 230, 230), 1,
                    cv2.LINE_AA)  # fmt: skip


def camera_scale(width: int, min_width: int = MIN_CAMERA_WIDTH) -> int:
    """The whole factor a camera image of `width` pixels is enlarged by (1 when wide enough)."""
    return max(1, -(-int(min_width) // max(int(width), 1)))


def _draw_camera_boxes(img, cam: CameraImage, boxes, colour, thickness, k: int = 1):
    """Project and draw boxes on an image enlarged `k` times; returns, per box, the left,
    top and bottom of its drawn corners ((M, 3) pixels, NaN for a box with no edge drawn)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 7)
    if len(boxes) == 0:
        return np.zeros((0, 3))
    corners = box_corners(torch.from_numpy(boxes))
    uv, depth, _ = project_points(
        corners.reshape(-1, 3), cam.K, cam.dist, cam.T_cam_from_ego, cam.width, cam.height
    )
    uv = (uv.numpy().reshape(-1, 8, 2) + 0.5) * k - 0.5  # pixel centres of the enlarged image
    front = depth.numpy().reshape(-1, 8) > 0.1
    seg = uv[:, _EDGES]  # (M, 12, 2, 2)
    ok = front[:, _EDGES].all(-1)  # (M, 12)
    # keep segments that come near the image (OpenCV clips the rest)
    lim = 4.0 * k * max(cam.width, cam.height)
    ok &= (np.abs(seg) < lim).all((-1, -2))
    if ok.any():
        cv2.polylines(img, np.round(seg[ok]).astype(np.int32), False, colour, thickness,
                      cv2.LINE_AA)  # fmt: skip
    drawn = np.zeros(front.shape, bool)  # corners that end a drawn edge
    np.logical_or.at(drawn, (np.nonzero(ok)[0][:, None], _EDGES[np.nonzero(ok)[1]]), True)
    low, high = np.where(drawn[..., None], uv, np.inf), np.where(drawn[..., None], uv, -np.inf)
    extent = np.stack([low[..., 0].min(1), low[..., 1].min(1), high[..., 1].max(1)], 1)
    return np.where(np.isfinite(extent), extent, np.nan)


def _draw_camera_points(img, cam: CameraImage, points, k: int, max_depth: float) -> int:
    """LiDAR points projected into the enlarged image, coloured by depth, the nearer point
    drawn last; returns how many fell inside the image."""
    uv, depth, valid = project_points(
        torch.from_numpy(np.asarray(points[:, :3], np.float64)), cam.K, cam.dist,
        cam.T_cam_from_ego, cam.width, cam.height,
    )  # fmt: skip
    valid = valid.numpy()
    uv, depth = uv.numpy()[valid], depth.numpy()[valid]
    order = np.argsort(-depth, kind="stable")  # far first: near points overwrite them
    uv, depth = uv[order], depth[order]
    px = np.floor((uv + 0.5) * k).astype(np.int64)
    colours = depth_bgr(depth, max_depth)
    dot = 2  # 2x2 dots: visible over a photograph
    h, w = img.shape[:2]
    for dr in range(dot):  # a loop over the dot's pixel offsets
        for dc in range(dot):
            img[np.minimum(px[:, 1] + dr, h - 1), np.minimum(px[:, 0] + dc, w - 1)] = colours
    return len(depth)


def camera_picture(
    cam: CameraImage,
    gt_boxes: np.ndarray,
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    classes: list[str],
    min_score: float = 0.3,
    gt_names=None,
    gt_mapped=None,
    points: np.ndarray | None = None,
    max_depth: float = 80.0,
    min_width: int = MIN_CAMERA_WIDTH,
) -> np.ndarray:
    """The camera's image (k H, k W, 3) uint8 BGR, k = `camera_scale`, with projected 3D
    boxes and their labels (module docstring); `points` (N, >= 3) ego LiDAR points drawn by
    depth with a colour bar in metres underneath (k H + 44 rows then)."""
    k = camera_scale(cam.width, min_width)
    img = np.ascontiguousarray(cam.decode()[:, :, ::-1])
    if k > 1:
        img = cv2.resize(img, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    if points is not None:
        _draw_camera_points(img, cam, points, k, max_depth)
    gt_boxes = np.asarray(gt_boxes, np.float64).reshape(-1, 7)
    names, colours, mapped = _gt_style(gt_names, gt_mapped, len(gt_boxes))
    extent = np.full((len(gt_boxes), 3), np.nan)
    extent[~mapped] = _draw_camera_boxes(img, cam, gt_boxes[~mapped], UNMAPPED_COLOUR, 2, k)
    extent[mapped] = _draw_camera_boxes(img, cam, gt_boxes[mapped], GT_COLOUR, 2, k)
    # ground-truth names above their box, or below it when predictions are labelled above
    below = pred_boxes is not None
    anchors = np.c_[extent[:, 0], extent[:, 2] + 18] if below else extent[:, :2]
    texts = [(a, t, c) for a, t, c in zip(anchors, names, colours, strict=True)]
    pb, pl, ps = _selected(pred_boxes, pred_labels, pred_scores, min_score)
    pred_texts = _pred_texts(classes, pl, ps)
    for c in range(len(classes)):  # a loop over classes
        sel = np.nonzero(pl == c)[0]
        drawn = _draw_camera_boxes(img, cam, pb[sel], class_colour(c), 1, k)[:, :2]
        texts += [(a, pred_texts[i], class_colour(c)) for a, i in zip(drawn, sel, strict=True)]
    texts = [(a, t, c) for a, t, c in texts if t and np.isfinite(a).all()]
    if texts:
        _put_labels(img, [a for a, _, _ in texts], [t for _, t, _ in texts],
                    [c for _, _, c in texts], 0.5)  # fmt: skip
    if pred_boxes is not None:
        threshold_note(img, min_score, 0.5)
    if points is not None:
        img = np.vstack([img, colour_bar(img.shape[1], max_depth)])
    return img


def write_frame_pictures(
    directory: Path,
    frame,
    point_range,
    pred_boxes,
    pred_labels,
    pred_scores,
    classes,
    viz_cfg,
    *,
    ground_truth: str = "classes",
    lidar_on_camera: bool = False,
    max_depth: float = 80.0,
) -> list[Path]:
    """`<frame>_bev.png` and `<frame>_<camera>.png` for one frame; returns the paths.
    `pred_boxes` None: ground truth only. `ground_truth`: "classes" draws the boxes of the
    preset's classes; "all" every box, the others grey under their own category, each
    labelled. `lidar_on_camera`: the LiDAR points drawn into each camera by depth."""
    name = safe_name(frame.frame_id)
    mapped = np.array([lb in classes for lb in frame.boxes.label], dtype=bool)
    if ground_truth == "all":
        gt, gt_mapped = frame.boxes.params, mapped
        names = [
            lb if m else f"({cat})"
            for lb, cat, m in zip(frame.boxes.label, frame.boxes.category, mapped, strict=True)
        ]
    else:
        gt, gt_mapped, names = frame.boxes.params[mapped], None, None
    paths = [directory / f"{name}_bev.png"]
    write_png(
        paths[0],
        bev_picture(
            frame.points, point_range, gt, pred_boxes, pred_labels, pred_scores, classes,
            viz_cfg.bev_pixels, viz_cfg.ring_every, viz_cfg.min_score, names, gt_mapped,
        ),
    )  # fmt: skip
    points = frame.points if lidar_on_camera else None
    for cam in frame.cameras:  # a loop over cameras
        p = directory / f"{name}_{safe_name(cam.name)}.png"
        write_png(
            p,
            camera_picture(
                cam, gt, pred_boxes, pred_labels, pred_scores, classes, viz_cfg.min_score,
                names, gt_mapped, points, max_depth,
            ),
        )  # fmt: skip
        paths.append(p)
    return paths
