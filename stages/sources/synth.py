"""`source: synth` — the built-in synthetic driving world, so aydiv runs with no data.

Each split has `frames[split]` frames cut into work units of `frames_per_shard` frames named
"00000", "00001", ...; unit u of split s holds frame indices [u * fps, (u + 1) * fps), its
segment is "synth-<split>-<unit>" and frame k of the split has timestamp
T0 + k * 100 ms, so frame ids "<segment>/<timestamp_us>" are unique in the split and
increase within a segment. A frame depends only on (seed, split, index): the same unit
always gives the same bytes. See `aydiv_cli.synth` for the world itself.

Category strings ("car", "van", "truck", "pedestrian", "cyclist", and the distractors
"container", "post", "mailbox", "barrier") map to preset classes through `labels`
(default VEHICLE / PEDESTRIAN / CYCLIST); categories not in the table are unlabelled
(label None) but kept as boxes, so KITTI-style evaluation can ignore them.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import ClassVar

from aydiv_cli.contracts.source import SourceStage, WorkUnit
from aydiv_cli.errors import UsageError
from aydiv_cli.frames import BASE_POINT_FEATURES, Frame
from aydiv_cli.synth.config import SynthConfig
from aydiv_cli.synth.world import FRAME_PERIOD_US, T0_US, SynthWorld


class SynthSource(SourceStage):
    """Generates frames of the synthetic world (LiDAR x, y, z, intensity + cameras + labels)."""

    kind: ClassVar[str] = "source"
    name: ClassVar[str] = "synth"
    Config: ClassVar[type[SynthConfig]] = SynthConfig
    needs_source_dir: ClassVar[bool] = False

    def __init__(self, config: SynthConfig | None = None, source_dir=None, on_error="fail"):
        super().__init__(config, source_dir=source_dir, on_error=on_error)
        self._world: SynthWorld | None = None

    @property
    def world(self) -> SynthWorld:
        if self._world is None:
            self._world = SynthWorld(self.config)
        return self._world

    def splits(self) -> list[str]:
        return list(self.config.frames)

    def point_features(self) -> tuple[str, ...]:
        return BASE_POINT_FEATURES

    def _count(self, split: str) -> int:
        if split not in self.config.frames:
            raise UsageError(
                f"synth has no split {split!r} (configured: {', '.join(self.config.frames)})"
            )
        return self.config.frames[split]

    def units(self, split: str) -> list[WorkUnit]:
        n, per = self._count(split), self.config.frames_per_shard
        return [WorkUnit(f"{u:05d}", min(per, n - u * per)) for u in range((n + per - 1) // per)]

    def frames(self, split: str, unit: str, limit: int | None = None) -> Iterator[Frame]:
        n, per = self._count(split), self.config.frames_per_shard
        names = {u.name: i for i, u in enumerate(self.units(split))}
        if unit not in names:
            raise UsageError(f"synth split {split!r} has no unit {unit!r} ({len(names)} units)")
        start = names[unit] * per
        stop = min(start + per, n)
        if limit is not None:
            stop = min(stop, start + max(limit, 0))
        segment = f"synth-{split}-{unit}"
        for index in range(start, stop):
            yield self.world.frame(split, index, segment, T0_US + index * FRAME_PERIOD_US)
