"""Dataset sources on native files of real size: frames/s per core against the I/O floor.

    OMP_NUM_THREADS=1 python benchmarks/bench_sources.py [--frames 20] [--only kitti,av2,waymo]

Native files are written by `aydiv_cli.testing` from synthetic frames (64 beams x
2048 azimuth steps, ~115k points) at each dataset's real size: KITTI a velodyne sweep and a
1242x375 PNG; AV2 a sweep and seven 2048x1550 ring JPEGs (only the matched image of each
20 Hz camera is written, so the floor reads what the source reads);
Waymo v2 a TOP 64x2650 and four 200x600 range images with two returns, the TOP pixel pose,
and five 1920x1280 JPEGs, in unsorted single-row-group files like the real ones.

One JSON line per source:
- `floor_fps`: reading every file the source reads, with the format's own reader and nothing
  else (np.fromfile / read_bytes / feather.read_table / pq.read_table of the used columns);
- `source_fps`: the source stage's `frames()` (parse, convert, count points in boxes);
- `convert_fps`: `aydiv convert`'s driver end to end, the cache shard written (zstd);
- `ratio` = floor_fps / source_fps (goal <= 3), `convert_ratio` likewise.
`waymo-staged` is the Waymo segment with a buffer of a quarter of it, as for a full-length
(~200 frame) segment under the default 1 GB: decoded once, staged per frame group.
Everything runs on one core (torch and Arrow limited to one thread); the best of
`--repeat` runs is reported, after a warm-up read so the page cache holds the files.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import torch

from aydiv_cli import registry
from aydiv_cli.console import Output
from aydiv_cli.convert import convert_split
from aydiv_cli.frames import CameraImage, Frame
from aydiv_cli.preset import loader
from aydiv_cli.preset.schema import Preset  # noqa: F401  (preset models load the registry)
from aydiv_cli.synth import SynthConfig, SynthWorld
from aydiv_cli.synth.config import CameraConfig
from aydiv_cli.synth.render import CameraModel
from aydiv_cli.testing import write_av2_log, write_kitti_frame, write_waymo_segment
from aydiv_cli.testing.scenes import av2_cameras, kitti_cameras, waymo_cameras


def camera_image(rng, width: int, height: int, fmt: str) -> bytes:
    """A photo-like image (smooth shading + texture noise) encoded as a dataset would."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    phase = rng.uniform(0, 100)
    base = 110 + 60 * np.sin((x + phase) / 97.0) * np.cos(y / 61.0)
    img = base[..., None] + rng.normal(0, 9, (height, width, 3))
    img = np.clip(img, 0, 255).astype(np.uint8)
    ext = ".png" if fmt == "png" else ".jpg"
    params = [] if fmt == "png" else [int(cv2.IMWRITE_JPEG_QUALITY), 92]
    return cv2.imencode(ext, img, params)[1].tobytes()


def with_cameras(frame: Frame, configs: list[dict], rng, fmt: str) -> Frame:
    """The frame with real-size cameras, each image its own (no two frames share bytes)."""
    cams = []
    for cfg in configs:
        model = CameraModel.from_config(CameraConfig(**cfg))
        image = camera_image(rng, model.width, model.height, fmt)
        cams.append(
            CameraImage(
                model.name, image, fmt, model.width, model.height, model.K, np.zeros(5),
                model.T_cam_from_ego,
            )
        )  # fmt: skip
    return Frame(
        frame.frame_id, frame.segment, frame.timestamp_us, frame.T_world_from_ego, frame.points,
        frame.point_features, cams, frame.boxes,
    )  # fmt: skip


def sized(configs: list[dict], sizes: dict[str, tuple[int, int]]) -> list[dict]:
    return [{**c, "width": sizes[c["name"]][0], "height": sizes[c["name"]][1]} for c in configs]


