"""`image_backbone: conv` — a plain CNN image encoder: the paper's "without GCFAT" ablation
row (no attention, no depth).

Shared stem (stride 4) and multi-scale merge; stage i is `depths[i]` ResNet basic blocks
(two 3x3 conv + BatchNorm + ReLU, identity shortcut) at `embed_dim * 2**i` channels. The
first block of stages i > 0 halves the resolution with a kernel-4 / stride-2 convolution,
and its shortcut is a ResNet-D style 2x2 average pool + 1x1 conv + BN (both keep the
cell-centre convention of `model.projection`).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from aydiv_cli.contracts.image_backbone import ImageBackbone, ImageBackboneStage
from aydiv_cli.model.image.common import (
    BackboneSizeConfig,
    MultiScaleMerge,
    PatchEmbed,
    down_conv,
    init_weights,
    output_size,
)


class ConvConfig(BackboneSizeConfig):
    """The CNN: the shared sizes (C, depths, out_channels, out_stride)."""


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        first = down_conv(cin, cout, bias=False) if stride == 2 else nn.Conv2d(
            cin, cout, 3, padding=1, bias=False
        )  # fmt: skip
        self.body = nn.Sequential(
            first,
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
        )
        if stride == 2 or cin != cout:
            self.short = nn.Sequential(
                nn.AvgPool2d(stride) if stride == 2 else nn.Identity(),
                nn.Conv2d(cin, cout, 1, bias=False),
                nn.BatchNorm2d(cout),
            )
        else:
            self.short = nn.Identity()
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.body(x) + self.short(x))


class ConvBackbone(ImageBackbone):
    uses_depth = False

    def __init__(self, cfg: ConvConfig):
        super().__init__()
        self.cfg = cfg
        self.out_channels, self.stride = cfg.out_channels, cfg.out_stride
        dims = cfg.dims()
        self.stem = PatchEmbed(3, dims[0])
        self.stages = nn.ModuleList()
        for i, (dim, depth) in enumerate(zip(dims, cfg.depths, strict=True)):
            cin = dims[i - 1] if i else dim
            blocks = [BasicBlock(cin, dim, stride=2 if i else 1)]
            blocks += [BasicBlock(dim, dim) for _ in range(depth - 1)]
            self.stages.append(nn.Sequential(*blocks))
        self.merge = MultiScaleMerge(dims, cfg.strides(), cfg.out_channels, cfg.out_stride)
        init_weights(self)

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        x = self.stem(images)
        outs = []
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return self.merge(outs, output_size(images, self.stride))


class Conv(ImageBackboneStage):
    """CNN image encoder with the shared stem, stage sizes and multi-scale merge."""

    name: ClassVar[str] = "conv"
    Config: ClassVar[type[ConvConfig]] = ConvConfig

    def build(self) -> ConvBackbone:
        return ConvBackbone(self.config)
