"""spconv's CPU sparse convs vs the same rule-book as one gather, per-offset matmuls, one scatter.

    python benchmarks/bench_sparse_conv.py --threads 1 --repeat 7

Issue 13 asked whether spconv's CPU convolution (a C++ loop over kernel offsets, each a
gather, a torch matmul and a scatter-add) gets faster written as one `index_select` of all
pairs' input rows, one matmul per offset into one buffer and one `index_add_` into the
output (forward and backward, spconv's own `indice_pairs` reused). This script captures the
rule-books of every sparse conv of one synth-tiny training forward (the preset's 3D
backbone on real voxels), runs forward + backward of each layer both ways on the same
inputs, and prints one JSON line per layer (median milliseconds of `--repeat`, the largest
difference of output and gradients) and a total line. Measured on the shared 2-core machine:
the torch form is exact (differences 0.0) but about 2x slower, because torch's CPU scatter
(`index_add_`, `index_put_(accumulate=True)`, `scatter_add_`) of ~10^5 rows x 16 channels
costs more than spconv's whole layer; so aydiv keeps spconv on the CPU.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))


def rulebook(pairs, pair_num, subm: bool):
    """(input rows, output rows, pairs per offset, centre offset or None) of spconv's pairs
    (2, K, N); a submanifold conv counts only offsets before the centre, offset K-1-k holding
    k's pairs swapped."""
    counts = pair_num.long()
    c = pairs.shape[1] // 2
    if subm:
        counts = torch.cat([counts[:c], counts.new_zeros(1), counts[:c].flip(0)])
    valid = torch.arange(pairs.shape[2])[None] < counts[:, None]
    return pairs[0][valid].long(), pairs[1][valid].long(), counts.tolist(), c if subm else None


class GatherScatterConv(torch.autograd.Function):
    """out = scatter-add over pairs of (gathered rows @ W_offset) (+ f @ W_centre if subm)."""

    @staticmethod
    def forward(ctx, f, filters, rb, num_out: int):
        rows_in, rows_out, counts, centre = rb
        cout, cin = filters.shape[0], filters.shape[-1]
        w = filters.reshape(cout, -1, cin)  # KRSC: (C_out, K, C_in)
        x = f.index_select(0, rows_in)
        y = x.new_empty(x.shape[0], cout)
        s = 0
        for k, m in enumerate(counts):
            if m:
                torch.mm(x[s : s + m], w[:, k].t(), out=y[s : s + m])
                s += m
        out = f @ w[:, centre].t() if centre is not None else f.new_zeros(num_out, cout)
        out.index_add_(0, rows_out, y)
        ctx.save_for_backward(f, filters, x)
        ctx.rb = rb
        return out

    @staticmethod
    def backward(ctx, g):
        f, filters, x = ctx.saved_tensors
        rows_in, rows_out, counts, centre = ctx.rb
        cout, cin = filters.shape[0], filters.shape[-1]
        w = filters.reshape(cout, -1, cin)
        g = g.contiguous()
        gy = g.index_select(0, rows_out)
        gw = torch.zeros_like(w)
        dx = x.new_empty(x.shape)
        s = 0
        for k, m in enumerate(counts):
            if m:
                gw[:, k] = gy[s : s + m].t() @ x[s : s + m]
                torch.mm(gy[s : s + m], w[:, k], out=dx[s : s + m])
                s += m
        if centre is not None:
            gf = g @ w[:, centre]
            gw[:, centre] = g.t() @ f
        else:
            gf = f.new_zeros(f.shape)
        gf.index_add_(0, rows_in, dx)
        return gf, gw.reshape(filters.shape), None, None


def capture(cache_dir: Path) -> list[tuple]:
    """(subm, features, filters, pairs, pair counts, outputs) of every sparse conv of one
    synth-tiny training forward."""
    import spconv.pytorch.functional as fsp
    from bench_speed import _api, _batches

    import aydiv_cli.model.spconv_backend  # noqa: F401  (the CPU shim)

    load, build_detector, _, _ = _api()
    loaded = load("synth-tiny", [])
    batches, _ = _batches(loaded, cache_dir, 1)
    model = build_detector(loaded).train()
    caps = []
    originals = {n: getattr(fsp, n) for n in ("indice_subm_conv", "indice_conv")}
    for name, fn in originals.items():

        def spy(*a, _fn=fn, _subm=name == "indice_subm_conv", **k):
            caps.append((_subm, a[0].detach().clone(), a[1].detach().clone(), a[2], a[3], a[4]))
            return _fn(*a, **k)

        setattr(fsp, name, spy)
    try:
        model(batches[0])
    finally:
        for name, fn in originals.items():
            setattr(fsp, name, fn)
    return caps


def compare_layer(subm, f, w, pairs, num, n_out, repeat: int) -> dict:
    """Forward + backward of one captured conv both ways: median ms, largest difference."""
    import spconv.pytorch.functional as fsp
    from spconv.core import ConvAlgo

    g = torch.randn(n_out, w.shape[0], generator=torch.Generator().manual_seed(0))
    fn = fsp.SubMConvFunction.apply if subm else fsp.SparseConvFunction.apply
    rb = rulebook(pairs, num, subm)

    def run(conv):
        ff, ww = f.clone().requires_grad_(), w.clone().requires_grad_()
        out = conv(ff, ww)
        out.backward(g)
        return out, ff.grad, ww.grad

    ways = (
        lambda ff, ww: fn(ff, ww, pairs, num, n_out, ConvAlgo.Native),
        lambda ff, ww: GatherScatterConv.apply(ff, ww, rb, n_out),
    )
    diff = max(float((a - b).abs().max()) for a, b in zip(run(ways[0]), run(ways[1]), strict=True))
    times: list[list[float]] = [[], []]
    for _ in range(repeat):  # interleaved
        for i, way in enumerate(ways):
            t = time.perf_counter()
            run(way)
            times[i].append(time.perf_counter() - t)
    ms = [statistics.median(t) * 1e3 for t in times]
    return {"kind": "layer", "subm": bool(subm), "voxels": f.shape[0],
            "channels": [f.shape[1], w.shape[0]], "outputs": int(n_out),
            "spconv_ms": round(ms[0], 2), "gather_scatter_ms": round(ms[1], 2),
            "max_diff": diff}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--cache-dir", type=Path, default=Path("aydiv-data/cache"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    totals = [0.0, 0.0]
    for layer in capture(args.cache_dir):
        rec = compare_layer(*layer, repeat=args.repeat)
        totals[0] += rec["spconv_ms"]
        totals[1] += rec["gather_scatter_ms"]
        print(json.dumps(rec), flush=True)
    print(json.dumps({"kind": "total", "threads": args.threads, "spconv_ms": round(totals[0], 1),
                      "gather_scatter_ms": round(totals[1], 1),
                      "ratio": round(totals[1] / totals[0], 2)}), flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
