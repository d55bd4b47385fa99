"""`aydiv eval` human output fits 80 columns (one row per class, long names wrap by class)."""

from __future__ import annotations

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from aydiv_cli.cli import app
from aydiv_cli.metrics.class_table import class_table

AV2_LABELS = [
    "REGULAR_VEHICLE", "PEDESTRIAN", "MOBILE_PEDESTRIAN_CROSSING_SIGN", "WHEELED_DEVICE",
    "ARTICULATED_BUS", "MESSAGE_BOARD_TRAILER", "BICYCLE", "CONSTRUCTION_BARREL",
]  # fmt: skip
WAYMO_LABELS = ["VEHICLE", "PEDESTRIAN", "CYCLIST", "SIGN", "VEHICLE", "PEDESTRIAN"]


def files(tmp_path, labels):
    n = len(labels)
    gt = {
        "frame_id": [f"s/{i % 3}" for i in range(n)],
        "label": labels,
        "x": [8.0 + 7 * i for i in range(n)],
        "y": [2.0 * (i % 2) for i in range(n)],
        "z": [0.0] * n,
        "length": [4.5] * n,
        "width": [2.0] * n,
        "height": [1.6] * n,
        "heading": [0.1 * i for i in range(n)],
        "num_points": [40 + i for i in range(n)],
        "difficulty": [0] * n,
    }
    pred = {k: v for k, v in gt.items() if k not in ("num_points", "difficulty")}
    pred["x"] = [x + 0.2 for x in pred["x"]]
    pred["score"] = [0.9 - 0.05 * i for i in range(n)]
    pq.write_table(pa.table(gt), tmp_path / "gt.parquet")
    pq.write_table(pa.table(pred), tmp_path / "pred.parquet")
    return ["--pred", tmp_path / "pred.parquet", "--gt", tmp_path / "gt.parquet"]


def human_lines(*args) -> list[str]:
    r = CliRunner().invoke(app, ["eval", *map(str, args)])
    assert r.exit_code == 0, r.stderr
    return (r.stdout + r.stderr).splitlines()


@pytest.mark.parametrize(
    "metric, labels, extra",
    [("waymo", WAYMO_LABELS, []), ("waymo", WAYMO_LABELS, ["--breakdown"]),
     ("av2", AV2_LABELS, [])],
)  # fmt: skip
def test_every_line_fits_80_columns(tmp_path, metric, labels, extra):
    lines = human_lines(*files(tmp_path, labels), "--metric", metric, *extra)
    gt_line = f"ground truth: {tmp_path / 'gt.parquet'}"
    assert gt_line in lines  # a path, on a line of its own: the one line that may be longer
    lines.remove(gt_line)
    assert max(len(line) for line in lines) <= 80, [ln for ln in lines if len(ln) > 80]
    text = "\n".join(lines)
    if metric == "waymo":
        assert "ALL (L2) mAPH" in text and "PEDESTRIAN L2" in text
        (row,) = [ln for ln in lines if ln.split()[:1] == ["CYCLIST"] and ln.split()[1][0] != "L"]
        assert len(row.split()) == 5  # name, L1 AP, L1 APH, L2 AP, L2 APH: one row per class
    else:
        for name in AV2_LABELS:
            assert any(ln.startswith(name) for ln in lines), name
        (avg,) = [ln for ln in lines if ln.startswith("AVERAGE_METRICS")]
        assert len(avg.split()) == 6  # AP ATE ASE AOE CDS (no GT count)


def test_a_long_name_wraps_by_class_not_by_cell():
    name = "A_CATEGORY_NAME_MUCH_TOO_LONG_FOR_ITS_COLUMN_BESIDE_SIX_NUMBERS"
    text = class_table(
        "t", "category", ["AP", "ATE", "ASE", "AOE", "CDS", "GT"],
        [("BUS", ["0.500"] * 5 + ["12"]), (name, ["0.250"] * 5 + ["123456"])],
    ).plain  # fmt: skip
    lines = text.splitlines()
    assert max(map(len, lines)) <= 80
    i = lines.index(name)  # the name alone on its line ...
    assert lines[i + 1].split() == ["0.250"] * 5 + ["123456"]  # ... its numbers, whole, next
    assert lines[i + 1].startswith(" " * 8)
    assert lines[2].split() == ["BUS"] + ["0.500"] * 5 + ["12"]
