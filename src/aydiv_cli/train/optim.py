"""Optimiser and learning-rate schedule of the preset's `train` section (stepped per batch)."""

from __future__ import annotations

import math

import torch

from aydiv_cli.errors import UsageError
from aydiv_cli.train.config import TrainConfig


def _undecorated(cls, name: str):
    """`cls.name` without torch's dynamo decorators (which import torch._dynamo, seconds of
    start-up, on first use), or as it is where this torch has none."""
    fn = getattr(cls, name)
    return getattr(fn, "__wrapped__", fn)


def _eager(base: type[torch.optim.Optimizer]) -> type[torch.optim.Optimizer]:
    """`base` with the same update, state and state_dict, for eager use only: torch wraps
    `step`, `zero_grad`, `add_param_group` and the state_dict methods in dynamo guards
    that import torch._dynamo (most of the start-up before the first step); aydiv never
    compiles, so the undecorated methods are called (the step under no_grad, as torch's
    wrapper does)."""
    opt = torch.optim.Optimizer
    step = _undecorated(base, "step")

    def eager_step(self, closure=None):
        with torch.no_grad():
            return step(self, closure)

    methods = {n: _undecorated(opt, n) for n in
               ("add_param_group", "zero_grad", "state_dict", "load_state_dict")}  # fmt: skip
    return type(base.__name__, (base,), {"step": eager_step, **methods})


AdamW = _eager(torch.optim.AdamW)
Adam = _eager(torch.optim.Adam)


def param_groups(named_params, cfg: TrainConfig) -> list[dict]:
    """The trainable parameters in one optimiser group per `train.optimizer.lr_scale` factor
    (the longest matching name prefix wins; a prefix matches whole dotted names only), each
    group carrying its `lr_scale`. A prefix that names no parameter is a `UsageError`."""
    scales = cfg.optimizer.lr_scale
    by_scale: dict[float, list[torch.nn.Parameter]] = {}
    used: set[str] = set()
    for name, q in named_params:
        hits = [k for k in scales if name == k or name.startswith(k + ".")]
        key = max(hits, key=len) if hits else None
        used.update(hits)
        by_scale.setdefault(scales[key] if key else 1.0, []).append(q)
    unknown = sorted(set(scales) - used)
    if unknown:
        raise UsageError(
            f"train.optimizer.lr_scale: {', '.join(unknown)} names no trainable parameter "
            "of this model (keys are parameter-name prefixes such as image_backbone or fusion)"
        )
    return [{"params": ps, "lr_scale": f} for f, ps in by_scale.items()]


def build_optimizer(params, cfg: TrainConfig) -> torch.optim.Optimizer:
    """`params`: tensors or `param_groups` output; each group's lr is lr x its lr_scale."""
    o = cfg.optimizer
    cls = AdamW if o.name == "adamw" else Adam
    groups = list(params)
    if not groups or not isinstance(groups[0], dict):
        groups = [{"params": groups, "lr_scale": 1.0}]
    for g in groups:
        g["lr"] = o.lr * g.setdefault("lr_scale", 1.0)
    # foreach: one multi-tensor update instead of a Python loop over the parameters (the
    # same values; torch defaults to the loop on CPU)
    return cls(groups, lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay, foreach=True)


def base_lr(opt: torch.optim.Optimizer) -> float:
    """The schedule's current lr before any `lr_scale` (what logs and the status line show)."""
    g = opt.param_groups[0]
    return g["lr"] / g.get("lr_scale", 1.0)


def build_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig, total_steps: int):
    """One scheduler step per optimiser step; `total_steps` = epochs x steps per epoch."""
    s = cfg.schedule
    total_steps = max(1, int(total_steps))
    if s.name == "onecycle":
        mom = s.momentum
        return torch.optim.lr_scheduler.OneCycleLR(
            opt,
            max_lr=[cfg.optimizer.lr * g["lr_scale"] for g in opt.param_groups],
            total_steps=total_steps,
            pct_start=s.pct_start,
            anneal_strategy="cos",
            cycle_momentum=mom is not None,
            max_momentum=mom[0] if mom else 0.95,
            base_momentum=mom[1] if mom else 0.85,
            div_factor=s.div_factor,
            final_div_factor=s.final_div_factor,
        )
    if s.name == "constant":
        return torch.optim.lr_scheduler.LambdaLR(opt, _Constant())
    return torch.optim.lr_scheduler.LambdaLR(
        opt, _WarmupCosine(total_steps, s.pct_start, s.div_factor, s.final_div_factor)
    )


class _Constant:
    def __call__(self, step: int) -> float:
        return 1.0


class _WarmupCosine:
    """Linear warm-up from lr / div to lr over pct_start of the steps, then cosine decay to
    lr / (div * final_div). A class, not a lambda, so the scheduler state stays plain data."""

    def __init__(self, total: int, pct: float, div: float, final_div: float):
        self.total, self.warm = total, int(round(pct * total))
        self.start, self.end = 1.0 / div, 1.0 / (div * final_div)

    def __call__(self, step: int) -> float:
        if step < self.warm:
            return self.start + (1.0 - self.start) * step / max(1, self.warm)
        t = min(1.0, (step - self.warm) / max(1, self.total - self.warm))
        return self.end + (1.0 - self.end) * 0.5 * (1.0 + math.cos(math.pi * t))
