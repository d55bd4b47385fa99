"""`depth: none` — the sparse LiDAR depth passed through (the ablation without completion)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.registry import StageConfig


class NoneConfig(StageConfig):
    """No parameters."""


class NoDepthCompletion(DepthStage):
    """Sparse depth as is: 0 wherever no LiDAR point projects."""

    name: ClassVar[str] = "none"
    Config: ClassVar[type[NoneConfig]] = NoneConfig

    def complete(self, sparse: np.ndarray, image: np.ndarray | None = None) -> np.ndarray:
        return np.asarray(sparse, dtype=np.float32).copy()
