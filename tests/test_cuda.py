"""On an NVIDIA GPU (marker `cuda`; every test skips without CUDA): geometry ops, voxelisation
and the spconv backend agree with the CPU, the detector trains under float16 autocast with a
GradScaler and predicts, and two processes train with DDP on NCCL (with 2+ GPUs).

    python -m pytest -m cuda          # benchmarks/device_check.sh runs this
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch
from test_autocast import COMBOS, overrides
from test_train_distributed import WORKER, _free_port
from trainkit import micro_cache, micro_preset

from aydiv_cli.geometry import iou3d, points_in_boxes, rotated_nms
from aydiv_cli.model.amp import amp_policy
from aydiv_cli.model.batch import SampleBuilder, collate
from aydiv_cli.model.build import build_detector
from aydiv_cli.model.detector import LOSS_NAMES
from aydiv_cli.model.voxelize import voxelize
from aydiv_cli.preset import loader

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(not torch.cuda.is_available(), reason="needs an NVIDIA GPU with CUDA"),
]
CUDA = torch.device("cuda")


def random_boxes(n, seed):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(n, 3, generator=g) * torch.tensor([40.0, 40.0, 2.0]) - torch.tensor(
        [20.0, 20.0, 1.0]
    )
    lwh = torch.rand(n, 3, generator=g) * 4 + 0.5
    yaw = (torch.rand(n, 1, generator=g) * 2 - 1) * torch.pi
    return torch.cat([xyz, lwh, yaw], 1)


def test_geometry_ops_match_the_cpu():
    a, b = random_boxes(300, 0), random_boxes(200, 1)
    torch.testing.assert_close(iou3d(a.to(CUDA), b.to(CUDA)).cpu(), iou3d(a, b), atol=1e-5, rtol=0)
    scores = torch.rand(300, generator=torch.Generator().manual_seed(2))
    keep_cpu = rotated_nms(a, scores, 0.1, 300, 100)
    keep_gpu = rotated_nms(a.to(CUDA), scores.to(CUDA), 0.1, 300, 100).cpu()
    assert torch.equal(keep_gpu, keep_cpu) and keep_cpu.numel() > 10
    pts = torch.rand(5000, 3) * 40 - 20
    assert torch.equal(points_in_boxes(pts.to(CUDA), a.to(CUDA)).cpu(), points_in_boxes(pts, a))


def test_voxelisation_matches_the_cpu():
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(20000, 4, generator=g) * torch.tensor([32.0, 51.2, 4.0, 1.0])
    pts[:, 1] -= 25.6
    batch = (torch.arange(20000) >= 12000).long()
    args = ((0.0, -25.6, 0.0, 32.0, 25.6, 4.0), (0.2, 0.2, 0.125), 5, 16000, 2)
    ref = voxelize(pts, batch, *args)
    got = voxelize(pts.to(CUDA), batch.to(CUDA), *args)
    assert torch.equal(got.coords.cpu(), ref.coords) and ref.coords.shape[0] > 1000
    torch.testing.assert_close(got.features.cpu(), ref.features)
    assert torch.equal(got.num_points.cpu(), ref.num_points)


def by_index(x, values: torch.Tensor) -> torch.Tensor:
    """Rows of `values` of a sparse tensor x in (b, z, y, x) order (the devices order differ)."""
    key = x.indices.long().cpu() @ torch.tensor([1 << 30, 1 << 20, 1 << 10, 1])
    return values.cpu()[key.argsort()]


def test_spconv_backend_on_cuda_matches_the_cpu_and_runs_under_float16_autocast():
    from aydiv_cli.model.spconv_backend import sparse_call, spconv

    g = torch.Generator().manual_seed(0)
    flat = torch.randperm(32**3, generator=g)[:3000]
    zyx = torch.stack([flat // 1024, (flat // 32) % 32, flat % 32], 1)
    idx = torch.cat([torch.zeros(3000, 1, dtype=torch.long), zyx], 1).int()
    feats = torch.randn(3000, 16, generator=g)
    torch.manual_seed(0)
    net = spconv.SparseSequential(
        spconv.SubMConv3d(16, 32, 3, padding=1, bias=False, indice_key="s1"),
        spconv.SparseConv3d(32, 32, 3, stride=2, padding=1, bias=False),
    )
    ref = net(spconv.SparseConvTensor(feats, idx, [32, 32, 32], 1))
    net_gpu = net.to(CUDA)
    x = spconv.SparseConvTensor(feats.to(CUDA).requires_grad_(), idx.to(CUDA), [32, 32, 32], 1)
    out = net_gpu(x)
    assert torch.equal(by_index(out, out.indices), by_index(ref, ref.indices))
    torch.testing.assert_close(
        by_index(out, out.features.detach()), by_index(ref, ref.features), atol=1e-3, rtol=1e-3
    )
    with torch.autocast("cuda", dtype=torch.float16):
        half = sparse_call(net_gpu, x)
    assert half.features.dtype == torch.float16
    half.features.float().sum().backward()
    assert torch.isfinite(x.features.grad).all() and x.features.grad.abs().sum() > 0
    rel = (half.features.float() - out.features).abs().max() / out.features.abs().max()
    assert float(rel) < 1e-2


@pytest.fixture(scope="module")
def frames():
    src = loader.load("synth-tiny").preset.source.create("source")
    return list(src.frames("train", "00000", limit=3))[1:]


@pytest.mark.parametrize("combo", COMBOS, ids=["-".join(c) for c in COMBOS])
def test_detector_trains_under_float16_autocast_with_a_grad_scaler(combo, frames):
    policy = amp_policy(True, CUDA)
    assert policy.dtype == torch.float16
    torch.manual_seed(0)
    loaded = loader.load("synth-tiny", overrides(*combo))
    det = build_detector(loaded).to(CUDA).train()
    batch = collate([SampleBuilder.for_preset(loaded)(f) for f in frames]).to(CUDA)
    opt = torch.optim.AdamW(det.parameters(), lr=1e-3)
    scaler = policy.grad_scaler()
    for _ in range(3):
        with policy.autocast():
            out = det(batch)
        for k in (*LOSS_NAMES, "total"):
            assert out[k].dtype == torch.float32 and torch.isfinite(out[k]), k
        opt.zero_grad(set_to_none=True)
        scaler.scale(out["total"]).backward()
        scaler.step(opt)
        scaler.update()
    assert all(torch.isfinite(p).all() for p in det.parameters())
    det.eval()
    with policy.autocast():
        preds = det.predict(batch)
    for p in preds:
        assert p["boxes"].dtype == torch.float32 and torch.isfinite(p["boxes"]).all()
        assert ((p["scores"] > 0) & (p["scores"] <= 1)).all()


@pytest.mark.skipif(torch.cuda.device_count() < 2, reason="needs 2+ GPUs")
def test_two_processes_train_with_ddp_on_nccl(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    script = tmp_path / "worker.py"
    script.write_text(WORKER.replace("workers=1,", "workers=1, device='cuda',"))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
           str(script), str(preset), str(cache), str(tmp_path / "run"), str(tmp_path)]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rec = [json.loads((tmp_path / f"rank{i}.json").read_text()) for i in (0, 1)]
    assert rec[0]["world"] == rec[1]["world"] == 2
    p0, p1 = (torch.load(tmp_path / f"rank{i}.pt", weights_only=True) for i in (0, 1))
    for name, v in p0.items():  # DDP keeps the replicas identical
        torch.testing.assert_close(v, p1[name], rtol=0, atol=0)
