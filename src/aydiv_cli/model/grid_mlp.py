"""Linear-BN-ReLU MLPs applied per RoI grid point, shared by the `roi_fusion` stages."""

from __future__ import annotations

import torch
from torch import nn


def mlp(cin: int, widths: list[int], bn_momentum: float = 0.01) -> nn.Sequential:
    layers = []
    for c in widths:
        layers += [
            nn.Linear(cin, c, bias=False),
            nn.BatchNorm1d(c, momentum=bn_momentum),
            nn.ReLU(),
        ]
        cin = c
    return nn.Sequential(*layers)


def per_point(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Apply a (N, C) module to (R, G, C) features."""
    r, g, _ = x.shape
    return module(x.reshape(r * g, -1)).view(r, g, -1)
