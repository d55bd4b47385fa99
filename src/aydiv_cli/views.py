"""Test-time views: flips, yaw rotations and scalings of a sample, and their spelling.

    views = parse_views("flip_y,rot:-0.3927,rot:0.3927,scale:0.95+flip_y")
    sample_v = views[1].apply(sample)        # points and boxes moved, T_aug_from_ego records it

A view is a z-axis similarity `T` (4x4). It is applied with `Sample.augmented(T)`, the same
path as training's world augmentation: points move, `T_aug_from_ego` composes `T`, and every
projection into a camera first maps back with `inv(T_aug_from_ego)`, so the image is not
warped and fusion stays exact. Boxes predicted in a view are mapped back to the ego frame
with `inv(T_aug_from_ego)` (what `infer.predict_batch` does for any sample).

Spelling (one string, views separated by commas, components of one view joined by `+` and
applied left to right): `identity`, `flip_x` (x -> -x), `flip_y` (y -> -y, the mirror
training's `augment.world.flip_y` draws), `rot:A` (yaw by A radians, counter-clockwise),
`scale:S` (uniform, S > 0). Reading chosen: the original view is always the first view
(TTA means the original *plus* augmented copies, as the paper's and OpenPCDet's TTA do);
`identity` alone is plain inference; repeated views are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from aydiv_cli.boxfusion import MergeConfig
from aydiv_cli.errors import UsageError

__all__ = ["IDENTITY", "TTAConfig", "View", "ViewDataset", "parse_views", "view_matrix"]


def view_matrix(component: str) -> np.ndarray:
    """The 4x4 of one component (`flip_x`, `flip_y`, `rot:A`, `scale:S`, `identity`)."""
    name, _, arg = component.strip().partition(":")
    T = np.eye(4)
    if name in ("identity", "flip_x", "flip_y") and not arg:
        if name == "flip_x":
            T[0, 0] = -1.0
        elif name == "flip_y":
            T[1, 1] = -1.0
        return T
    if name in ("rot", "scale") and arg:
        try:
            value = float(arg)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or (name == "scale" and value <= 0):
            raise UsageError(f"TTA view {component!r}: {name} needs a finite number" + (
                " > 0" if name == "scale" else " (radians)"
            ))  # fmt: skip
        if name == "rot":
            c, s = math.cos(value), math.sin(value)
            T[:2, :2] = [[c, -s], [s, c]]
        else:
            T[:3, :3] *= value
        return T
    raise UsageError(
        f"TTA view {component!r}: expected identity, flip_x, flip_y, rot:RADIANS or scale:S "
        "(joined by + within a view, views separated by commas)"
    )


@dataclass(frozen=True)
class View:
    name: str
    T: np.ndarray  # (4, 4) float64, the view's z-axis similarity

    @property
    def is_identity(self) -> bool:
        return bool(np.array_equal(self.T, np.eye(4)))

    def apply(self, sample):
        """The sample seen in this view (the identity view returns it unchanged)."""
        return sample if self.is_identity else sample.augmented(self.T)


IDENTITY = View("identity", np.eye(4))


def parse_views(spec: str | None) -> list[View]:
    """The views of a spec, the identity first; empty spec: the identity alone."""
    views = [IDENTITY]
    for term in (spec or "").split(","):
        term = term.strip()
        if not term:
            continue
        T = np.eye(4)
        for component in term.split("+"):
            T = view_matrix(component) @ T
        if not any(np.allclose(T, v.T, atol=1e-12) for v in views):
            views.append(View(term, T))
    return views


class ViewDataset:
    """Every item of an inference dataset ((sample, meta) pairs) in each view, frame-major:
    item j is frame j // V in view j % V. The last frame's sample is kept, so a frame is read
    and decoded once for all its views (consecutive items share a DataLoader worker)."""

    def __init__(self, base, views: list[View]):
        self.base, self.views = base, list(views)
        self._last: tuple[int, object] | None = None

    def __len__(self) -> int:
        return len(self.base) * len(self.views)

    def __getitem__(self, j: int):
        i, v = divmod(int(j), len(self.views))
        if self._last is None or self._last[0] != i:
            self._last = (i, self.base[i])
        sample, meta = self._last[1]
        return self.views[v].apply(sample), meta


class TTAConfig(BaseModel):
    """The preset's `infer.tta`: which views `aydiv infer --tta` (or `infer.tta.views`) runs."""

    model_config = ConfigDict(extra="forbid")

    views: str = Field(
        "", description="views beside the original, e.g. flip_y,rot:-0.3927,rot:0.3927 "
        "(empty: no TTA)"
    )  # fmt: skip
    views_per_batch: int = Field(
        0, ge=0, description="views sharing one forward pass (0: all; 1: one view at a time)"
    )
    merge: MergeConfig = Field(default_factory=MergeConfig)

    @field_validator("views")
    @classmethod
    def _parses(cls, spec: str) -> str:
        try:
            parse_views(spec)
        except UsageError as e:
            raise ValueError(str(e)) from None
        return spec
