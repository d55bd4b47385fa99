"""`aydiv show`'s own work per frame: read one cached frame, draw its BEV and camera pictures
(LiDAR by depth, all ground truth) and write them as PNG (JSON lines; start-up not counted).

    python benchmarks/bench_show.py [--preset synth-tiny] [--split val] [--cache-dir DIR]
        [--source-dir DIR] [--frames 5] [--repeat 3]

A synthetic preset's split is generated into a temporary cache when `--cache-dir` has none;
a real preset needs `--source-dir` (converted first into the temporary cache). One line
per preset: median seconds per frame over `--repeat` passes of `--frames` frames, the
frame's points and cameras, the pictures' total pixels and bytes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="synth-tiny")
    ap.add_argument("--split", default="val")
    ap.add_argument("--cache-dir", type=Path)
    ap.add_argument("--source-dir", type=Path)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    import cv2
    import torch

    from aydiv_cli.cache.reader import open_split
    from aydiv_cli.console import Output
    from aydiv_cli.convert import convert_split
    from aydiv_cli.preset import loader
    from aydiv_cli.show import show_frame

    torch.set_num_threads(1)
    loaded = loader.load(args.preset)
    tmp = Path(tempfile.mkdtemp(prefix="bench-show-"))
    cache_dir = args.cache_dir or tmp / "cache"
    cache = open_split(cache_dir, loaded.preset.dataset.name, args.split)
    if cache is None:
        convert_split(loaded, cache_dir, args.split, Output(True), source_dir=args.source_dir)
        cache = open_split(cache_dir, loaded.preset.dataset.name, args.split)
    n = min(args.frames, len(cache))
    per_pass, files = [], []
    for _ in range(args.repeat):  # a loop over timed passes
        t0 = time.perf_counter()
        for i in range(n):
            files = show_frame(cache, args.split, loaded.preset, tmp / "out", index=i).files
        per_pass.append((time.perf_counter() - t0) / n)
    frame = cache[n - 1]
    pictures = [cv2.imread(str(p)) for p in files]
    rec = {
        "bench": "show_frame",
        "preset": args.preset,
        "split": args.split,
        "frames": n,
        "repeat": args.repeat,
        "points": int(len(frame.points)),
        "cameras": [f"{c.name} {c.width}x{c.height}" for c in frame.cameras],
        "picture_pixels": int(sum(p.shape[0] * p.shape[1] for p in pictures)),
        "picture_bytes": int(sum(p.stat().st_size for p in files)),
        "seconds_per_frame_median": round(statistics.median(per_pass), 4),
        "threads": 1,
    }
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()
