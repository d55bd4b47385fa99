"""Argoverse 2 3D detection submissions: one feather of every box (`aydiv_cli.infer.av2_table`
columns: log_id, timestamp_ns, category, tx_m ... qz, score), for the 26 evaluated
categories only: a class the evaluator does not know is refused rather than written."""

from __future__ import annotations

from pathlib import Path

from aydiv_cli.predictions import BoxTable
from aydiv_cli.sources.av2_format import CATEGORIES, NOT_EVALUATED
from aydiv_cli.submission.names import refuse_unknown

EVALUATED = tuple(c for c in CATEGORIES if c not in NOT_EVALUATED)


def check_classes(classes: list[str]) -> None:
    what = "an Argoverse 2 evaluation category (AV2 names such as REGULAR_VEHICLE, PEDESTRIAN)"
    refuse_unknown("av2", classes, EVALUATED, what)


def write_av2(
    boxes: BoxTable, out: str | Path, frame_meta: dict[str, tuple[str, int]], classes: list[str]
) -> list[Path]:
    from aydiv_cli.infer import write_av2_feather

    check_classes(classes)
    write_av2_feather(out, boxes, frame_meta)
    return [Path(out)]
