"""`image_backbone: gcfat` — AYDIV's GCFAT: LMSA + depth-query GDA (uses the depth map).

Paper values are the defaults (C = 64, 8 heads, window 7, attention dropout 0.3); see
`aydiv_cli.model.image.gcvit` for the architecture and the readings chosen.
"""

from __future__ import annotations

from typing import ClassVar

from aydiv_cli.contracts.image_backbone import ImageBackboneStage
from aydiv_cli.model.image.gcvit import GCFATConfig, GCViTBackbone


class GCFAT(ImageBackboneStage):
    """Global Contextual Fusion Alignment Transformer over image + completed depth."""

    name: ClassVar[str] = "gcfat"
    Config: ClassVar[type[GCFATConfig]] = GCFATConfig
    uses_depth: ClassVar[bool] = True

    def build(self) -> GCViTBackbone:
        return GCViTBackbone(self.config, query_source="depth")
