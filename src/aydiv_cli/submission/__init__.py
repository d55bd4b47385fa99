"""Leaderboard submission files from a box table: one dispatch, one module per format.

    from aydiv_cli.submission import FrameInfo, check_submission, write_submission
    check_submission("kitti", classes)                        # usage errors before any work
    info = frame_info("kitti", frame_meta, cache, loaded, split, source_dir)
    paths = write_submission("kitti", boxes, out, classes=classes, frames=info)

`boxes` is a `BoxTable` of predictions in the ego frame (labels = preset class names,
scores set); `frames.meta` maps every frame to cover to its (segment, timestamp_us), in
order. Formats:

- `waymo`: `waymo.open_dataset.Objects` protobuf `.bin` (sharded when large), see `.waymo`.
- `av2`: the Argoverse 2 feather; classes must be AV2 evaluation categories, see `.av2`.
- `kitti`: a folder of `label_2`-style `<index>.txt` results; needs the cache's image_2
  calibration (`frames.cameras`) and the KITTI calib folder (`frames.calib_dir`), see `.kitti`.

`aydiv infer --format` calls this; any other command producing a `BoxTable` (an ensemble)
can call it the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from aydiv_cli.errors import UsageError
from aydiv_cli.metrics.groundtruth import FrameCameras
from aydiv_cli.predictions import BoxTable
from aydiv_cli.submission import av2, kitti, waymo

FORMATS = ("waymo", "av2", "kitti")
SUFFIX = {"waymo": ".bin", "av2": ".feather", "kitti": "_kitti"}


@dataclass(frozen=True)
class FrameInfo:
    """What the writers need beyond the boxes."""

    meta: dict[str, tuple[str, int]]  # frame_id -> (segment, timestamp_us), every frame
    cameras: FrameCameras | None = None  # kitti: image_2 calibration of every frame
    calib_dir: Path | None = None  # kitti: the split's calib/ folder (reference camera frame)


def check_submission(fmt: str, classes: list[str], source_dir: Path | None = None) -> None:
    """UsageError (exit 2) for an unknown format, classes the format cannot name, or a KITTI
    submission without the KITTI folder."""
    if fmt not in FORMATS:
        raise UsageError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    {"waymo": waymo, "av2": av2, "kitti": kitti}[fmt].check_classes(list(classes))
    if fmt == "kitti" and source_dir is None:
        raise UsageError(
            "--format kitti needs --source-dir (the KITTI folder given to aydiv convert): "
            "its calib files place boxes in the reference camera frame"
        )


def submission_path(fmt: str, predictions: Path) -> Path:
    """Default output beside a predictions file: val.parquet -> val.bin / .feather / _kitti/."""
    return predictions.with_name(predictions.stem + SUFFIX[fmt])


def frame_info(fmt, meta, cache=None, loaded=None, split=None, source_dir=None) -> FrameInfo:
    """The `FrameInfo` of a cache split (cameras and calib folder only for kitti)."""
    if fmt != "kitti":
        return FrameInfo(dict(meta))
    from aydiv_cli.metrics.groundtruth import cameras_from_cache

    source = loaded.preset.source.create("source", source_dir=source_dir)
    if not hasattr(source, "split_folder"):
        raise UsageError(f"--format kitti: the preset's source is {source.name}, not kitti")
    calib_dir = source.split_folder(split) / "calib"
    camera = getattr(loaded.preset.eval.metric.config, "camera", None)
    return FrameInfo(dict(meta), cameras_from_cache(cache, camera), calib_dir)


def write_submission(
    fmt: str, boxes: BoxTable, out: str | Path, *, classes: list[str], frames: FrameInfo
) -> list[Path]:
    """Write `boxes` as a `fmt` submission at `out`; return the files (or folder) written."""
    check_submission(fmt, classes, frames.calib_dir if fmt == "kitti" else None)
    if fmt == "waymo":
        return waymo.write_waymo(boxes, out, frames.meta, classes)
    if fmt == "av2":
        return av2.write_av2(boxes, out, frames.meta, classes)
    return kitti.write_kitti(boxes, out, frames.meta, classes, frames.cameras, frames.calib_dir)
