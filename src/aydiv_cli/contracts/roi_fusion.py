"""The `roi_fusion` stage contract: LiDAR + image RoI-grid features -> fused grid features.

Declared capability: `uses_image` (False for `none`: LiDAR-only RoI head).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from aydiv_cli.registry import Stage


class RoIFusion(nn.Module):
    """Per-grid-point fusion of LiDAR and image RoI-grid features (VGA, concat, none).

    forward(lidar (R, G, Cl), image (R, G, Ci) or None) -> (fused (R, G, out_channels),
    extras dict, e.g. {"gates": (R, G, 2)} for VGA).
    """

    out_channels: int

    def forward(
        self, lidar: torch.Tensor, image: torch.Tensor | None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError


class RoIFusionStage(Stage):
    kind: ClassVar[str] = "roi_fusion"
    uses_image: ClassVar[bool] = True

    def build(self, lidar_channels: int, image_channels: int) -> RoIFusion:
        raise NotImplementedError
