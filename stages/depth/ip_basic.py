"""`depth: ip_basic`: classical CPU depth completion (Ku et al. 2018); see depth/ip_basic.py."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.depth.ip_basic import IPBasicConfig, ip_basic


class IPBasicDepth(DepthStage):
    """IP-Basic: inversion, diamond dilation, hole closing/filling, top extension, blurs."""

    name: ClassVar[str] = "ip_basic"
    Config: ClassVar[type[IPBasicConfig]] = IPBasicConfig

    def complete(self, sparse: np.ndarray, image: np.ndarray | None = None) -> np.ndarray:
        return ip_basic(sparse, self.config)
