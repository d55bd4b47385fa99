"""`fusion: none` — no voxel-level image fusion: `build()` returns None.

The RoI head then samples image features at its grid points directly (if it uses images).
"""

from __future__ import annotations

from typing import ClassVar

from aydiv_cli.contracts.fusion import FusionStage
from aydiv_cli.registry import StageConfig


class NoFusion(FusionStage):
    """No SFFA."""

    name: ClassVar[str] = "none"
    Config: ClassVar[type[StageConfig]] = StageConfig
    adds_features: ClassVar[bool] = False
    uses_image: ClassVar[bool] = False

    def build(self, voxel_channels: int, image_channels: int, image_stride: int) -> None:
        return None
