"""The learned depth network's weights on disk: checkpoint format, default location, loading.

Below both `aydiv depth train` (which writes them) and the `learned` depth stage (which reads
them), so the stage never imports the trainer.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from aydiv_cli.checkpoint import load_checkpoint
from aydiv_cli.depth.config import NetworkConfig
from aydiv_cli.depth.network import CompletionNet
from aydiv_cli.errors import DataError
from aydiv_cli.rundir import RunDir

CHECKPOINT_FORMAT = "aydiv.depth.learned"
CHECKPOINT_VERSION = 1
DEFAULT_RUNS_DIR = Path("aydiv-data/runs")


def default_run_dir(preset_name: str) -> Path:
    """Where `aydiv depth train --preset P` writes without --out: aydiv-data/runs/depth-P."""
    return DEFAULT_RUNS_DIR / f"depth-{preset_name}"


def default_checkpoint(preset_name: str) -> Path:
    return RunDir(default_run_dir(preset_name)).last_checkpoint


def check_checkpoint(state: dict[str, Any], path: Path) -> None:
    if state.get("format") != CHECKPOINT_FORMAT or "model" not in state:
        raise DataError(f"{path}: not a depth-completion checkpoint of `aydiv depth train`")
    if state.get("version") != CHECKPOINT_VERSION:
        raise DataError(
            f"{path}: depth checkpoint version {state.get('version')!r}, this aydiv reads "
            f"version {CHECKPOINT_VERSION}"
        )


def load_network(path: str | os.PathLike, device="cpu") -> tuple[CompletionNet, dict[str, Any]]:
    """The trained network of a checkpoint (eval mode) and the checkpoint dict."""
    path = Path(path)
    state = load_checkpoint(path, map_location=device)
    check_checkpoint(state, path)
    net = CompletionNet(NetworkConfig.model_validate(state["network"]))
    try:
        net.load_state_dict(state["model"])
    except RuntimeError as e:
        raise DataError(f"{path}: weights do not fit the stored network config ({e})") from None
    return net.to(device).eval(), state
