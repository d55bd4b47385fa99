"""convert -> train -> infer --format <native> -> eval, through the CLI, for KITTI, Argoverse 2
and Waymo: on the real sample files (shared/fixtures; skipped when absent) and on synthetic
scenes written in each native layout. Each preset's own model (image branch, SFFA, VGA
included) at toy sizes through --set, 2 steps on one frame a step."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.feather as feather
from test_source_common import fixture
from trainkit import one_thread

from aydiv_cli.submission.waymo import read_waymo
from aydiv_cli.testing import write_av2_log, write_kitti_frame, write_waymo_segment
from aydiv_cli.testing.scenes import av2_cameras, kitti_cameras, synth_frames, waymo_cameras

AV2_LOG = "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
SMALL = [
    "model.voxel.voxel_size=[0.4,0.4,0.15]",
    "model.voxel.max_voxels={train: 8000, test: 8000}",
    "model.backbone3d={channels: [4, 8, 8, 8], blocks: [1, 1, 1, 1], out_channels: 8}",
    "model.bev={layer_nums: [1, 1], layer_strides: [1, 2], num_filters: [8, 8], "
    "upsample_strides: [1, 2], num_upsample_filters: [8, 8]}",
    "model.rpn.train={pre_max: 500, post_max: 32, iou: 0.8}",
    "model.rpn.test={pre_max: 200, post_max: 16, iou: 0.7}",
    "model.roi_head.grid_size=2",
    "model.roi_head.pool_levels=[{level: 4, query_range: [1, 1, 1], radius: 2.4, nsample: 4, "
    "mlp: [8]}]",
    "model.roi_head.image_pool={query_range: [1, 1, 1], radius: 2.4, nsample: 4, mlp: [8]}",
    "model.roi_head.shared_fc=[16]",
    "model.roi_head.cls_fc=[16]",
    "model.roi_head.reg_fc=[16]",
    "model.roi_head.sampler.rois_per_image=16",
    "model.roi_head.score_thresh=0.0",
    "model.image.size=[64, 48]",
    "model.image_backbone.config={embed_dim: 8, depths: [2], heads: 2, window: 4, "
    "out_channels: 8, out_stride: 4, depth_dim: 8, drop_path: 0.0}",
    "model.fusion.config={out_channels: 8, dim: 8, heads: 1, neighbourhood: 3, voxel_level: 4}",
    "model.roi_fusion.config={filters: 8, gate_hidden: 8}",
    "augment.gt_sampling.enabled=false",
    "train.batch_size=1",
    "train.val.every=0",
    "train.log_every=1",
]
RANGE = {  # a 51.2 m x 51.2 m window of each dataset's ego frame
    "kitti": "[0.0,-25.6,-3.0,51.2,25.6,3.0]",
    "av2": "[-25.6,-25.6,-2.0,25.6,25.6,4.0]",
    "waymo": "[-25.6,-25.6,-2.0,25.6,25.6,4.0]",
}
KEYS = {  # native metric keys eval must report
    "kitti": ("Car_3d/moderate_R40", {"Car_3d", "Car_bev", "Pedestrian_3d", "Cyclist_bev"}),
    "av2": ("mCDS", {"AVERAGE_METRICS", "REGULAR_VEHICLE", "PEDESTRIAN"}),
    "waymo": ("mAPH_L2", {"OBJECT_TYPE_TYPE_VEHICLE_LEVEL_2", "OBJECT_TYPE_TYPE_CYCLIST_LEVEL_1"}),
}


def aydiv(*args):
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    with one_thread():
        r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, (r.stdout[-3000:], r.stderr[-3000:])
    return r


def pipeline(tmp: Path, preset: str, source: Path, split: str, infer_extra=()):
    """Run the four commands; return (the infer JSON document, the eval JSON document)."""
    cache, run = tmp / "cache", tmp / "run"
    sets = [*SMALL, f"model.voxel.point_range={RANGE[preset]}"]
    sets += [f"dataset.splits.{role}={split}" for role in ("train", "val")]
    aydiv("convert", "--preset", preset, "--source-dir", source, "--split", split,
          "--cache-dir", cache, "--workers", "0")  # fmt: skip
    over = [a for s in sets for a in ("--set", s)]
    aydiv("train", "--preset", preset, *over, "--cache-dir", cache, "--out", run,
          "--max-steps", "2", "--workers", "0", "--threads", "1")  # fmt: skip
    log = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"]["total"] for r in log if r["kind"] == "step"]
    assert len(losses) == 2 and all(np.isfinite(losses))
    doc = json.loads(
        aydiv(
            "infer",
            "--run",
            run,
            "--cache-dir",
            cache,
            "--format",
            preset,
            *infer_extra,
            "--workers",
            "0",
            "--json",
        ).stdout  # fmt: skip
    )
    metrics = json.loads(aydiv("eval", "--run", run, "--cache-dir", cache, "--json").stdout)
    name, keys = KEYS[preset]
    assert metrics["metric"] == preset and metrics["headline"]["name"] == name
    assert keys <= set(metrics["metrics"]), sorted(metrics["metrics"])
    assert 0.0 <= metrics["headline"]["value"] <= 100.0
    return doc, metrics


def check_kitti_files(doc, indices):
    folder = Path(doc["files"]["kitti"])
    assert sorted(p.stem for p in folder.iterdir()) == sorted(indices)
    rows = [line.split() for p in folder.iterdir() for line in p.read_text().splitlines()]
    assert len(rows) == doc["boxes"] and all(len(r) == 16 for r in rows)
    assert {r[0] for r in rows} <= {"Car", "Pedestrian", "Cyclist"}


def test_kitti_fixture_end_to_end(tmp_path, monkeypatch):
    root = fixture("kitti")
    doc, _ = pipeline(tmp_path, "kitti", root, "training", ("--source-dir", root))
    assert doc["frames"] == 2
    check_kitti_files(doc, ["000000", "000001"])
    # learned depth without its checkpoint: one line saying what to run, nothing written
    from typer.testing import CliRunner

    from aydiv_cli.cli import app

    monkeypatch.chdir(tmp_path)
    args = ["train", "--preset", "kitti", "--cache-dir", "cache", "--out", "run-learned"]
    sets = [*SMALL, *(f"dataset.splits.{r}=training" for r in ("train", "val"))]
    args += [a for s in sets for a in ("--set", s)]
    r = CliRunner().invoke(app, [*args, "--set", "depth.method.name=learned"])
    assert r.exit_code == 1 and r.stderr.count("\n") == 1, r.stderr
    assert "no such checkpoint; train it: aydiv depth train --preset kitti" in r.stderr
    assert not (tmp_path / "run-learned").exists()


def test_kitti_synthetic_end_to_end(tmp_path):
    frames = synth_frames(2, kitti_cameras(), seed=3)
    for i, f in enumerate(frames):
        write_kitti_frame(tmp_path / "kitti", "training", f"{i:06d}", f)
    doc, _ = pipeline(tmp_path, "kitti", tmp_path / "kitti", "training",
                      ("--source-dir", tmp_path / "kitti"))  # fmt: skip
    check_kitti_files(doc, ["000000", "000001"])
    # an ensemble (here of one run with itself) writes the same KITTI submission layout
    pred, out = doc["files"]["predictions"], tmp_path / "ens" / "val.parquet"
    ens = aydiv("ensemble", "--pred", pred, "--pred", pred, "--out", out, "--format", "kitti",
                "--preset", tmp_path / "run" / "preset.yaml", "--source-dir", tmp_path / "kitti",
                "--cache-dir", tmp_path / "cache", "--json")  # fmt: skip
    check_kitti_files(json.loads(ens.stdout), ["000000", "000001"])


def _add_ring_jpegs(log: Path) -> None:
    """One JPEG per ring camera and sweep (no AV2 image is public), at the intrinsics size."""
    intr = feather.read_table(log / "calibration/intrinsics.feather").to_pandas()
    for sweep in (log / "sensors/lidar").glob("*.feather"):
        for cam in intr.itertuples():
            if not cam.sensor_name.startswith("ring_"):
                continue
            img = np.full((int(cam.height_px), int(cam.width_px), 3), 80, np.uint8)
            folder = log / "sensors/cameras" / cam.sensor_name
            folder.mkdir(parents=True, exist_ok=True)
            jpg = cv2.imencode(".jpg", img)[1].tobytes()
            (folder / f"{int(sweep.stem) + 5_000_000}.jpg").write_bytes(jpg)


def check_av2_feather(doc, frames):
    table = feather.read_table(doc["files"]["av2"]).to_pandas()
    assert len(table) == doc["boxes"] and table.timestamp_ns.nunique() <= frames
    assert np.allclose(table.qw**2 + table.qz**2, 1)


def test_av2_fixture_end_to_end(tmp_path):
    src = fixture("av2", "sensor", "val", AV2_LOG)
    log = tmp_path / "av2" / "val" / AV2_LOG
    shutil.copytree(src, log)
    _add_ring_jpegs(log)
    doc, metrics = pipeline(tmp_path, "av2", tmp_path / "av2", "val")
    assert doc["frames"] == 2
    check_av2_feather(doc, 2)
    assert {"mCDS@200m", "mAP@200m"} <= set(metrics["summary"])


def test_av2_synthetic_end_to_end(tmp_path):
    frames = synth_frames(2, av2_cameras(), seed=4)
    write_av2_log(tmp_path / "av2" / "val", "log-synth", frames)
    doc, _ = pipeline(tmp_path, "av2", tmp_path / "av2", "val")
    check_av2_feather(doc, 2)


def test_waymo_synthetic_end_to_end(tmp_path):
    frames = synth_frames(2, waymo_cameras(), seed=5)
    write_waymo_segment(tmp_path / "waymo" / "validation", "segment-synth", frames)
    doc, _ = pipeline(tmp_path, "waymo", tmp_path / "waymo", "validation")
    (path,) = [Path(doc["files"]["waymo"])]
    ctx, ts, boxes = read_waymo([path])
    assert len(boxes) == doc["boxes"] and set(ctx.tolist()) <= {"segment-synth"}
    assert set(boxes.label.tolist()) <= {"VEHICLE", "PEDESTRIAN", "CYCLIST"}
