"""Pictures of a frame with its boxes, drawn with OpenCV (`aydiv infer --viz DIR`).

- `bev_picture`: bird's-eye view of the model's point range, x (forward) up and y (left) to
  the left, equal scale on both axes, the longer side `bev_pixels` pixels. Points coloured by
  height, range rings around the ego origin every `ring_every` metres (labelled), ground truth
  in green, predictions in a colour per class with their score, a tick marking each box's
  heading.
- `camera_picture`: the camera's own image at its own resolution with the 3D boxes projected
  (`geometry.box_corners` + `geometry.camera.project_points`, OpenCV distortion included);
  an edge is drawn when both of its corners are in front of the camera.

Boxes are in the ego frame. Drawing loops only over classes and text labels.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch

from aydiv_cli.atomic import write_bytes
from aydiv_cli.frames import CameraImage
from aydiv_cli.geometry.boxes import bev_corners, box_corners
from aydiv_cli.geometry.camera import project_points
from aydiv_cli.safe_names import file_stem

GT_COLOUR = (60, 200, 60)  # BGR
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
    ticks = np.round(np.stack([centre, front], 1)).astype(np.int32)
    cv2.polylines(img, ticks, False, colour, thickness, cv2.LINE_AA)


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
) -> np.ndarray:
    """The bird's-eye picture (H, W, 3) uint8 BGR (module docstring)."""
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
    _draw_bev_boxes(img, canvas, gt_boxes, GT_COLOUR, 2)
    keep = np.asarray(pred_scores) >= min_score
    pb, pl, ps = np.asarray(pred_boxes)[keep], np.asarray(pred_labels)[keep], pred_scores[keep]
    for c in range(len(classes)):  # a loop over classes
        _draw_bev_boxes(img, canvas, pb[pl == c], class_colour(c), 1)
    if len(pb):
        anchor = np.round(canvas.to_px(pb[:, :2])).astype(int)
        for (u, v), s, c in zip(anchor, ps, pl, strict=True):  # score labels
            cv2.putText(img, f"{s:.2f}", (int(u) + 4, int(v) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                        0.35, class_colour(c), 1, cv2.LINE_AA)  # fmt: skip
    _legend(img, classes)
    return img


def _legend(img, classes) -> None:
    items = [("ground truth", GT_COLOUR)] + [(c, class_colour(i)) for i, c in enumerate(classes)]
    for i, (name, colour) in enumerate(items):
        y = 16 + 16 * i
        cv2.rectangle(img, (8, y - 9), (20, y + 1), colour, -1)
        cv2.putText(img, name, (26, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (230, 230, 230), 1,
                    cv2.LINE_AA)  # fmt: skip


def _draw_camera_boxes(img, cam: CameraImage, boxes: np.ndarray, colour, thickness) -> int:
    """Project and draw boxes; returns how many boxes had at least one edge drawn."""
    if len(boxes) == 0:
        return 0
    corners = box_corners(torch.from_numpy(np.asarray(boxes, np.float64).reshape(-1, 7)))
    uv, depth, _ = project_points(
        corners.reshape(-1, 3), cam.K, cam.dist, cam.T_cam_from_ego, cam.width, cam.height
    )
    uv = uv.numpy().reshape(-1, 8, 2)
    front = depth.numpy().reshape(-1, 8) > 0.1
    seg = uv[:, _EDGES]  # (M, 12, 2, 2)
    ok = front[:, _EDGES].all(-1)  # (M, 12)
    # keep segments that come near the image (OpenCV clips the rest)
    lim = 4.0 * max(cam.width, cam.height)
    ok &= (np.abs(seg) < lim).all((-1, -2))
    if ok.any():
        cv2.polylines(img, np.round(seg[ok]).astype(np.int32), False, colour, thickness,
                      cv2.LINE_AA)  # fmt: skip
    return int(ok.any(1).sum())


def camera_picture(
    cam: CameraImage,
    gt_boxes: np.ndarray,
    pred_boxes: np.ndarray,
    pred_labels: np.ndarray,
    pred_scores: np.ndarray,
    classes: list[str],
    min_score: float = 0.3,
) -> np.ndarray:
    """The camera's image (H, W, 3) uint8 BGR with projected 3D boxes (module docstring)."""
    img = np.ascontiguousarray(cam.decode()[:, :, ::-1])
    _draw_camera_boxes(img, cam, gt_boxes, GT_COLOUR, 2)
    keep = np.asarray(pred_scores) >= min_score
    pb, pl = np.asarray(pred_boxes)[keep], np.asarray(pred_labels)[keep]
    for c in range(len(classes)):  # a loop over classes
        _draw_camera_boxes(img, cam, pb[pl == c], class_colour(c), 1)
    return img


def write_png(path: str | os.PathLike, img: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    write_bytes(path, buf.tobytes())


def write_frame_pictures(
    directory: Path,
    frame,
    point_range,
    pred_boxes,
    pred_labels,
    pred_scores,
    classes,
    viz_cfg,
) -> list[Path]:
    """`<frame>_bev.png` and `<frame>_<camera>.png` for one frame; returns the paths."""
    name = safe_name(frame.frame_id)
    gt = frame.boxes.params[np.array([lb in classes for lb in frame.boxes.label], dtype=bool)]
    paths = [directory / f"{name}_bev.png"]
    write_png(
        paths[0],
        bev_picture(
            frame.points, point_range, gt, pred_boxes, pred_labels, pred_scores, classes,
            viz_cfg.bev_pixels, viz_cfg.ring_every, viz_cfg.min_score,
        ),
    )  # fmt: skip
    for cam in frame.cameras:  # a loop over cameras
        p = directory / f"{name}_{safe_name(cam.name)}.png"
        write_png(
            p,
            camera_picture(
                cam, gt, pred_boxes, pred_labels, pred_scores, classes, viz_cfg.min_score
            ),
        )
        paths.append(p)
    return paths
