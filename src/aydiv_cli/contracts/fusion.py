"""The `fusion` stage contract: voxel <- image fusion at one sparse-CNN level (SFFA).

Declared capabilities: `adds_features` (False for `none`: `build()` returns None and no
F^SFFA exists) and `uses_image` (needs an image backbone).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import nn

from aydiv_cli.contracts.cameras import CameraBatch
from aydiv_cli.registry import Stage


class Fusion(nn.Module):
    """Voxel-to-image fusion (SFFA): image features aligned to non-empty voxels.

    forward(voxel_features (V, Cv), voxel_xyz (V, 3) centres in the augmented ego frame,
    voxel_batch (V,) sample index, image_features (B, C, Ci, h, w), cameras) ->
    (features (V, out_channels), visible (V,) bool); a voxel no camera sees gets zeros.
    """

    out_channels: int

    def forward(
        self,
        voxel_features: torch.Tensor,
        voxel_xyz: torch.Tensor,
        voxel_batch: torch.Tensor,
        image_features: torch.Tensor,
        cameras: CameraBatch,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class FusionStage(Stage):
    """A fusion stage. Its config's `voxel_level` (when it has one, as SFFA does) names the
    sparse-CNN level (1-based) whose non-empty voxels it fuses; absent, the last one (4 =
    stride 8). The builder passes that level's `voxel_channels` to `build()`."""

    kind: ClassVar[str] = "fusion"
    #: builds a module whose features (F^SFFA) join the detector (False: `none`)
    adds_features: ClassVar[bool] = True
    #: needs image features (an image backbone)
    uses_image: ClassVar[bool] = True

    def build(self, voxel_channels: int, image_channels: int, image_stride: int) -> Fusion | None:
        """The module, or None for `none`."""
        raise NotImplementedError
