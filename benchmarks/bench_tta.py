"""TTA and ensembles on trained runs: mAPH L2 and time of plain vs TTA vs a two-seed ensemble.

    python benchmarks/bench_tta.py --run-a runs/s0 --run-b runs/s1 --cache-dir aydiv-data/cache

Both runs must be trained on the same preset (e.g. `aydiv train --preset synth-tiny --out
runs/s0` and the same with `--set train.seed=1 --out runs/s1`). Rows (one JSON line each,
appended to --out): `plain` (run A), `tta` (run A, the original plus `--views`, merged by
WBF), `ensemble` (runs A and B plain, fused by WBF, weights 1,1), plus `plain-b`. Time:
model seconds of inference (sum over runs for the ensemble) and the merge; all through
the `aydiv` command line, one thread. For a larger val split than the preset's 16 frames,
convert one into another cache: `aydiv convert --preset synth-tiny --set
source.config.frames.val=64 --split val --cache-dir aydiv-data/cache64`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq


def aydiv(*args) -> dict:
    cmd = [sys.executable, "-m", "aydiv_cli", *map(str, args), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{done.stderr[-2000:]}")
    return json.loads(done.stdout)


def evaluate(run: Path, pred: Path, cache: Path) -> float:
    return aydiv("eval", "--run", run, "--pred", pred, "--cache-dir", cache)["summary"]["mAPH_L2"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-a", type=Path, required=True)
    ap.add_argument("--run-b", type=Path, required=True)
    ap.add_argument("--cache-dir", type=Path, default=Path("aydiv-data/cache"))
    ap.add_argument("--views", default="flip_y,rot:-0.3927,rot:0.3927")
    ap.add_argument("--work", type=Path, default=Path("aydiv-data/bench-tta"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/tta-synth-tiny.jsonl"))
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    common = ["--cache-dir", a.cache_dir, "--workers", "0", "--threads", "1"]
    rows = []

    def infer(name, run, *extra):
        pred = a.work / f"{name}.parquet"
        doc = aydiv("infer", "--run", run, "--out", pred, *common, *extra)
        return pred, doc

    pa, da = infer("plain", a.run_a)
    pb, db = infer("plain-b", a.run_b)
    pt, dt = infer("tta", a.run_a, "--tta", a.views, "--merge", "wbf")
    pe = a.work / "ensemble.parquet"
    de = aydiv("ensemble", "--pred", pa, "--pred", pb, "--merge", "wbf", "--out", pe)

    frames = da["frames"]
    model_a = frames / da["model_frames_per_s"]
    model_b = frames / db["model_frames_per_s"]
    for name, run, pred, model_s, extra in (
        ("plain", a.run_a, pa, model_a, {}),
        ("plain-b", a.run_b, pb, model_b, {}),
        ("tta", a.run_a, pt, frames / dt["model_frames_per_s"],
         {"views": [v["view"] for v in dt["tta"]["views"]],
          "view_model_ms_per_frame": [v["model_ms_per_frame"] for v in dt["tta"]["views"]],
          "merge_s": dt["tta"]["merge_seconds"]}),
        ("ensemble", a.run_a, pe, model_a + model_b, {"merge_s": de["seconds"]}),
    ):  # fmt: skip
        rows.append({
            "bench": "tta", "row": name, "preset": "synth-tiny", "frames": frames,
            "cache_dir": str(a.cache_dir), "views_spec": a.views,
            "mAPH_L2": round(evaluate(run, pred, a.cache_dir), 4),
            "model_s": round(model_s, 2), "model_ms_per_frame": round(1000 * model_s / frames, 1),
            "boxes": pq.read_metadata(pred).num_rows, **extra,
        })  # fmt: skip
    plain = rows[0]
    for r in rows:
        r["mAPH_L2_gain"] = round(r["mAPH_L2"] - plain["mAPH_L2"], 4)
        r["time_x_plain"] = round(r["model_s"] / plain["model_s"], 2)
    with a.out.open("a") as f:
        for r in rows:
            print(json.dumps(r))
            f.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
