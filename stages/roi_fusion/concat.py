"""`roi_fusion: concat` — the "without VGA" ablation: MLP(concat(F_L, F_S)), no gating."""

from __future__ import annotations

from typing import ClassVar

import torch
from pydantic import Field

from aydiv_cli.contracts.roi_fusion import RoIFusion, RoIFusionStage
from aydiv_cli.model.grid_mlp import mlp, per_point
from aydiv_cli.registry import StageConfig


class ConcatFusion(RoIFusion):
    def __init__(self, lidar_channels: int, image_channels: int, filters: int):
        super().__init__()
        self.fuse = mlp(lidar_channels + image_channels, [filters])
        self.out_channels = filters

    def forward(self, lidar, image):
        if image is None:
            raise ValueError("roi_fusion concat needs image grid features")
        return per_point(self.fuse, torch.cat([lidar, image], -1)), {}


class Concat(RoIFusionStage):
    """Concatenation of LiDAR and image grid features followed by an MLP."""

    name: ClassVar[str] = "concat"
    uses_image: ClassVar[bool] = True

    class Config(StageConfig):
        filters: int = Field(64, gt=0, description="output channels of the fusion MLP")

    def build(self, lidar_channels: int, image_channels: int) -> RoIFusion:
        return ConcatFusion(lidar_channels, image_channels, self.config.filters)
