"""`image_backbone: gcvit` — GC ViT: GCFAT's architecture with image-generated global queries.

No depth input (`uses_depth = False`); see `aydiv_cli.model.image.gcvit`.
"""

from __future__ import annotations

from typing import ClassVar

from aydiv_cli.contracts.image_backbone import ImageBackboneStage
from aydiv_cli.model.image.gcvit import GCViTBackbone, GCViTConfig


class GCViT(ImageBackboneStage):
    """Global Context ViT (local + global window attention, queries from the image)."""

    name: ClassVar[str] = "gcvit"
    Config: ClassVar[type[GCViTConfig]] = GCViTConfig

    def build(self) -> GCViTBackbone:
        return GCViTBackbone(self.config, query_source="image")
