"""GCFAT and GC ViT: stages alternating local window attention and global-query attention.

One architecture, two sources of global queries (`query_source`):

- `"depth"` = GCFAT (AYDIV's Global Contextual Fusion Alignment Transformer). Blocks
  alternate LMSA (multi-head self-attention inside `window x window` local windows, at
  every stage's scale) and GDA (global depth attention): global query tokens come from the
  camera's (completed or sparse) depth map through a depth encoder (`DepthEncoder`, a small
  conv net whose level i has the stride of image stage i), adaptive-average-pooled to
  `window x window` at each stage's scale, linearly projected to the stage's channels,
  LayerNorm-ed (GC ViT's queries get the same LayerNorm) and split into heads. They are
  repeated for every window and attend to that window's image keys / values with a
  softmax: `GDA(x, x_d) = softmax(q_d k^T / sqrt(d) + B) v`. We read the paper's "LN" as
  the block's LayerNorm (pre-norm, as in GC ViT), so a GDA block is
  `x + DP(GDA(LN(x), x_d))`, `x + DP(MLP(LN(x)))`.
- `"image"` = GC ViT: the queries come from the image features themselves (GC ViT's global
  token generator: per stage, `num_stages - 1 - i` Fused-MBConv + 3x3/2 max-pool steps,
  then an adaptive max-pool to exactly the window size, for any input size), no depth.

Readings where the paper is silent: block j of a stage is LMSA for even j and GDA for odd j
(GC ViT's order), so a stage needs two blocks to contain a GDA; the global queries are
computed once per stage (from the stage input for GC ViT; from the depth encoder level of
that stage for GCFAT) and shared by its GDA blocks, without a per-block query projection
(GC ViT); depth is normalised to `min_depth / max(d, min_depth)` (inverse depth, default)
or `log1p(d) / log1p(max_depth)` and stacked with a validity channel (d > 0); a depth map
of another size than the image is resized (nearest) to the image first. Stem, downsampling
(GC ViT's ReduceSize) and the multi-scale merge are shared with the other backbones.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field, model_validator
from torch import nn

from aydiv_cli.contracts.image_backbone import ImageBackbone
from aydiv_cli.model.image.common import (
    Block,
    FusedMBConv,
    LayerNorm2d,
    MultiScaleMerge,
    PatchEmbed,
    ReduceSize,
    TransformerConfig,
    down_conv,
    init_weights,
    output_size,
)


class GCViTConfig(TransformerConfig):
    """GC ViT (image global queries): the shared transformer sizes."""

    @model_validator(mode="after")
    def _check_global(self):
        if not any(d >= 2 for d in self.depths):
            raise ValueError(
                "depths: no stage has two blocks, so there is no global-attention block "
                "(blocks alternate local, global)"
            )
        return self


class GCFATConfig(GCViTConfig):
    """GCFAT: the shared transformer sizes plus the depth encoder."""

    depth_dim: int = Field(32, ge=2, description="depth encoder channels at stride 4 (x2/stage)")
    depth_norm: Literal["inverse", "log"] = Field(
        "inverse", description="depth input: min_depth / d, or log1p(d) / log1p(max_depth)"
    )
    min_depth: float = Field(1.0, gt=0, description="metres; inverse depth saturates below it")
    max_depth: float = Field(80.0, gt=0, description="metres; scale of the log normalisation")


def normalise_depth(
    depth: torch.Tensor, mode: str = "inverse", min_depth: float = 1.0, max_depth: float = 80.0
) -> torch.Tensor:
    """(N, 1, H, W) metres, 0 = missing -> (N, 2, H, W): normalised depth and validity."""
    valid = depth > 0
    if mode == "inverse":
        value = min_depth / depth.clamp(min=min_depth)
    else:
        value = torch.log1p(depth.clamp(min=0)) / math.log1p(max_depth)
    value = torch.where(valid, value, torch.zeros_like(value))
    return torch.cat([value, valid.to(value.dtype)], dim=1)


class DepthEncoder(nn.Module):
    """Small conv net over the normalised depth map: one level per image stage (stride 4*2^i)."""

    def __init__(self, dims: list[int]):
        super().__init__()
        self.stem = nn.Sequential(PatchEmbed(2, dims[0]), nn.GELU())
        self.levels = nn.ModuleList(
            nn.Sequential(down_conv(a, b), LayerNorm2d(b), nn.GELU())
            for a, b in zip(dims[:-1], dims[1:], strict=True)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        out = [x]
        for level in self.levels:
            x = level(x)
            out.append(x)
        return out


class GlobalQuery(nn.Module):
    """Tokens (N, C_in, h, w) pooled to window x window -> queries (N, heads, window^2, d).

    `pool` "avg" (GCFAT's depth queries) or "max" (GC ViT's token generator); `steps`
    Fused-MBConv + max-pool downsamplings first (GC ViT); a linear projection to `dim` when
    `project` (GCFAT: depth channels -> the stage's channels); then LayerNorm, so both
    query sources reach the attention at the same (unit) scale.
    """

    def __init__(
        self,
        in_dim: int,
        dim: int,
        heads: int,
        window: int,
        *,
        pool: str,
        steps: int = 0,
        project: bool = False,
    ):
        super().__init__()
        self.heads, self.window, self.pool = heads, window, pool
        self.steps = nn.Sequential(
            *(
                nn.Sequential(FusedMBConv(in_dim), nn.MaxPool2d(3, stride=2, padding=1))
                for _ in range(steps)
            )
        )
        self.proj = nn.Linear(in_dim, dim) if project else None
        if not project and in_dim != dim:
            raise ValueError("GlobalQuery without projection needs in_dim == dim")
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.steps(x)
        w = self.window
        x = F.adaptive_avg_pool2d(x, w) if self.pool == "avg" else F.adaptive_max_pool2d(x, w)
        t = x.flatten(2).transpose(1, 2)  # (N, w^2, C)
        if self.proj is not None:
            t = self.proj(t)
        t = self.norm(t)
        n, m, c = t.shape
        return t.view(n, m, self.heads, c // self.heads).transpose(1, 2)


class GCViTBackbone(ImageBackbone):
    """GCFAT (`query_source="depth"`) or GC ViT (`"image"`); see the module docstring."""

    def __init__(self, cfg: GCViTConfig, query_source: Literal["depth", "image"] = "image"):
        super().__init__()
        if query_source == "depth" and not isinstance(cfg, GCFATConfig):
            raise TypeError("GCFAT needs a GCFATConfig")
        self.cfg, self.query_source = cfg, query_source
        self.uses_depth = query_source == "depth"
        self.out_channels, self.stride = cfg.out_channels, cfg.out_stride
        dims, heads, S = cfg.dims(), cfg.stage_heads(), len(cfg.depths)
        has_global = [d >= 2 for d in cfg.depths]
        self.stem = PatchEmbed(3, dims[0])
        self.downs = nn.ModuleList(ReduceSize(dims[i], dims[i + 1]) for i in range(S - 1))
        self.stages = nn.ModuleList()
        for i, (dim, h, dps) in enumerate(zip(dims, heads, cfg.drop_paths(), strict=True)):
            blocks = [
                Block(
                    dim,
                    h,
                    cfg.window,
                    mlp_ratio=cfg.mlp_ratio,
                    attn_drop=cfg.attn_drop,
                    drop=cfg.drop,
                    drop_path=dps[j],
                    global_query=j % 2 == 1,
                )
                for j in range(cfg.depths[i])
            ]
            self.stages.append(nn.ModuleList(blocks))
        self.queries = nn.ModuleDict()
        if self.uses_depth:
            last = max(i for i in range(S) if has_global[i])
            ddims = [cfg.depth_dim * 2**i for i in range(last + 1)]
            self.depth_encoder = DepthEncoder(ddims)
            for i in range(S):
                if has_global[i]:
                    self.queries[str(i)] = GlobalQuery(
                        ddims[i], dims[i], heads[i], cfg.window, pool="avg", project=True
                    )
        else:
            self.depth_encoder = None
            for i in range(S):
                if has_global[i]:
                    self.queries[str(i)] = GlobalQuery(
                        dims[i], dims[i], heads[i], cfg.window, pool="max", steps=S - 1 - i
                    )
        self.merge = MultiScaleMerge(dims, cfg.strides(), cfg.out_channels, cfg.out_stride)
        init_weights(self)

    def encode_depth(self, depth: torch.Tensor | None, size: tuple[int, int]):
        if not self.uses_depth:
            return None
        if depth is None:
            raise ValueError("gcfat needs a depth map per camera (CameraBatch.depth is None)")
        if depth.shape[-2:] != size:
            depth = F.interpolate(depth, size=size, mode="nearest")
        c = self.cfg
        x = normalise_depth(depth.to(self.stem.norm.weight.dtype), c.depth_norm, c.min_depth,
                            c.max_depth)  # fmt: skip
        return self.depth_encoder(x)

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        depth_feats = self.encode_depth(depth, tuple(images.shape[-2:]))
        x = self.stem(images)  # (N, C, H/4, W/4)
        outs = []
        for i, blocks in enumerate(self.stages):
            if i > 0:
                x = self.downs[i - 1](x)
            q = None
            if str(i) in self.queries:
                src = depth_feats[i] if self.uses_depth else x
                q = self.queries[str(i)](src)
            t = x.permute(0, 2, 3, 1)
            for blk in blocks:
                t = blk(t, q)
            x = t.permute(0, 3, 1, 2)
            outs.append(x)
        return self.merge(outs, output_size(images, self.stride))
