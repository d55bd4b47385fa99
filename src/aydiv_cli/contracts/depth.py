"""The `depth` stage contract: complete a sparse LiDAR depth map into a dense one.

A depth stage gets, per camera image, the sparse depth (H, W) float32 in metres (0 = no
point) and, when it sets `needs_image`, the RGB image (H, W, 3) uint8, and returns a dense
depth (H, W) float32 in metres (0 = still unknown). `complete_batch` takes several images
at once (a network batches them; the default calls `complete` per image).

`identity()` says what makes two stages' outputs interchangeable (name, `version`, config
and, for a learned stage, the checkpoint's content hash); the depth cache is keyed by it.
Bump a stage's `version` whenever a code change alters its output, so caches written by the
old code are not read as the new one's.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from aydiv_cli.registry import Stage


class DepthStage(Stage):
    kind: ClassVar[str] = "depth"
    #: True when `complete` uses the camera image (then callers decode it)
    needs_image: ClassVar[bool] = False
    #: runs a network that `aydiv depth train` trains first (its config names the checkpoint)
    needs_training: ClassVar[bool] = False
    #: output version of the implementation (part of the depth cache key)
    version: ClassVar[int] = 1

    def complete(self, sparse: np.ndarray, image: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def complete_batch(
        self, sparse: list[np.ndarray], images: list[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        per_image: list[np.ndarray | None] = [None] * len(sparse) if images is None else [*images]
        return [self.complete(s, im) for s, im in zip(sparse, per_image, strict=True)]

    def identity(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "version": self.version,
            "config": self.config.model_dump(mode="json"),
        }
