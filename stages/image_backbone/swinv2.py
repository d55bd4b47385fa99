"""`image_backbone: swinv2` — Swin Transformer V2 image backbone on the shared window
attention (no depth).

Stages of blocks alternating regular (shift 0) and shifted (shift window // 2) window
attention, with Swin V2's scaled cosine attention (learnable per-head logit scale clamped at
100), log-spaced continuous position bias (a 2-layer MLP, 512 hidden, over
`sign(x) log2(1 + |x|) / log2(8)` of the relative offsets scaled to [-8, 8]), res-post-norm
blocks (`x + DP(LN(attn(x)))`) and V2 patch merging between stages (2x2 concatenation,
linear 4C -> 2C, then LayerNorm; an odd row / column is dropped, keeping the stride
convention). Stem and multi-scale merge are shared with the other backbones. A shift is
applied only along an axis with more than one window (Swin disables it on maps no larger
than the window).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from aydiv_cli.contracts.image_backbone import ImageBackbone, ImageBackboneStage
from aydiv_cli.model.image.common import (
    Block,
    MultiScaleMerge,
    PatchEmbed,
    TransformerConfig,
    init_weights,
    output_size,
)


class SwinV2Config(TransformerConfig):
    """Swin V2: the shared transformer sizes."""


class PatchMergingV2(nn.Module):
    """(B, H, W, C) -> (B, H // 2, W // 2, 2C): concat 2x2 neighbours, linear, LayerNorm."""

    def __init__(self, dim: int, out: int):
        super().__init__()
        self.reduction = nn.Linear(4 * dim, out, bias=False)
        self.norm = nn.LayerNorm(out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, C = x.shape
        x = x[:, : H // 2 * 2, : W // 2 * 2]
        x = x.reshape(B, H // 2, 2, W // 2, 2, C).permute(0, 1, 3, 4, 2, 5)
        return self.norm(self.reduction(x.reshape(B, H // 2, W // 2, 4 * C)))


class SwinV2Backbone(ImageBackbone):
    uses_depth = False

    def __init__(self, cfg: SwinV2Config):
        super().__init__()
        self.cfg = cfg
        self.out_channels, self.stride = cfg.out_channels, cfg.out_stride
        dims, heads = cfg.dims(), cfg.stage_heads()
        self.stem = PatchEmbed(3, dims[0])
        self.stages = nn.ModuleList()
        for i, (dim, h, dps) in enumerate(zip(dims, heads, cfg.drop_paths(), strict=True)):
            self.stages.append(
                nn.ModuleList(
                    Block(
                        dim,
                        h,
                        cfg.window,
                        mlp_ratio=cfg.mlp_ratio,
                        attn_drop=cfg.attn_drop,
                        drop=cfg.drop,
                        drop_path=dps[j],
                        cosine=True,
                        post_norm=True,
                        shift=0 if j % 2 == 0 else cfg.window // 2,
                    )
                    for j in range(cfg.depths[i])
                )
            )
        self.merges = nn.ModuleList(
            PatchMergingV2(dims[i], dims[i + 1]) for i in range(len(dims) - 1)
        )
        self.merge = MultiScaleMerge(dims, cfg.strides(), cfg.out_channels, cfg.out_stride)
        init_weights(self)

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        t = self.stem(images).permute(0, 2, 3, 1)
        outs = []
        for i, blocks in enumerate(self.stages):
            if i > 0:
                t = self.merges[i - 1](t)
            for blk in blocks:
                t = blk(t)
            outs.append(t.permute(0, 3, 1, 2))
        return self.merge(outs, output_size(images, self.stride))


class SwinV2(ImageBackboneStage):
    """Swin Transformer V2 on the shared window attention."""

    name: ClassVar[str] = "swinv2"
    Config: ClassVar[type[SwinV2Config]] = SwinV2Config

    def build(self) -> SwinV2Backbone:
        return SwinV2Backbone(self.config)
