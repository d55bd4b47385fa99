"""`image_backbone: none` — no image branch (LiDAR-only detector): `build()` returns None."""

from __future__ import annotations

from typing import ClassVar

from aydiv_cli.contracts.image_backbone import ImageBackboneStage
from aydiv_cli.registry import StageConfig


class NoImageBackbone(ImageBackboneStage):
    """No image branch."""

    name: ClassVar[str] = "none"
    Config: ClassVar[type[StageConfig]] = StageConfig
    provides_features: ClassVar[bool] = False

    def build(self) -> None:
        return None
