"""`depth: learned` — the PENet-style image-guided network trained by `aydiv depth train`.

The architecture lives in the checkpoint (written by `aydiv depth train`), so the stage's
config only names the checkpoint and where to run. With `checkpoint: null` the commands use
the preset's default training output, `aydiv-data/runs/depth-<preset>/checkpoints/last.pt`
(see `aydiv_cli.depth.maps.make_stage`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from pydantic import Field

from aydiv_cli.cache.manifest import sha256_file
from aydiv_cli.contracts.depth import DepthStage
from aydiv_cli.depth.network import pixel_coords, prefill_depth
from aydiv_cli.depth.weights import load_network
from aydiv_cli.device import resolve_device
from aydiv_cli.errors import DataError, UsageError
from aydiv_cli.registry import StageConfig


class LearnedConfig(StageConfig):
    """Which trained network to run."""

    checkpoint: str | None = Field(
        None,
        description="checkpoint of `aydiv depth train` (default: the preset's default "
        "training output aydiv-data/runs/depth-<preset>/checkpoints/last.pt)",
    )
    device: str = Field("cpu", description="auto | cpu | cuda")
    batch_size: int = Field(4, ge=1, description="images per forward pass")


class LearnedDepth(DepthStage):
    """RGB + sparse depth -> dense depth: colour- and depth-dominant branches, softmax fusion."""

    name: ClassVar[str] = "learned"
    Config: ClassVar[type[LearnedConfig]] = LearnedConfig
    needs_image: ClassVar[bool] = True
    needs_training: ClassVar[bool] = True

    def __init__(self, config: LearnedConfig | None = None):
        super().__init__(config)
        if self.config.checkpoint is None:
            raise UsageError(
                "depth stage learned needs a checkpoint: train one with `aydiv depth train "
                "--preset P` and set depth.method.config.checkpoint"
            )
        path = Path(self.config.checkpoint)
        if not path.is_file():
            raise DataError(f"{path}: depth checkpoint not found")
        self.device = resolve_device(self.config.device)
        self.net, state = load_network(path, self.device)
        self.checkpoint_sha256 = sha256_file(path)
        self.trained_steps = int(state.get("step", 0))

    def identity(self) -> dict[str, Any]:
        # the weights, not the path, decide the output
        return {
            "name": self.name,
            "version": self.version,
            "network": self.net.cfg.model_dump(mode="json"),
            "checkpoint_sha256": self.checkpoint_sha256,
        }

    def complete(self, sparse: np.ndarray, image: np.ndarray | None = None) -> np.ndarray:
        return self.complete_batch([sparse], [image])[0]

    @torch.no_grad()
    def complete_batch(
        self, sparse: list[np.ndarray], images: list[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        if images is None or any(im is None for im in images):
            raise UsageError("depth stage learned needs the camera image of every depth map")
        out: list[np.ndarray | None] = [None] * len(sparse)
        # batch images of equal size together, in chunks of batch_size
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, s in enumerate(sparse):
            if images[i].shape[:2] != s.shape:
                raise ValueError(f"image {images[i].shape[:2]} and depth {s.shape} differ in size")
            by_size.setdefault(s.shape, []).append(i)
        bs = self.config.batch_size
        for (h, w), idx in by_size.items():
            for c in range(0, len(idx), bs):
                chunk = idx[c : c + bs]
                sp = np.stack([np.asarray(sparse[i], np.float32) for i in chunk])
                rgb = np.stack([images[i] for i in chunk])
                pre = [prefill_depth(s, self.net.cfg) for s in sp]
                dev = self.device
                pred = self.net(
                    torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div(255).to(dev),
                    torch.from_numpy(sp)[:, None].to(dev),
                    torch.from_numpy(np.stack(pre))[:, None].to(dev)
                    if pre[0] is not None
                    else None,
                    pixel_coords(h, w, len(chunk), dev),
                )["depth"]
                depth = pred[:, 0].clamp(min=0).cpu().numpy()
                for k, i in enumerate(chunk):
                    out[i] = depth[k]
        return out
