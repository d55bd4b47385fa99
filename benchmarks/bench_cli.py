"""CLI start-up: wall seconds of short commands in fresh processes, this tree vs a base tree.

    python benchmarks/bench_cli.py --base /tmp/base-daily/src --rounds 7
    python benchmarks/bench_cli.py --base /tmp/base-startup/src --command help --command eval-help

Rounds alternate the trees (ABAB) and the summary gives medians and their ratio, so that a
shared machine's load hits both alike. One JSON line per run and per summary on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = {
    "presets-list-json": ["presets", "list", "--json"],
    "help": ["--help"],
    "eval-help": ["eval", "--help"],
}


def emit(rec: dict) -> None:
    print(json.dumps(rec), flush=True)


def one(tree: str, src: Path | None, name: str) -> float:
    env = dict(os.environ, OMP_NUM_THREADS="1", COLUMNS="100")
    if src is not None:
        env["PYTHONPATH"] = str(src)
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "aydiv_cli", *COMMANDS[name]], env=env,
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    wall = time.perf_counter() - t
    if res.returncode:
        raise SystemExit(f"{tree} {name} failed: {res.stderr[-2000:]}")
    emit({"kind": "cli_startup", "tree": tree, "command": name, "wall_s": round(wall, 4)})
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, required=True, help="the base tree's src folder")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--command", action="append", choices=sorted(COMMANDS),
                    help="time only these (repeatable; default all)")  # fmt: skip
    args = ap.parse_args()
    for name in args.command or COMMANDS:
        walls: dict[str, list[float]] = {"base": [], "change": []}
        for _ in range(args.rounds):
            walls["base"].append(one("base", args.base, name))
            walls["change"].append(one("change", None, name))
        med = {k: statistics.median(v) for k, v in walls.items()}
        emit({"kind": "cli_startup_summary", "command": name, "rounds": args.rounds,
              "base_median_s": round(med["base"], 4), "change_median_s": round(med["change"], 4),
              "change_over_base": round(med["change"] / med["base"], 3)})  # fmt: skip


if __name__ == "__main__":
    main()
