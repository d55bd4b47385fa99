"""The preset's `train:` and `infer:` sections.

Defaults follow OpenPCDet's Voxel R-CNN / PV-RCNN Waymo recipe (`adam_onecycle`: Adam, peak
lr 0.01, one-cycle with 40 % warm-up, lr / 10 at the start, cycled beta1 0.95 -> 0.85,
weight decay 0.01, gradient-norm clipping at 10) which is also what the AYDIV paper states
(Adam, lr 0.01, batch 32, 100 epochs); `presets/waymo.yaml` carries the paper's numbers.
The paper's "Adam" is read as OpenPCDet's `adam_onecycle` implements it, with decoupled
weight decay (`true_wd`), i.e. `adamw` here; plain `adam` (L2 in the gradient) is available.

`batch_size` is the *global* batch: under `torchrun` each of the N processes takes
`batch_size / N` frames a step, so a run's data order, schedule and effective batch do not
depend on how many GPUs run it.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from aydiv_cli.views import TTAConfig


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class OptimizerConfig(_Section):
    name: Literal["adam", "adamw"] = Field(
        "adamw",
        description="adamw: Adam with decoupled weight decay (OpenPCDet's adam_onecycle, "
        "the paper's Adam); adam: torch Adam, weight decay added to the gradient",
    )
    lr: float = Field(0.01, gt=0, description="peak learning rate")
    weight_decay: float = Field(0.01, ge=0)
    betas: tuple[float, float] = Field(
        (0.9, 0.99), description="Adam betas (beta1 is cycled by the one-cycle schedule)"
    )
    lr_scale: dict[str, Annotated[float, Field(gt=0)]] = Field(
        {},
        description="learning-rate multiplier by module: a parameter-name prefix of the "
        "detector (image_backbone, fusion, bev, ...; the longest matching prefix wins) to a "
        "factor on lr and on its whole schedule; empty: one lr for all, as the paper trains",
    )


class ScheduleConfig(_Section):
    name: Literal["onecycle", "cosine", "constant"] = Field(
        "onecycle",
        description="onecycle: cosine warm-up to lr then cosine anneal (torch OneCycleLR); "
        "cosine: linear warm-up then cosine decay; constant: lr throughout",
    )
    pct_start: float = Field(0.4, ge=0, lt=1, description="fraction of steps spent warming up")
    div_factor: float = Field(10.0, ge=1, description="start lr = lr / div_factor")
    final_div_factor: float = Field(
        1e4, ge=1, description="final lr = start lr / final_div_factor (onecycle, cosine)"
    )
    momentum: tuple[float, float] | None = Field(
        (0.95, 0.85),
        description="onecycle: beta1 cycled from the first to the second value and back; "
        "null keeps the optimizer's beta1",
    )


class CheckpointConfig(_Section):
    every: int = Field(1, ge=1, description="write checkpoints/epoch-NNNN.pt every k epochs")
    keep: int = Field(3, ge=0, description="epoch checkpoints kept (0: all); last/best stay")


class ValidationConfig(_Section):
    every: int = Field(
        1, ge=0, description="validate every k epochs (and after the last); 0: never"
    )
    metric: str | None = Field(
        None,
        description="value tracked for best.pt: a summary name of the eval metric (e.g. "
        "mAPH_L2) or OFFICIAL_KEY/METRIC; null: the metric's headline",
    )
    split: str | None = Field(None, description="split or role validated; null: eval.split")
    batch_size: int = Field(4, ge=1, description="frames per inference batch (per process)")


class TrainConfig(_Section):
    seed: int = Field(0, ge=0, description="seeds data order, augmentation and model init")
    epochs: int = Field(80, ge=1)
    steps: int | None = Field(
        None,
        ge=1,
        description="total optimiser steps of the schedule instead of whole epochs (the last "
        "epoch may be partial); null: epochs x steps per epoch",
    )
    batch_size: int = Field(
        4, ge=1, description="global batch (all processes together; must divide by them)"
    )
    optimizer: OptimizerConfig = Field(default_factory=OptimizerConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)
    grad_clip: float = Field(10.0, ge=0, description="clip the gradient norm to this; 0: off")
    amp: bool | Literal["auto"] = Field(
        "auto",
        description="mixed precision: true = CUDA float16 (+ GradScaler), CPU bfloat16; "
        "auto = CUDA float16, CPU float32 (see benchmarks/bench_amp.py); false = float32",
    )
    sync_bn: bool = Field(False, description="SyncBatchNorm across processes (torchrun, CUDA)")
    find_unused_parameters: bool = Field(
        False, description="DDP: allow parameters without gradient in a step (slower)"
    )
    log_every: int = Field(10, ge=1, description="steps between metrics.jsonl lines")
    max_nonfinite: int = Field(
        10, ge=1, description="abort after this many non-finite losses in a row (each skipped)"
    )
    checkpoint: CheckpointConfig = Field(default_factory=CheckpointConfig)
    val: ValidationConfig = Field(default_factory=ValidationConfig)


class VizConfig(_Section):
    bev_pixels: int = Field(800, ge=64, description="bird's-eye picture size (square)")
    ring_every: float = Field(10.0, gt=0, description="range rings every this many metres")
    min_score: float = Field(0.3, ge=0, le=1, description="predictions drawn from this score")


class InferConfig(_Section):
    batch_size: int = Field(4, ge=1, description="frames per inference batch")
    viz: VizConfig = Field(default_factory=VizConfig)
    tta: TTAConfig = Field(default_factory=TTAConfig, description="test-time augmentation")
