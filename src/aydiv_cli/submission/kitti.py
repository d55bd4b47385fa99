"""KITTI object results: one `label_2`-style text file per frame, the inverse of the KITTI
source's conversion (`aydiv_cli.sources.kitti_format`).

Per box, 16 fields: type (the class name, which must be a KITTI type), truncation -1 and
occlusion -1 (as in submitted results), alpha = wrap(rotation_y - atan2(x, z)) of the
location, the 2D box (left, top, right, bottom: the table's own `bbox2d` when it carries
one, i.e. ground truth; else the 8 corners projected into image_2 and clipped to
[0, width - 1] x [0, height - 1], as OpenPCDet does), h w l, the bottom centre in the
rectified reference camera frame (`R0_rect Tr_velo_to_cam` of the frame's calib file; the
cache keeps only camera 2's K and T_cam_from_ego, whose baseline offset it cannot undo),
rotation_y, score. Numbers are printed with 2 decimals (KITTI's own), scores with 4.
Every frame gets a file, empty when it has no box, as the KITTI server expects.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from aydiv_cli.errors import DataError
from aydiv_cli.frames import wrap_angle
from aydiv_cli.metrics.groundtruth import FrameCameras
from aydiv_cli.metrics.kitti import project_bbox2d
from aydiv_cli.predictions import BoxTable
from aydiv_cli.sources.common import BadFile
from aydiv_cli.sources.kitti_format import (
    KittiCalib,
    KittiLabels,
    boxes_to_label_geometry,
    format_labels,
    parse_calib,
)
from aydiv_cli.submission.names import check_labels, refuse_unknown

KITTI_TYPES = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")


def check_classes(classes: list[str]) -> None:
    refuse_unknown("kitti", classes, KITTI_TYPES, f"a KITTI object type ({', '.join(KITTI_TYPES)})")


def read_calib(calib_dir: Path, index: str) -> KittiCalib:
    path = Path(calib_dir) / f"{index}.txt"
    try:
        return parse_calib(path.read_text(), path)
    except OSError as e:
        raise DataError(f"{path}: cannot read the calib file ({e.strerror or e})") from None
    except BadFile as e:
        raise DataError(f"{e.path}: {e.message}") from None


def frame_lines(boxes: BoxTable, calib: KittiCalib, cameras: FrameCameras, rows: np.ndarray) -> str:
    """The label text of one frame's boxes (`rows`: each box's camera row in `cameras`)."""
    location, hwl, ry = boxes_to_label_geometry(boxes.params, calib)
    bbox = project_bbox2d(
        boxes.params, cameras.K[rows], cameras.dist[rows], cameras.T_cam_from_ego[rows],
        cameras.width[rows], cameras.height[rows],
    )  # fmt: skip
    if boxes.bbox2d is not None:  # ground truth keeps its own 2D boxes
        bbox = np.where(np.isnan(boxes.bbox2d), bbox, boxes.bbox2d)
    n = len(boxes)
    labels = KittiLabels(
        type=boxes.label,
        truncated=np.full(n, -1.0),
        occluded=np.full(n, -1, np.int64),
        alpha=wrap_angle(ry - np.arctan2(location[:, 0], location[:, 2])),
        bbox=bbox,
        hwl=hwl,
        location=location,
        rotation_y=ry,
    )
    text = format_labels(labels, 2)
    score = boxes.score if boxes.score is not None else np.ones(n)
    return "".join(f"{line} {s:.4f}\n" for line, s in zip(text.splitlines(), score, strict=True))


def write_kitti(
    boxes: BoxTable,
    out: str | Path,
    frame_meta: dict[str, tuple[str, int]],
    classes: list[str],
    cameras: FrameCameras,
    calib_dir: str | Path,
) -> list[Path]:
    """Write `<out>/<index>.txt` for every frame of `frame_meta` (segment = the KITTI index);
    the folder appears complete or not at all. Returns the folder."""
    check_classes(classes)
    out = Path(out)
    check_labels("kitti", boxes, classes)
    order = np.argsort(boxes.frame_id.astype(str), kind="stable")
    fids = boxes.frame_id[order].astype(str)
    rows = cameras.rows_for(boxes.frame_id[order]) if len(boxes) else np.zeros(0, np.int64)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for fid, (index, _) in frame_meta.items():  # one file per frame
            lo, hi = np.searchsorted(fids, fid, "left"), np.searchsorted(fids, fid, "right")
            sel = boxes.select(order[lo:hi])
            text = ""
            if len(sel):
                calib = read_calib(calib_dir, index)
                text = frame_lines(sel, calib, cameras, rows[lo:hi])
            (tmp / f"{index}.txt").write_text(text)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [out]
