"""Voxel query and neighbour pooling over sparse voxel features (Voxel R-CNN's RoI pooling).

A level's non-empty voxels are indexed by their sorted linear keys `((b*Z + z)*Y + y)*X + x`.
For a query point, its voxel at that level is the one whose centre is nearest; the candidate
neighbours are the voxels within +-query_range (x, y, z) of it, looked up all at once with
one gather from a dense cell -> voxel table of the level (padded by twice the query range, so
that no bounds test is needed; `torch.searchsorted` over the sorted keys when the table would
exceed `_DENSE_CELLS`), with no loop over points or voxels; queries are processed in chunks
only to bound memory. Both lookups find the same voxels. Offsets that cannot come within
`radius` of any point of the centre voxel are dropped up front. A level remembers its last
query per (range, radius, nsample) for the same point tensors, so pools that share a level's
voxels (the LiDAR pool and the F^SFFA pool at the fusion level) search once. Of the found
voxels within `radius` metres of the point, the `nsample` nearest are kept (Voxel R-CNN
keeps the first found in scan order; nearest-first is the same set whenever fewer than
nsample are in range, and order-independent otherwise).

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
_DENSE_CELLS = 1 << 26  # largest dense lookup table (int32 cells, 256 MiB)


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
    _tables: dict = field(default_factory=dict, repr=False)  # pad -> dense table (shared)
    _memo: dict = field(default_factory=dict, repr=False)  # last query per parameters (shared)

    def with_features(self, features: torch.Tensor) -> LevelFeatures:
        """Same voxels, other features (e.g. F^SFFA at the fusion level); shares the key index."""
        out = LevelFeatures(
            features, self.indices, self.centers, self.spatial_shape, self.scale, self.offset,
            self.voxel_size, self.point_range,
        )  # fmt: skip
        out._keys, out._tables, out._memo = self._keys, self._tables, self._memo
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

    def dense_table(self, pad: tuple[int, int, int]):
        """(table, padded (Z, Y, X), batches) for cells padded by `pad` on each side, or None
        when the table would exceed `_DENSE_CELLS`. table: flat int32 voxel index, -1 empty."""
        if pad not in self._tables:
            idx = self.indices.long()
            dims = tuple(s + 2 * p for s, p in zip(self.spatial_shape, pad, strict=True))
            nb = int(idx[:, 0].max()) + 1
            table = None
            if nb * dims[0] * dims[1] * dims[2] <= _DENSE_CELLS:
                table = torch.full((nb * dims[0] * dims[1] * dims[2],), -1, dtype=torch.int32,
                                   device=idx.device)  # fmt: skip
                z, y, x = (idx[:, i + 1] + pad[i] for i in range(3))
                key = ((idx[:, 0] * dims[0] + z) * dims[1] + y) * dims[2] + x
                table[key] = torch.arange(idx.shape[0], dtype=torch.int32, device=idx.device)
            self._tables[pad] = None if table is None else (table, dims, nb)
        return self._tables[pad]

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


def _sorted_lookup(level: LevelFeatures, centre, batch, offs):
    """A (P, K) lookup: voxel index of each candidate cell (any value where not found), found."""
    keys, order = level.sorted_keys()
    shape = torch.tensor(level.spatial_shape, device=centre.device)

    def lookup(s: int, e: int):
        cand = centre[s:e, None, :] + offs[None]  # (P, K, 3)
        inb = ((cand >= 0) & (cand < shape)).all(-1)
        bz = batch[s:e, None].expand(-1, offs.shape[0])
        key = level.linear_keys(torch.cat([bz[..., None], cand], -1))
        pos = torch.searchsorted(keys, key.clamp(min=0)).clamp(max=keys.numel() - 1)
        return order[pos], inb & (keys[pos] == key)

    return lookup


def _dense_lookup(level: LevelFeatures, centre, batch, offs, query_range):
    """The same lookup as `_sorted_lookup` from the level's dense table, or None (too large).

    Centres are clamped to [-r - 1, S + r] per axis (r the query range): a centre outside
    that has no candidate inside the grid, and neither has the clamped one. The table is
    padded by 2r + 1 cells on each side, so every clamped candidate is a padded cell."""
    r = tuple(int(q) for q in reversed(tuple(query_range)))  # (z, y, x)
    pad = tuple(2 * q + 1 for q in r)
    dense = level.dense_table(pad)
    if dense is None:
        return None
    table, (dz, dy, dx), nb = dense
    dev = centre.device
    lo = -torch.tensor(r, device=dev) - 1
    hi = torch.tensor(level.spatial_shape, device=dev) + torch.tensor(r, device=dev)
    c = torch.maximum(torch.minimum(centre, hi), lo) + torch.tensor(pad, device=dev)
    kc = ((batch.long().clamp(0, nb - 1) * dz + c[:, 0]) * dy + c[:, 1]) * dx + c[:, 2]
    ko = (offs[:, 0] * dy + offs[:, 1]) * dx + offs[:, 2]
    in_batch = ((batch >= 0) & (batch < nb))[:, None]

    def lookup(s: int, e: int):
        vidx = table[kc[s:e, None] + ko[None]].long()
        return vidx.clamp(min=0), (vidx >= 0) & in_batch[s:e]

    return lookup


def query_neighbours(
    level: LevelFeatures,
    xyz: torch.Tensor,
    batch: torch.Tensor,
    query_range,
    radius: float,
    nsample: int,
    dense: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(point index, voxel index) pairs: each point's nearest `nsample` voxels within `radius`.

    `dense=False` forces the sorted-key lookup (the reference the dense table must equal)."""
    dev = xyz.device
    p = xyz.shape[0]
    empty = torch.zeros(0, dtype=torch.long, device=dev)
    if p == 0 or level.indices.shape[0] == 0:
        return empty, empty
    memo_key = (tuple(query_range), float(radius), int(nsample), dense)
    hit = level._memo.get(memo_key)
    stamp = (xyz._version, batch._version)
    if hit is not None and hit[0] is xyz and hit[1] is batch and hit[2] == stamp:
        return hit[3]
    offs = _offsets(level, query_range, radius, dev)
    k = offs.shape[0]
    centre = level.nearest_index(xyz)
    lookup = _dense_lookup(level, centre, batch, offs, query_range) if dense else None
    if lookup is None:
        lookup = _sorted_lookup(level, centre, batch, offs)
    ns = min(nsample, k)
    out_p, out_v = [], []
    step = max(1, _CHUNK // k)
    for s in range(0, p, step):  # chunks bound memory; each is fully vectorised
        e = min(p, s + step)
        vidx, found = lookup(s, e)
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
    result = torch.cat(out_p), torch.cat(out_v)
    level._memo[memo_key] = (xyz, batch, stamp, result)
    return result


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
        if pi.numel() >= 2 or (not self.training and pi.numel() > 0):
            f = self.feat_in(level.features)[vi]
            rel = (level.centers[vi] - xyz[pi]) / self.radius
            h = torch.relu(f + self.pos_in(rel))
            h = self.mlp(h)
            pooled = h.new_zeros(p, h.shape[1]).scatter_reduce(  # h's dtype (autocast)
                0, pi[:, None].expand(-1, h.shape[1]), h, reduce="amax", include_self=True
            )
        else:
            pooled = level.features.new_zeros(p, self.mid_channels)
        return self.out(pooled)
