"""Voxel query and neighbour pooling over sparse voxel features (Voxel R-CNN's RoI pooling).

A level's non-empty voxels are indexed by their sorted linear keys `((b*Z + z)*Y + y)*X + x`.
For a query point, its voxel at that level is the one whose centre is nearest; the candidate
neighbours are the voxels within +-query_range (x, y, z) of it, looked up all at once with
`torch.searchsorted` (no loop over points or voxels; queries are processed in chunks only to
bound memory). Offsets that cannot come within `radius` of any point of the centre voxel are
dropped up front. Of the found voxels within `radius` metres of the point, the `nsample`
nearest are kept (Voxel R-CNN keeps the first found in scan order; nearest-first is the same
set whenever fewer than nsample are in range, and order-independent otherwise).

`VoxelQueryPool` is Voxel R-CNN's NeighborVoxelSAModuleMSG: h = ReLU(BN(W_f f_v) + BN(W_p
(x_v - x_g) / radius)) per (point, voxel) pair, further Linear-BN-ReLU layers, a max over the
point's neighbours (0 for a point without neighbours: every h is >= 0 after the ReLU), then
Linear-BN-ReLU. Relative positions are divided by the radius (a reading: scale-free inputs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

_CHUNK = 1 << 22  # candidate (point, offset) pairs per chunk


@dataclass
class LevelFeatures:
    """One level's sparse voxels: features, indices, metric centres and index geometry."""

    features: torch.Tensor  # (V, C)
    indices: torch.Tensor  # (V, 4) int (b, z, y, x)
    centers: torch.Tensor  # (V, 3) metres (x, y, z), augmented ego frame
    spatial_shape: tuple[int, int, int]  # (Z, Y, X)
    scale: tuple[float, float, float]  # level index -> original voxel index, per (z, y, x)
    offset: tuple[float, float, float]
    voxel_size: tuple[float, float, float]  # original voxel size (x, y, z)
    point_range: tuple[float, ...]
    _keys: tuple[torch.Tensor, torch.Tensor] | None = field(default=None, repr=False)

    def with_features(self, features: torch.Tensor) -> LevelFeatures:
        """Same voxels, other features (e.g. F^SFFA at the fusion level); shares the key index."""
        out = LevelFeatures(
            features, self.indices, self.centers, self.spatial_shape, self.scale, self.offset,
            self.voxel_size, self.point_range,
        )  # fmt: skip
        out._keys = self._keys
        return out

    def linear_keys(self, bzyx: torch.Tensor) -> torch.Tensor:
        z, y, x = self.spatial_shape
        b = bzyx[..., 0].long()
        return ((b * z + bzyx[..., 1]) * y + bzyx[..., 2]) * x + bzyx[..., 3]

    def sorted_keys(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._keys is None:
            keys = self.linear_keys(self.indices.long())
            self._keys = torch.sort(keys)
        return self._keys

    def cell_size(self) -> torch.Tensor:
        """Metric size (x, y, z) of a voxel at this level."""
        vs = torch.tensor(self.voxel_size, dtype=torch.float32)
        return vs * torch.tensor(self.scale, dtype=torch.float32).flip(0)

    def nearest_index(self, xyz: torch.Tensor) -> torch.Tensor:
        """(P, 3) long (z, y, x) level index of the voxel whose centre is nearest to each point."""
        dev = xyz.device
        lo = torch.tensor(self.point_range[:3], dtype=xyz.dtype, device=dev)
        vs = torch.tensor(self.voxel_size, dtype=xyz.dtype, device=dev)
        u = ((xyz - lo) / vs).flip(-1)  # continuous original voxel coords (z, y, x)
        sc = torch.tensor(self.scale, dtype=xyz.dtype, device=dev)
        off = torch.tensor(self.offset, dtype=xyz.dtype, device=dev)
        return torch.round((u - 0.5 - off) / sc).long()


def _offsets(level: LevelFeatures, query_range, radius: float, device) -> torch.Tensor:
    """Neighbour offsets (K, 3) (dz, dy, dx) that can reach within `radius` of the centre voxel."""
    rx, ry, rz = (int(r) for r in query_range)
    gz, gy, gx = torch.meshgrid(
        torch.arange(-rz, rz + 1),
        torch.arange(-ry, ry + 1),
        torch.arange(-rx, rx + 1),
        indexing="ij",
    )
    off = torch.stack([gz, gy, gx], -1).reshape(-1, 3)
    cell = level.cell_size().flip(0)  # (z, y, x)
    gap = ((off.abs().to(torch.float32) - 0.5).clamp(min=0) * cell).norm(dim=1)
    return off[gap <= radius].to(device)


def query_neighbours(
    level: LevelFeatures,
    xyz: torch.Tensor,
    batch: torch.Tensor,
    query_range,
    radius: float,
    nsample: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(point index, voxel index) pairs: each point's nearest `nsample` voxels within `radius`."""
    dev = xyz.device
    p = xyz.shape[0]
    empty = torch.zeros(0, dtype=torch.long, device=dev)
    if p == 0 or level.indices.shape[0] == 0:
        return empty, empty
    keys, order = level.sorted_keys()
    offs = _offsets(level, query_range, radius, dev)
    k = offs.shape[0]
    shape = torch.tensor(level.spatial_shape, device=dev)
    centre = level.nearest_index(xyz)
    ns = min(nsample, k)
    out_p, out_v = [], []
    step = max(1, _CHUNK // k)
    for s in range(0, p, step):  # chunks bound memory; each is fully vectorised
        e = min(p, s + step)
        cand = centre[s:e, None, :] + offs[None]  # (P, K, 3)
        inb = ((cand >= 0) & (cand < shape)).all(-1)
        bz = batch[s:e, None].expand(-1, k)
        key = level.linear_keys(torch.cat([bz[..., None], cand], -1))
        pos = torch.searchsorted(keys, key.clamp(min=0)).clamp(max=keys.numel() - 1)
        found = inb & (keys[pos] == key)
        vidx = order[pos]
        d = (level.centers[vidx] - xyz[s:e, None, :].to(level.centers.dtype)).norm(dim=-1)
        ok = found & (d <= radius)
        if ns < k:
            d = torch.where(ok, d, torch.full_like(d, float("inf")))
            sel = torch.topk(d, ns, dim=1, largest=False).indices
            ok = torch.gather(ok, 1, sel)
            vidx = torch.gather(vidx, 1, sel)
        pi, ki = ok.nonzero(as_tuple=True)
        out_p.append(pi + s)
        out_v.append(vidx[pi, ki])
    return torch.cat(out_p), torch.cat(out_v)


def _lbr(cin, cout, m):
    return [nn.Linear(cin, cout, bias=False), nn.BatchNorm1d(cout, eps=1e-3, momentum=m), nn.ReLU()]


class VoxelQueryPool(nn.Module):
    """Pool a level's voxel features at query points: (P, 3) -> (P, out_channels)."""

    def __init__(self, in_channels, mlp, query_range, radius, nsample, bn_momentum=0.01):
        super().__init__()
        m = bn_momentum
        self.query_range = tuple(query_range)
        self.radius = float(radius)
        self.nsample = int(nsample)
        self.feat_in = nn.Sequential(
            nn.Linear(in_channels, mlp[0], bias=False), nn.BatchNorm1d(mlp[0], eps=1e-3, momentum=m)
        )
        self.pos_in = nn.Sequential(
            nn.Linear(3, mlp[0], bias=False), nn.BatchNorm1d(mlp[0], eps=1e-3, momentum=m)
        )
        layers = []
        for a, b in zip(mlp[:-1], mlp[1:], strict=True):
            layers += _lbr(a, b, m)
        self.mlp = nn.Sequential(*layers)
        self.out = nn.Sequential(*_lbr(mlp[-1], mlp[-1], m))
        self.out_channels = mlp[-1]
        self.mid_channels = mlp[-1]

    def forward(self, level: LevelFeatures, xyz: torch.Tensor, batch: torch.Tensor) -> torch.Tensor:
        pi, vi = query_neighbours(level, xyz, batch, self.query_range, self.radius, self.nsample)
        p = xyz.shape[0]
        pooled = xyz.new_zeros(p, self.mid_channels)
        if pi.numel() >= 2 or (not self.training and pi.numel() > 0):
            f = self.feat_in(level.features)[vi]
            rel = (level.centers[vi] - xyz[pi]) / self.radius
            h = torch.relu(f + self.pos_in(rel))
            h = self.mlp(h)
            pooled = pooled.to(h.dtype).scatter_reduce(  # h: the autocast dtype under AMP
                0, pi[:, None].expand(-1, h.shape[1]), h, reduce="amax", include_self=True
            )
        return self.out(pooled)
