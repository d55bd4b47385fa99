"""`source: kitti` — the KITTI 3D object benchmark (velodyne + image_2 + calib + label_2).

Layout (`--source-dir` is the folder holding `training/` and `testing/`):

    training/{velodyne/NNNNNN.bin, image_2/NNNNNN.png, calib/NNNNNN.txt, label_2/NNNNNN.txt}
    testing/{velodyne, image_2, calib}           (no labels)
    ImageSets/<name>.txt                          (optional: one index per line)

Splits: `training` and `testing` are every frame of that folder (the indices of
`velodyne/*.bin`). Each `ImageSets/<name>.txt` adds a split `<name>` holding the listed
indices, read from `testing/` when `<name>` is in `testing_split_files` (default `test`)
and from `training/` otherwise, so OpenPCDet's train.txt / val.txt / test.txt give the
`train` / `val` / `test` splits. `training` is labelled (every frame needs its label_2 file);
`testing` is not.

Work units: the split's indices in sorted order, cut into chunks of `frames_per_unit`, each
named `<first index>-<last index>` (e.g. `000000-000499`). KITTI frames have no time:
segment = the index, timestamp 0, frame_id `<index>/0`, pose identity.

Frame: points x, y, z, reflectance (float32, already in [0, 1]); one camera per entry of
`cameras` with its PNG bytes as they are; boxes from label_2 without DontCare rows (see
`aydiv_cli.sources.kitti_format` for the conventions), category = the KITTI type, label by
`labels` (default Car / Pedestrian / Cyclist; Van, Person_sitting, Truck, Tram, Misc are
kept unlabelled, as KITTI evaluation ignores rather than counts them), num_points counted
in the sweep, difficulty by KITTI's rules, truncation / occlusion / alpha / bbox2d as given,
track_id `<index>_<row>`.

Bad input (a truncated .bin, a missing or malformed calib, label or image) skips that
frame under `--on-error skip`.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field

from aydiv_cli.contracts.source import SourceStage, WorkUnit
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import BASE_POINT_FEATURES, Boxes, CameraImage, Frame
from aydiv_cli.registry import StageConfig
from aydiv_cli.safe_names import path_component
from aydiv_cli.sources.common import (
    BadFile,
    chunk_units,
    count_points,
    image_size,
    map_labels,
    read_bytes,
)
from aydiv_cli.sources.kitti_format import difficulty, labels_to_boxes, parse_calib, parse_labels

FOLDERS = ("training", "testing")
LABELLED_FOLDER = "training"
DEFAULT_LABELS: dict[str, str | None] = {
    "Car": "Car",
    "Pedestrian": "Pedestrian",
    "Cyclist": "Cyclist",
    "Van": None,
    "Truck": None,
    "Person_sitting": None,
    "Tram": None,
    "Misc": None,
}


class KittiConfig(StageConfig):
    labels: dict[str, str | None] = Field(
        default_factory=lambda: dict(DEFAULT_LABELS),
        description="KITTI type -> preset class (the whole table); unlisted or null = unlabelled",
    )
    cameras: list[Literal["image_2", "image_3"]] = Field(
        default_factory=lambda: ["image_2"],
        min_length=1,
        description="camera folders to store (image_2 = left colour, P2; image_3 = right, P3)",
    )
    image_sets: str = Field(
        "ImageSets", description="folder of <split>.txt index lists (relative to --source-dir)"
    )
    testing_split_files: list[str] = Field(
        default_factory=lambda: ["test"],
        description="ImageSets split names whose indices are read from testing/",
    )
    frames_per_unit: int = Field(500, ge=1, description="frames per work unit / cache shard")


class KittiSource(SourceStage):
    """KITTI 3D object: velodyne sweeps, image_2 (and optionally image_3), label_2 boxes."""

    name: ClassVar[str] = "kitti"
    Config: ClassVar[type[KittiConfig]] = KittiConfig

    def __init__(self, config: KittiConfig | None = None, source_dir=None, on_error="fail"):
        super().__init__(config, source_dir=source_dir, on_error=on_error)
        self._units: dict[str, dict[str, tuple[WorkUnit, str, list[str]]]] = {}

    @cached_property
    def _splits(self) -> dict[str, tuple[str, Path | None]]:
        """split name -> (folder, index list file or None for the whole folder)."""
        out: dict[str, tuple[str, Path | None]] = {}
        for folder in FOLDERS:
            if (self.source_dir / folder / "velodyne").is_dir():
                out[folder] = (folder, None)
        sets = self.source_dir / self.config.image_sets
        for file in sorted(sets.glob("*.txt")) if sets.is_dir() else ():
            if file.stem in FOLDERS:
                continue
            path_component(file.stem, "split name", file)
            folder = "testing" if file.stem in self.config.testing_split_files else "training"
            out[file.stem] = (folder, file)
        return out

    def splits(self) -> list[str]:
        return list(self._splits)

    def point_features(self) -> tuple[str, ...]:
        return BASE_POINT_FEATURES

    def _indices(self, split: str) -> tuple[str, list[str]]:
        if split not in self._splits:
            raise UsageError(f"kitti has no split {split!r} (it has: {', '.join(self._splits)})")
        folder, listing = self._splits[split]
        if listing is None:
            stems = (p.stem for p in (self.source_dir / folder / "velodyne").glob("*.bin"))
            return folder, sorted(stems)
        try:
            entries = {s.strip() for s in listing.read_text().split() if s.strip()}
        except (OSError, UnicodeDecodeError) as e:
            raise BadFile(listing, f"cannot read the index list ({e})") from None
        return folder, sorted(path_component(s, "frame index", listing) for s in entries)

    def split_folder(self, split: str) -> Path:
        """The folder (`training/` or `testing/`) a split's frames are read from."""
        if split not in self._splits:
            raise UsageError(f"kitti has no split {split!r} (it has: {', '.join(self._splits)})")
        return self.source_dir / self._splits[split][0]

    def _plan(self, split: str) -> dict[str, tuple[WorkUnit, str, list[str]]]:
        """unit name -> (unit, folder, indices), computed once per split."""
        if split not in self._units:
            try:
                folder, indices = self._indices(split)
            except BadFile as e:
                self.problem(e.path, e.message)
                folder, indices = "training", []
            self._units[split] = {
                u.name: (u, folder, chunk)
                for u, chunk in chunk_units(indices, self.config.frames_per_unit)
            }
        return self._units[split]

    def units(self, split: str) -> list[WorkUnit]:
        return [u for u, _, _ in self._plan(split).values()]

    def frames(self, split: str, unit: str, limit: int | None = None) -> Iterator[Frame]:
        plan = self._plan(split)
        if unit not in plan:
            raise UsageError(f"kitti split {split!r} has no unit {unit!r}")
        _, folder, indices = plan[unit]
        if limit is not None:
            indices = indices[: max(limit, 0)]
        for index in indices:
            try:
                frame = self.frame(folder, index)
            except BadFile as e:
                self.problem(e.path, e.message)
                continue
            yield frame

    def frame(self, folder: str, index: str) -> Frame:
        """One KITTI frame of `folder` (training / testing) by its index string."""
        base = self.source_dir / folder
        velo = base / "velodyne" / f"{index}.bin"
        try:
            size = velo.stat().st_size
            if size % 16:
                raise BadFile(
                    velo, f"truncated: {size} bytes is not a multiple of 16 (4 float32 a point)"
                )
            points = np.fromfile(velo, dtype="<f4").reshape(-1, 4).astype(np.float32, copy=False)
        except FileNotFoundError:
            raise BadFile(velo, "missing file") from None
        except OSError as e:
            raise BadFile(velo, f"cannot read ({e.strerror or e})") from None
        calib_path = base / "calib" / f"{index}.txt"
        calib = parse_calib(_text(calib_path), calib_path)
        cameras = []
        for name in self.config.cameras:
            png_path = base / name / f"{index}.png"
            png = read_bytes(png_path)
            width, height = image_size(png, "png", png_path)
            K, T = calib.camera(int(name[-1]), calib_path)
            cameras.append(CameraImage(name, png, "png", width, height, K, np.zeros(5), T))
        boxes = Boxes.empty()
        if folder == LABELLED_FOLDER:
            label_path = base / "label_2" / f"{index}.txt"
            boxes = self._boxes(parse_labels(_text(label_path), label_path), calib, points, index)
        return Frame(f"{index}/0", index, 0, np.eye(4), points, BASE_POINT_FEATURES, cameras, boxes)

    def _boxes(self, labels, calib, points: np.ndarray, index: str) -> Boxes:
        labels = labels.without_dont_care()
        params = labels_to_boxes(labels, calib)
        n = len(labels)
        return Boxes(
            params,
            map_labels(labels.type, self.config.labels),
            labels.type,
            count_points(points, params),
            difficulty(labels.bbox, labels.occluded, labels.truncated),
            np.char.add(f"{index}_", np.char.zfill(np.arange(n).astype(str), 2)).astype(object)
            if n
            else np.zeros(0, object),  # zfill fails on an empty array (no labels is valid)
            truncation=labels.truncated,
            occlusion=labels.occluded,
            alpha=labels.alpha,
            bbox2d=labels.bbox,
        )


def _text(path: Path) -> str:
    try:
        return read_bytes(path).decode("utf-8")
    except UnicodeDecodeError:
        raise BadFile(path, "not a text file") from None
