"""Inference cost of the RoI direction branch: `Detector.predict` on one batch of val frames
with the branch on and off (the same weights for every other part), alternated in one
process on one thread, medians; one JSON line.

    python benchmarks/bench_direction_cost.py [PRESET] [ROUNDS]
"""

from __future__ import annotations

import json
import statistics
import sys
import time

import torch

from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.preset import loader

torch.set_num_threads(1)
preset = sys.argv[1] if len(sys.argv) > 1 else "synth-tiny"
on = loader.load(preset, ["source.config.frames.val=16"])
off = loader.load(
    preset,
    [
        "source.config.frames.val=16",
        "model.roi_head.direction.enabled=false",
    ],
)
src = on.preset.source.create("source")
sb = SampleBuilder.for_preset(on)
frames = list(src.frames("val", src.units("val")[0].name, limit=4))
batch = collate([sb(f) for f in frames])
torch.manual_seed(0)
a = build_detector(on).eval()
b = build_detector(off).eval()
b.load_state_dict({k: v for k, v in a.state_dict().items() if not k.startswith("direction.")})
ta, tb = [], []
with torch.no_grad():
    a.predict(batch)
    b.predict(batch)
    for _ in range(int(sys.argv[2]) if len(sys.argv) > 2 else 8):
        t = time.perf_counter()
        a.predict(batch)
        ta.append(time.perf_counter() - t)
        t = time.perf_counter()
        b.predict(batch)
        tb.append(time.perf_counter() - t)
ma, mb = statistics.median(ta), statistics.median(tb)
print(
    json.dumps(
        {
            "figure": "inference cost of the RoI direction branch",
            "preset": preset,
            "frames_per_batch": len(frames),
            "points_per_frame": round(batch.points.shape[0] / len(frames)),
            "threads": 1,
            "s_per_batch_branch_on": round(ma, 4),
            "s_per_batch_branch_off": round(mb, 4),
            "on_over_off": round(ma / mb, 3),
            "command": f"python benchmarks/bench_direction_cost.py {preset}",
            "note": "untrained weights; alternated in one process, medians",
        }
    )
)
