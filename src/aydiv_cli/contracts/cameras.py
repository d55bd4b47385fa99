"""Contracts between the detector's parts: what each stage kind builds and what flows between.

The detector is assembled from stages (docs/ARCHITECTURE.md); each part reports its output channels
(and stride) to the next, as in OpenPCDet's module topology:

    points ─ voxelize ─ VFE ─ sparse 3D CNN (levels 1..4) ─ BEV ─ RPN ─ proposals
                                   │ level-L voxels                       │
    images (+depth) ─ image_backbone ─ fusion (SFFA) ─ F^SFFA ─────── roi_fusion (VGA) ─ RoI head

Coordinates: points, voxels, boxes and RoI grid points live in the *augmented* ego frame
of their sample (after global rotation / flip / scaling); `CameraBatch.T_aug_from_ego`
records that augmentation, so projection into a camera first maps back to the original
ego frame (`inv(T_aug_from_ego)`) and then applies the sensor's own `T_cam_from_ego`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class CameraBatch:
    """Camera tensors of a batch, padded to the largest camera count (`valid` marks real ones).

    Images are the network input: decoded, resized to the preset's input size (K scaled to
    match) and padded; `image_size` is the (width, height) of the real image inside the
    padded input, in input pixels. Pixel centres sit at integer coordinates (OpenCV).
    """

    images: torch.Tensor  # (B, C, 3, H, W) float32, normalised
    depth: torch.Tensor | None  # (B, C, 1, H, W) float32 metres, 0 = no depth
    K: torch.Tensor  # (B, C, 3, 3) intrinsics of the input image
    dist: torch.Tensor  # (B, C, 5) OpenCV (k1, k2, p1, p2, k3)
    T_cam_from_ego: torch.Tensor  # (B, C, 4, 4) original sensor geometry
    image_size: torch.Tensor  # (B, C, 2) (width, height) of the real image, input pixels
    valid: torch.Tensor  # (B, C) bool
    T_aug_from_ego: torch.Tensor  # (B, 4, 4) augmentation applied to points and boxes

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]
