"""The stage registry: every pluggable part of aydiv is a `Stage` found through entry points.

A stage is a small class with a `kind` (`source`, `depth`, `image_backbone`, `fusion`,
`roi_fusion`, `metric`, ...), a `name`, a pydantic `Config` model and one method for its
job. Built-in stages are registered exactly like third-party ones: an entry point in the
group `aydiv.stages` named `<kind>.<name>` whose value is the stage class, e.g.

    [project.entry-points."aydiv.stages"]
    "metric.my_metric" = "my_package.metrics:MyMetric"

Entry points are read once per process (`refresh()` re-reads them, e.g. after a plugin
was put on `sys.path`); a stage module is imported only when that stage is first used or
listed.
"""

from __future__ import annotations

import difflib
import importlib.metadata as md
from dataclasses import dataclass
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict
from pydantic_core import to_jsonable_python

from aydiv_cli.errors import AydivError, UsageError

ENTRY_POINT_GROUP = "aydiv.stages"


class StageLoadError(AydivError):
    """A registered stage's module could not be imported (exit 1)."""


class StageConfig(BaseModel):
    """Base of every stage's `Config`: unknown keys are errors, fields are typed."""

    model_config = ConfigDict(extra="forbid")


class Stage:
    """Base class of all stages. Subclasses set `kind`, `name` and `Config`."""

    kind: ClassVar[str]
    name: ClassVar[str]
    Config: ClassVar[type[StageConfig]] = StageConfig

    def __init__(self, config: StageConfig | None = None):
        self.config = config if config is not None else self.Config()


@dataclass(frozen=True)
class StageEntry:
    """One registered stage: where it comes from, loaded on demand."""

    kind: str
    name: str
    origin: str  # "<distribution> <version>"
    entry_point: md.EntryPoint

    def load(self) -> type[Stage]:
        try:
            cls = self.entry_point.load()
        except Exception as e:  # a broken plugin must not take the whole CLI down
            raise StageLoadError(
                f"stage {self.kind}.{self.name} ({self.entry_point.value}) from {self.origin} "
                f"failed to import: {type(e).__name__}: {e}"
            ) from e
        if not (isinstance(cls, type) and issubclass(cls, Stage)):
            raise StageLoadError(
                f"entry point {self.entry_point.name!r} ({self.entry_point.value}) from "
                f"{self.origin} is not an aydiv Stage class"
            )
        if (getattr(cls, "kind", None), getattr(cls, "name", None)) != (self.kind, self.name):
            raise StageLoadError(
                f"entry point {self.entry_point.name!r} from {self.origin} points at a stage "
                f"that calls itself {cls.kind}.{cls.name}"
            )
        return cls


_entries: dict[tuple[str, str], StageEntry] | None = None
#: entry points that cannot be stages at all (a name that is not <kind>.<name>): listed by
#: `aydiv stages list` with the reason, ignored by everything else
_broken: list[dict[str, str]] = []


def refresh() -> None:
    """Forget what was discovered; the next lookup reads the entry points again."""
    global _entries
    _entries = None


def broken() -> list[dict[str, str]]:
    """Malformed entry points of the group: name, value, origin and why."""
    _discover()
    return list(_broken)


def _discover() -> dict[tuple[str, str], StageEntry]:
    global _entries
    if _entries is None:
        found: dict[tuple[str, str], StageEntry] = {}
        _broken.clear()
        for dist in md.distributions():
            eps = [ep for ep in dist.entry_points if ep.group == ENTRY_POINT_GROUP]
            if not eps:
                continue
            origin = f"{dist.metadata['Name']} {dist.version}"
            for ep in eps:
                kind, sep, name = ep.name.partition(".")
                if not sep or not kind or not name:
                    why = f"entry point {ep.name!r} from {origin} must be named <kind>.<name>"
                    _broken.append(
                        {"name": ep.name, "class": ep.value, "origin": origin, "error": why}
                    )
                    continue
                # The first distribution on sys.path wins, as importlib does for modules.
                found.setdefault((kind, name), StageEntry(kind, name, origin, ep))
        _entries = found
    return _entries


def entries(kind: str | None = None) -> list[StageEntry]:
    """All registered stages (of one kind), sorted by kind then name."""
    return sorted(
        (e for e in _discover().values() if kind is None or e.kind == kind),
        key=lambda e: (e.kind, e.name),
    )


def kinds() -> list[str]:
    return sorted({e.kind for e in _discover().values()})


def names(kind: str) -> list[str]:
    return [e.name for e in entries(kind)]


def unknown_stage_message(kind: str, name: str) -> str:
    known = names(kind)
    if not known:
        return f"unknown {kind} stage {name!r}: no stages of kind {kind!r} are registered"
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown {kind} stage {name!r} (known: {', '.join(known)}){hint}"


def get(kind: str, name: str) -> type[Stage]:
    """The stage class registered as `kind.name`; UsageError naming the known ones if absent."""
    entry = _discover().get((kind, name))
    if entry is None:
        raise UsageError(unknown_stage_message(kind, name))
    return entry.load()


def create(kind: str, name: str, config: dict[str, Any] | StageConfig | None = None, **kw):
    """Instantiate a stage from a (validated or raw) config."""
    cls = get(kind, name)
    if not isinstance(config, StageConfig):
        config = cls.Config.model_validate(config or {})
    return cls(config, **kw)


def config_fields(cls: type[Stage]) -> list[dict[str, Any]]:
    """Name, type and default of each config field, for `aydiv stages list`."""
    out = []
    for field_name, field in cls.Config.model_fields.items():
        annotation = field.annotation
        type_name = getattr(annotation, "__name__", None) or str(annotation)
        default = None if field.is_required() else field.get_default(call_default_factory=True)
        default = to_jsonable_python(default)
        out.append(
            {
                "name": field_name,
                "type": type_name.replace("typing.", ""),
                "default": default,
                "required": field.is_required(),
                "description": field.description or "",
            }
        )
    return out
