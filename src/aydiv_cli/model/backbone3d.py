"""Sparse 3D CNN (Voxel R-CNN's VoxelBackBone8x) and height compression to the BEV.

    conv_input  SubM 3x3x3  F -> c1
    level 1     blocks[0] SubM(c1)                                  stride 1
    level 2     SparseConv s2 (c1 -> c2), blocks[1] SubM(c2)         stride 2
    level 3     SparseConv s2 (c2 -> c3), blocks[2] SubM(c3)         stride 4
    level 4     SparseConv s2 pad (0,1,1) (c3 -> c4), blocks[3] SubM  stride 8
    conv_out    SparseConv (3,1,1) stride (2,1,1) (c4 -> out)       then height compression

Each conv is followed by BatchNorm1d (eps 1e-3) and ReLU, as in OpenPCDet. The levels are
run one at a time so that the detector can fuse image features into a level's voxels
(`extra_channels`: the input of the next conv grows by that many channels).

Voxel centres per level are exact: every conv maps output index o to the input index under
its kernel centre `o * s - p + (k - 1) / 2`, so level-l voxel o along an axis has its centre
at `scale * o + offset` original-voxel units (+0.5 for the voxel's own centre). OpenPCDet's
`get_voxel_centers` uses `(o + 0.5) * stride`, off by up to 3.5 voxels at level 4.
"""

from __future__ import annotations

import torch
from torch import nn

from aydiv_cli.model.config import Backbone3DConfig
from aydiv_cli.model.spconv_backend import sparse_call, spconv


def _bn(c: int, momentum: float) -> nn.BatchNorm1d:
    return nn.BatchNorm1d(c, eps=1e-3, momentum=momentum)


def _subm(cin: int, cout: int, key: str, m: float) -> spconv.SparseSequential:
    return spconv.SparseSequential(
        spconv.SubMConv3d(cin, cout, 3, padding=1, bias=False, indice_key=key),
        _bn(cout, m),
        nn.ReLU(),
    )


def _down(cin, cout, k, s, p, key, m) -> spconv.SparseSequential:
    return spconv.SparseSequential(
        spconv.SparseConv3d(cin, cout, k, stride=s, padding=p, bias=False, indice_key=key),
        _bn(cout, m),
        nn.ReLU(),
    )


def _triple(v) -> tuple[int, int, int]:
    return tuple(v) if isinstance(v, (tuple, list)) else (v, v, v)


class SparseBackbone3D(nn.Module):
    """Sparse 3D CNN over a (Z, Y, X) voxel grid; reports channels, strides and spatial shapes."""

    # (kernel, stride, padding) of the strided conv of levels 2..4, in (z, y, x)
    DOWN = {2: (3, 2, 1), 3: (3, 2, 1), 4: (3, 2, (0, 1, 1))}

    def __init__(
        self,
        in_channels: int,
        grid_zyx: tuple[int, int, int],
        cfg: Backbone3DConfig,
        extra_channels: dict[int, int] | None = None,
        bn_momentum: float = 0.01,
    ):
        super().__init__()
        extra = extra_channels or {}
        m = bn_momentum
        c = cfg.channels
        self.grid_zyx = tuple(int(g) for g in grid_zyx)
        self.conv_input = _subm(in_channels, c[0], "subm1", m)
        self.levels = nn.ModuleList()
        shapes = [self.grid_zyx]
        # affine map level index -> original voxel index (scale, offset) per axis (z, y, x)
        affine = [((1, 1, 1), (0.0, 0.0, 0.0))]
        for lvl in range(1, 5):
            cin = (c[lvl - 2] + extra.get(lvl - 1, 0)) if lvl > 1 else c[0]
            layers = []
            if lvl > 1:
                k, s, p = (_triple(v) for v in self.DOWN[lvl])
                layers.append(_down(cin, c[lvl - 1], k, s, p, f"spconv{lvl}", m))
                shapes.append(
                    tuple((shapes[-1][a] + 2 * p[a] - k[a]) // s[a] + 1 for a in range(3))
                )
                sc, off = affine[-1]
                affine.append(
                    (
                        tuple(sc[a] * s[a] for a in range(3)),
                        tuple(off[a] + sc[a] * ((k[a] - 1) / 2 - p[a]) for a in range(3)),
                    )
                )
            nb = cfg.blocks[lvl - 1]
            for _ in range(nb):
                layers.append(_subm(c[lvl - 1], c[lvl - 1], f"subm{lvl}", m))
            if not layers:  # level 1 with no blocks: identity
                layers.append(spconv.SparseSequential())
            self.levels.append(spconv.SparseSequential(*layers))
        self.level_shapes = shapes  # per level (Z, Y, X)
        self.level_affine = affine
        self.level_channels = list(c)
        self.level_strides = [1, 2, 4, 8]
        cin_out = c[3] + extra.get(4, 0)
        self.conv_out = _down(cin_out, cfg.out_channels, (3, 1, 1), (2, 1, 1), 0, "spconv_down2", m)
        z4 = shapes[3][0]
        self.bev_depth = (z4 - 3) // 2 + 1
        if self.bev_depth < 1:
            raise ValueError(
                f"the voxel grid has {self.grid_zyx[0]} cells in z: too few for the 3D CNN "
                "(level 4 needs at least 3)"
            )
        self.out_channels = cfg.out_channels * self.bev_depth  # after height compression
        self.bev_shape = shapes[3][1:]  # (H, W) = (Y, X) at stride 8
        self.bev_stride = 8

    def input_tensor(self, features, coords, batch_size) -> spconv.SparseConvTensor:
        return spconv.SparseConvTensor(features, coords, list(self.grid_zyx), batch_size)

    def level(self, x: spconv.SparseConvTensor, lvl: int) -> spconv.SparseConvTensor:
        """Run level `lvl` (1..4); level 1 includes conv_input."""
        if lvl == 1:
            x = sparse_call(self.conv_input, x)
        return sparse_call(self.levels[lvl - 1], x)

    def to_bev(self, x: spconv.SparseConvTensor) -> torch.Tensor:
        """conv_out + height compression: (B, out * D, H, W)."""
        x = sparse_call(self.conv_out, x)
        d, h, w = x.spatial_shape
        f = x.features
        idx = x.indices.long()
        dense = f.new_zeros(x.batch_size, d, h, w, f.shape[1])
        dense[idx[:, 0], idx[:, 1], idx[:, 2], idx[:, 3]] = f
        # (B, D, H, W, C) -> (B, C * D, H, W), channel-major like spconv's dense().view()
        return dense.permute(0, 4, 1, 2, 3).reshape(x.batch_size, f.shape[1] * d, h, w)

    def voxel_centers(self, indices: torch.Tensor, lvl: int, point_range, voxel_size):
        """Metric centres (V, 3) x, y, z of level-`lvl` voxels with indices (V, 4) (b, z, y, x)."""
        sc, off = self.level_affine[lvl - 1]
        dev = indices.device
        sc = torch.tensor(sc, dtype=torch.float32, device=dev)
        off = torch.tensor(off, dtype=torch.float32, device=dev)
        zyx = indices[:, 1:4].to(torch.float32) * sc + off + 0.5
        xyz = zyx.flip(1)
        vs = torch.tensor(voxel_size, dtype=torch.float32, device=dev)
        lo = torch.tensor(point_range[:3], dtype=torch.float32, device=dev)
        return xyz * vs + lo
