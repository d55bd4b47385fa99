"""Repeatable options keep every repeat: `aydiv eval --categories A --categories B`."""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from aydiv_cli.cli import app


def boxes(labels, score=None) -> pa.Table:
    n = len(labels)
    cols = {
        "frame_id": ["f/0"] * n,
        "label": labels,
        "x": [10.0 * (i + 1) for i in range(n)],
        "y": [0.0] * n,
        "z": [0.0] * n,
        "length": [4.0] * n,
        "width": [2.0] * n,
        "height": [1.5] * n,
        "yaw": [0.0] * n,
    }
    if score is None:
        cols["num_points"] = [50] * n
    else:
        cols["score"] = [score] * n
    return pa.table(cols)


def test_categories_repeats_are_the_union(tmp_path):
    pq.write_table(boxes(["VEHICLE", "PEDESTRIAN", "CYCLIST"]), tmp_path / "gt.parquet")
    pq.write_table(boxes(["VEHICLE", "PEDESTRIAN", "CYCLIST"], 0.9), tmp_path / "pred.parquet")
    args = ["eval", "--pred", tmp_path / "pred.parquet", "--gt", tmp_path / "gt.parquet",
            "--metric", "av2", "--json"]  # fmt: skip
    r = CliRunner().invoke(
        app, [str(a) for a in args] + ["--categories", "VEHICLE", "--categories", "CYCLIST,VEHICLE"]
    )
    assert r.exit_code == 0, r.stderr
    metrics = json.loads(r.stdout)["metrics"]
    assert list(metrics) == ["VEHICLE", "CYCLIST", "AVERAGE_METRICS"]
    assert metrics["VEHICLE"]["AP"] == pytest.approx(1.0) == metrics["CYCLIST"]["AP"]
