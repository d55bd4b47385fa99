"""The preset: one validated document that says everything a run does (ARCHITECTURE.md).

Each section is its own model; stage choices are `StageSpec`s marked with their kind.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from aydiv_cli.config.dataset import DatasetConfig
from aydiv_cli.config.stage_spec import StageKind, StageSpec
from aydiv_cli.data.config import AugmentConfig
from aydiv_cli.depth.config import DepthConfig
from aydiv_cli.model.config import ModelConfig
from aydiv_cli.train.config import InferConfig, TrainConfig


class EvalConfig(BaseModel):
    """The `eval` section: which metric stage scores predictions, on which split."""

    model_config = ConfigDict(extra="forbid")

    metric: Annotated[StageSpec, StageKind("metric")] = Field(
        default_factory=lambda: StageSpec(name="waymo"),
        description="metric stage (waymo, av2, kitti) and its config",
    )
    split: str = Field(
        "val",
        description="split evaluated by default: a role of dataset.splits (train, val, test) "
        "or a cache split name",
    )


class Preset(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(description="preset name (set from the file name when omitted)")
    description: str = ""
    dataset: DatasetConfig
    source: Annotated[StageSpec, StageKind("source")]
    depth: DepthConfig = Field(
        default_factory=DepthConfig,
        description="depth completion for the image branch (aydiv depth / depth train / eval)",
    )
    eval: EvalConfig = Field(default_factory=EvalConfig)
    model: ModelConfig | None = Field(None, description="the detector: its stages and parts")
    train: TrainConfig = Field(default_factory=TrainConfig, description="aydiv train")
    augment: AugmentConfig = Field(
        default_factory=AugmentConfig, description="training-time augmentation"
    )
    infer: InferConfig = Field(default_factory=InferConfig, description="aydiv infer")
