"""`roi_fusion: vga` — AYDIV's Volumetric Grid Attention: gated fusion per RoI grid point.

Per grid point, a sigmoid MLP over concat(F_L, F_S) gives two weights theta_L, theta_S in
(0, 1) (one per modality, not per channel: the paper's "two weights"); the fused feature is
MLP(concat(theta_L * F_L, theta_S * F_S)) with `filters` outputs (64 in the paper). The MLPs
are Linear-BN-ReLU over all grid points of the batch; the gate's hidden layer has
`gate_hidden` units. The gates are returned as `extras["gates"]` (R, G, 2).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from pydantic import Field
from torch import nn

from aydiv_cli.contracts.roi_fusion import RoIFusion, RoIFusionStage
from aydiv_cli.model.grid_mlp import mlp, per_point
from aydiv_cli.registry import StageConfig


class VGAFusion(RoIFusion):
    def __init__(self, lidar_channels: int, image_channels: int, filters: int, gate_hidden: int):
        super().__init__()
        cin = lidar_channels + image_channels
        self.gate = nn.Sequential(mlp(cin, [gate_hidden]), nn.Linear(gate_hidden, 2))
        self.fuse = mlp(cin, [filters])
        self.out_channels = filters

    def forward(self, lidar, image):
        if image is None:
            raise ValueError("roi_fusion vga needs image grid features")
        gates = torch.sigmoid(per_point(self.gate, torch.cat([lidar, image], -1)))
        fused = torch.cat([gates[..., :1] * lidar, gates[..., 1:] * image], -1)
        return per_point(self.fuse, fused), {"gates": gates}


class VGA(RoIFusionStage):
    """Gated (VGA) fusion of LiDAR and image grid features."""

    name: ClassVar[str] = "vga"
    uses_image: ClassVar[bool] = True

    class Config(StageConfig):
        filters: int = Field(64, gt=0, description="output channels of the fusion MLP")
        gate_hidden: int = Field(32, gt=0, description="hidden units of the gate MLP")

    def build(self, lidar_channels: int, image_channels: int) -> RoIFusion:
        c = self.config
        return VGAFusion(lidar_channels, image_channels, c.filters, c.gate_hidden)