def timed(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def files_under(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


def floor_reader(name: str, root: Path):
    """Read each file the source reads with the format's own reader, nothing more."""
    files = files_under(root)

    def read():
        for p in files:
            if p.suffix == ".bin":
                np.fromfile(p, "<f4")
            elif p.suffix == ".feather":
                feather.read_table(p)
            elif p.suffix == ".parquet":
                if p.parent.name in ("lidar", "lidar_pose", "camera_image", "lidar_box"):
                    pq.ParquetFile(p).read(use_threads=False)
                else:
                    pq.read_table(p, use_threads=False)
            else:
                p.read_bytes()

    return read


def bench(name: str, root: Path, frames: int, repeat: int, work: Path, over=(), tag=None) -> dict:
    loaded = loader.load(name, list(over))
    src = loaded.preset.source.create("source", source_dir=root)
    split = src.splits()[0]
    floor = floor_reader(name, root)
    floor()  # warm the page cache

    def run_source():
        for u in src.units(split):
            for _ in src.frames(split, u.name):
                pass

    counter = iter(range(10**6))

    def run_convert():
        cache = work / f"cache-{tag or name}-{next(counter)}"
        convert_split(loaded, cache, split, Output(json_mode=True), source_dir=root)
        shutil.rmtree(cache)

    floor_s = timed(floor, repeat)
    source_s = timed(run_source, repeat)
    convert_s = timed(run_convert, repeat)
    size = sum(p.stat().st_size for p in files_under(root))
    return {
        "bench": "source",
        "source": tag or name,
        "frames": frames,
        "file_mb_per_frame": round(size / frames / 1e6, 2),
        "floor_fps": round(frames / floor_s, 2),
        "source_fps": round(frames / source_s, 2),
        "convert_fps": round(frames / convert_s, 2),
        "ratio": round(source_s / floor_s, 2),
        "convert_ratio": round(convert_s / floor_s, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--only", default="kitti,av2,waymo")
    ap.add_argument("--workdir", default=None, help="where native files go (default: a temp dir)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    registry.refresh()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench-sources-"))
    work.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    world = SynthWorld(SynthConfig(cameras=[]))  # 64 x 2048 LiDAR, 75 m
    t = time.perf_counter()
    scene = [world.frame("bench", i, f"bench-{i}", i) for i in range(args.frames)]
    setup = {"synth_s": round(time.perf_counter() - t, 1)}
    points = float(np.mean([len(f.points) for f in scene]))
    wanted = args.only.split(",")
    extra = {"points_per_frame": round(points), "threads": 1, "cpus": os.cpu_count()}

    if "kitti" in wanted:
        cams = sized(kitti_cameras(), {"image_2": (1242, 375)})
        root = work / "kitti"
        for i, f in enumerate(scene):
            write_kitti_frame(root, "training", f"{i:06d}", with_cameras(f, cams, rng, "png"))
        print(json.dumps(bench("kitti", root, args.frames, args.repeat, work) | extra | setup))

    if "av2" in wanted:
        sizes = {c["name"]: (2048, 1550) for c in av2_cameras()}
        sizes["ring_front_center"] = (1550, 2048)
        cams = sized(av2_cameras(), sizes)
        root = work / "av2"
        frames = [with_cameras(f, cams, rng, "jpeg") for f in scene]
        write_av2_log(root / "val", "bench-log", frames, previous_images=False)
        print(json.dumps(bench("av2", root, args.frames, args.repeat, work) | extra | setup))

    if "waymo" in wanted:
        sizes = {c["name"]: (1920, 1280) for c in waymo_cameras()}
        cams = sized(waymo_cameras(), sizes)
        root = work / "waymo"
        frames = [with_cameras(f, cams, rng, "jpeg") for f in scene]
        write_waymo_segment(root / "training", "bench-segment", frames)
        print(json.dumps(bench("waymo", root, args.frames, args.repeat, work) | extra | setup))
        # The same segment when it does not fit the buffer (a 200-frame segment does not fit
        # the default 1 GB): four frame groups, the unsorted files decoded once and staged.
        mb = 30.0 * args.frames / 4
        over = [f"source.config.buffer_mb={mb}"]
        line = bench("waymo", root, args.frames, args.repeat, work, over, "waymo-staged")
        print(json.dumps(line | {"buffer_mb": mb} | extra | setup))


if __name__ == "__main__":
    main()
