"""`roi_fusion: none` — LiDAR only (plain Voxel R-CNN): the LiDAR grid features pass through."""

from __future__ import annotations

from typing import ClassVar

from aydiv_cli.contracts.roi_fusion import RoIFusion, RoIFusionStage


class Identity(RoIFusion):
    def __init__(self, lidar_channels: int):
        super().__init__()
        self.out_channels = lidar_channels

    def forward(self, lidar, image):
        return lidar, {}


class NoRoIFusion(RoIFusionStage):
    """No image in the RoI head."""

    name: ClassVar[str] = "none"
    uses_image: ClassVar[bool] = False

    def build(self, lidar_channels: int, image_channels: int = 0) -> RoIFusion:
        return Identity(lidar_channels)
