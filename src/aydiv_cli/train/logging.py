"""Run logs: `metrics.jsonl` (one JSON object per line) and, when the `tensorboard` package
is installed (`pip install aydiv[tensorboard]`), TensorBoard event files under `tensorboard/`.

Line kinds: `step` (window means of every loss term, lr, gradient norm, frames/s), `epoch`,
`val` (summary, per-class figures, best so far), `event` (start, resume, skip, stop). Only rank 0
writes. On resume the JSONL lines after the checkpoint's step are dropped first (an atomic
rewrite, under `stale_temps`'s temporary name), so the log reads as one uninterrupted run;
TensorBoard is told to purge them too (`purge_step`).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from aydiv_cli.atomic import write_text
from aydiv_cli.stale_temps import clean_once


class RunLog:
    def __init__(self, path: Path, tb_dir: Path | None, resume_step: int | None):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        clean_once(path.parent)  # temporaries of killed runs (the resume's rewrite is atomic)
        if resume_step is None:
            path.write_text("")
        else:
            self._truncate_after(resume_step)
        self._fh = open(path, "a", buffering=1)  # noqa: SIM115 (kept open for the run)
        self.tb = None
        if tb_dir is not None:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                self.tb = None
            else:
                self.tb = SummaryWriter(str(tb_dir), purge_step=resume_step or None)

    def _truncate_after(self, step: int) -> None:
        if not self.path.exists():
            return
        kept = []
        for line in self.path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue  # a torn last line of a killed run
            if rec.get("global_step", 0) > step:
                continue
            kept.append(line)
        write_text(self.path, "".join(k + "\n" for k in kept))

    def write(self, kind: str, **fields: Any) -> dict:
        rec = {"kind": kind, "time": round(time.time(), 3), **fields}
        self._fh.write(json.dumps(rec, default=_default) + "\n")
        self._fh.flush()
        if self.tb is not None and "global_step" in fields:
            self._scalars(kind, rec, fields["global_step"])
        return rec

    def _scalars(self, kind: str, rec: dict, step: int) -> None:
        def walk(prefix, obj):
            if isinstance(obj, dict):
                for k, v in obj.items():
                    walk(f"{prefix}/{k}", v)
            elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
                self.tb.add_scalar(prefix, obj, step)

        for key in ("loss", "stats", "lr", "grad_norm", "frames_per_s", "summary", "per_class"):
            if key in rec:
                walk(f"{kind}/{key}", rec[key])

    def close(self) -> None:
        self._fh.close()
        if self.tb is not None:
            self.tb.close()


def _default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
