"""Heading ratio: per class AP and APH (L1, L2) and APH / AP from a Waymo-metric JSON.

APH / AP is about 0.5 for correct boxes whose direction is a coin flip and 1.0 for a learned
heading. Takes the documents `aydiv eval ... --out FILE` writes and prints one JSON line per
document (append them to benchmarks/results/heading-*.jsonl):

    aydiv eval --pred p5.parquet --preset synth-tiny --cache-dir c5 \\
        --set source.config.frames.val=200 --set source.config.seed=5 --out m5.json
    python benchmarks/bench_heading.py m5.json --label "synth-tiny 32 epochs, seed-5 val" \\
        --command "aydiv train ... ; aydiv infer ... ; aydiv eval ..."
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

_KEY = re.compile(r"TYPE_([A-Z]+)_LEVEL_([12])$")


def heading_ratios(doc: dict) -> dict:
    """{class: {AP_L1, APH_L1, AP_L2, APH_L2, APH/AP_L1, APH/AP_L2}} of a Waymo metrics doc."""
    out: dict[str, dict[str, float | None]] = {}
    for key, m in doc["metrics"].items():
        hit = _KEY.search(key)
        if hit is None or not isinstance(m, dict) or "APH" not in m:
            continue
        cls, lvl = hit.group(1), hit.group(2)
        row = out.setdefault(cls, {})
        row[f"AP_L{lvl}"] = round(m["AP"], 4)
        row[f"APH_L{lvl}"] = round(m["APH"], 4)
        row[f"APH/AP_L{lvl}"] = round(m["APH"] / m["AP"], 4) if m["AP"] > 0 else None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("metrics", nargs="+", type=Path, help="metrics JSON of aydiv eval --out")
    ap.add_argument("--label", default="", help="what was measured (run, split, frames)")
    ap.add_argument("--command", default="", help="the commands that produced it")
    args = ap.parse_args(argv)
    for path in args.metrics:
        try:
            doc = json.loads(path.read_text())
            classes = heading_ratios(doc)
        except (OSError, ValueError, KeyError) as e:
            print(f"{path}: not an aydiv eval metrics JSON ({e})", file=sys.stderr)
            return 1
        frames = doc.get("details", {}).get("num_frames")
        line = {"bench": "heading", "label": args.label, "metrics_file": str(path)}
        line.update({"frames": frames, "classes": classes, "command": args.command})
        print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
