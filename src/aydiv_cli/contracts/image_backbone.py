"""The `image_backbone` stage contract: images (+ depth) -> one feature map for the fusion parts.

A stage declares what it consumes and produces as class attributes, read without building it:
`provides_features` (False for `none`: no image branch) and `uses_depth` (the module takes the
completed depth map). The built module reports `out_channels` and `stride` to the next part.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from aydiv_cli.registry import Stage


class ImageBackbone(nn.Module):
    """Image (+ depth) encoder: (N, 3, H, W) [+ (N, 1, H, W)] -> (N, out_channels, H/s, W/s)."""

    out_channels: int
    stride: int
    uses_depth: bool

    def forward(self, images: torch.Tensor, depth: torch.Tensor | None) -> torch.Tensor:
        raise NotImplementedError


class ImageBackboneStage(Stage):
    kind: ClassVar[str] = "image_backbone"
    #: builds an image branch (False: `none`, a LiDAR-only detector)
    provides_features: ClassVar[bool] = True
    #: the module consumes the completed depth map (`ImageBackbone.uses_depth` agrees)
    uses_depth: ClassVar[bool] = False

    def build(self) -> ImageBackbone | None:
        """The module, or None for `none` (no image branch)."""
        raise NotImplementedError
