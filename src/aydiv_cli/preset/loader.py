"""Load presets: YAML + `base:` inheritance + `--set` overrides, validated by pydantic.

Order: read the file (`yaml.safe_load`), recursively merge it over its `base:` preset
(mappings merge key by key, everything else is replaced), apply `--set dotted.key=value`
overrides (values parsed as YAML scalars/lists, then typed by the models), validate the
result with `extra="forbid"` models and each named stage's own config model. Every problem
becomes one line `<preset>: <dotted.key>: <what was expected>` in a UsageError (exit 2).
"""

from __future__ import annotations

import copy
import hashlib
import importlib.resources
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from aydiv_cli import registry
from aydiv_cli.config.stage_spec import stage_fields, stage_values
from aydiv_cli.errors import UsageError
from aydiv_cli.preset.schema import Preset
from aydiv_cli.rundir import SAFE_LOADER, RunDir

PRESET_SUFFIXES = (".yaml", ".yml")


class PresetError(UsageError):
    """One or more problems with a preset; the message holds one line per problem."""

    def __init__(self, source: str, problems: list[tuple[str, str]]):
        self.source = source
        self.problems = problems
        super().__init__("\n".join(f"{source}: {loc or '<top>'}: {msg}" for loc, msg in problems))


# -- finding preset files --------------------------------------------------------------


def builtin_dir() -> Path:
    return Path(str(importlib.resources.files("aydiv_presets")))


def builtin_names() -> list[str]:
    return sorted(p.stem for p in builtin_dir().glob("*.yaml"))


def find_preset(ref: str, relative_to: Path | None = None) -> Path:
    """A preset reference (built-in name, or path to a YAML file) to its file."""
    as_path = Path(ref)
    candidates = []
    if ref.endswith(PRESET_SUFFIXES) or "/" in ref:
        if relative_to is not None and not as_path.is_absolute():
            candidates.append(relative_to / as_path)
        candidates.append(as_path)
    else:
        if relative_to is not None:
            candidates += [relative_to / f"{ref}{s}" for s in PRESET_SUFFIXES]
        candidates.append(builtin_dir() / f"{ref}.yaml")
    for c in candidates:
        if c.is_file():
            return c
    if ref.endswith(PRESET_SUFFIXES) or "/" in ref:
        raise UsageError(f"preset file {ref} does not exist")
    import difflib

    close = difflib.get_close_matches(ref, builtin_names(), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise UsageError(
        f"unknown preset {ref!r} (built-in: {', '.join(builtin_names())}){hint}; "
        "or give a path to a .yaml file"
    )


def yaml_problem(path: Path, e: yaml.YAMLError) -> UsageError:
    """One line for a YAML syntax error: the file, the line when known, the problem."""
    mark = getattr(e, "problem_mark", None)
    where = f" line {mark.line + 1}:" if mark is not None else ""
    return UsageError(f"{path}:{where} not valid YAML ({getattr(e, 'problem', None) or e})")


def read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.load(path.read_text(), Loader=SAFE_LOADER)
    except OSError as e:
        raise UsageError(f"{path}: cannot read preset ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise UsageError(f"{path}: not a UTF-8 text file (byte {e.start})") from None
    except yaml.YAMLError as e:
        raise yaml_problem(path, e) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise UsageError(f"{path}: a preset must be a YAML mapping at the top level")
    return data


# -- merging and overrides ---------------------------------------------------------------


def merge(base: Any, over: Any) -> Any:
    """Deep-merge `over` onto `base`. Mappings merge; other values replace.

    A stage spec (a mapping with `name`) whose name changes drops the base's `config`.
    """
    if not (isinstance(base, dict) and isinstance(over, dict)):
        return copy.deepcopy(over)
    out = copy.deepcopy(base)
    if "name" in over and "config" in out and over["name"] != out.get("name"):
        out.pop("config")
    for k, v in over.items():
        out[k] = merge(out[k], v) if k in out else copy.deepcopy(v)
    return out


def load_raw(ref: str, relative_to: Path | None = None, _seen: tuple = ()) -> dict[str, Any]:
    """A preset file merged over its bases, not yet validated."""
    path = find_preset(ref, relative_to).resolve()
    if path in _seen:
        chain = " -> ".join(str(p) for p in (*_seen, path))
        raise UsageError(f"preset base cycle: {chain}")
    data = read_yaml(path)
    data.setdefault("name", path.stem)
    base = data.pop("base", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise PresetError(str(path), [("base", "must be a preset name or a path")])
    parent = load_raw(base, path.parent, (*_seen, path))
    parent.pop("name", None)
    parent.pop("description", None)
    return merge(parent, data)


def parse_override(text: str) -> tuple[list[str], Any]:
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise UsageError(f"--set {text!r}: expected dotted.key=value")
    try:
        parsed = yaml.safe_load(value) if value.strip() else ""
    except yaml.YAMLError:
        parsed = value
    return key.split("."), parsed


def apply_override(data: dict[str, Any], text: str) -> None:
    """Set one `dotted.key=value` in the raw preset (list items by index: `a.0=1`)."""
    path, value = parse_override(text)
    node: Any = data
    for i, part in enumerate(path[:-1]):
        where = ".".join(path[: i + 1])
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise UsageError(f"--set {text}: {where} is not an index of the list")
            node = node[int(part)]
            continue
        if not isinstance(node, dict):
            raise UsageError(f"--set {text}: {'.'.join(path[:i])} is not a mapping")
        if node.get(part) is None:
            node[part] = {}
        node = node[part]
    last = path[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise UsageError(f"--set {text}: {last} is not an index of the list")
        node[int(last)] = value
    elif isinstance(node, dict):
        if last == "name" and "config" in node and node.get("name") != value:
            node.pop("config")  # a different stage: its config starts from its defaults
        node[last] = value
    else:
        raise UsageError(f"--set {text}: {'.'.join(path[:-1])} is not a mapping")


# -- validation ---------------------------------------------------------------------------


def _loc(parts) -> str:
    return ".".join(str(p) for p in parts)


def _problems(err: ValidationError, prefix: tuple = ()) -> list[tuple[str, str]]:
    out = []
    for e in err.errors():
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] == "missing":
            msg = "required key is missing"
        elif "input" in e and e["type"] not in ("value_error",):
            shown = repr(e["input"])
            msg = f"{msg} (got {shown if len(shown) < 60 else shown[:57] + '...'})"
        out.append((_loc(prefix + tuple(e["loc"])), msg))
    return out


def validate(data: dict[str, Any], source: str = "preset") -> Preset:
    """Validate a raw preset dict; resolve and validate every stage's config."""
    try:
        preset = Preset.model_validate(data)
    except ValidationError as e:
        raise PresetError(source, _problems(e)) from None
    problems = []
    for loc, kind, spec in stage_values(preset):
        try:
            cls = registry.get(kind, spec.name)
        except UsageError as e:
            problems.append((_loc(loc + ("name",)), str(e)))
            continue
        raw = spec.config
        if isinstance(raw, BaseModel):
            raw = raw.model_dump()
        if raw is None:
            raw = {}
        if not isinstance(raw, dict):
            problems.append((_loc(loc + ("config",)), "must be a mapping"))
            continue
        try:
            spec.config = cls.Config.model_validate(raw)
        except ValidationError as e:
            problems.extend(_problems(e, loc + ("config",)))
    if problems:
        raise PresetError(source, problems)
    return preset


@dataclass
class LoadedPreset:
    preset: Preset
    resolved: dict[str, Any]  # the validated preset with every default filled in
    hash: str


def resolved_dict(preset: Preset) -> dict[str, Any]:
    return preset.model_dump(mode="json")


def preset_hash(resolved: dict[str, Any]) -> str:
    blob = json.dumps(resolved, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def load(ref: str, overrides: list[str] | tuple[str, ...] = ()) -> LoadedPreset:
    """Load, merge, override and validate a preset by name or path."""
    data = load_raw(ref)
    for text in overrides:
        apply_override(data, text)
    source = f"preset {ref}" + (" (with --set overrides)" if overrides else "")
    preset = validate(data, source)
    _check_epochs_override(preset, ref, overrides)
    resolved = resolved_dict(preset)
    return LoadedPreset(preset, resolved, preset_hash(resolved))


def _check_epochs_override(preset: Preset, ref: str, overrides) -> None:
    """`--set train.epochs=N` on a preset whose `train.steps` is set would change nothing
    (steps win): one line instead of a silently unchanged schedule."""
    keys = {".".join(parse_override(text)[0]) for text in overrides}
    if "train.epochs" in keys and "train.steps" not in keys and preset.train.steps:
        raise UsageError(
            f"--set train.epochs has no effect: preset {ref} sets train.steps="
            f"{preset.train.steps}, which wins over epochs; add --set train.steps=null"
        )


def load_resolved(resolved: dict[str, Any], source: str) -> LoadedPreset:
    """Re-validate a resolved preset (e.g. the copy stored in a run directory)."""
    preset = validate(copy.deepcopy(resolved), source)
    res = resolved_dict(preset)
    return LoadedPreset(preset, res, preset_hash(res))


# -- JSON Schema ---------------------------------------------------------------------------


def load_run(run: RunDir, overrides: list[str] | tuple[str, ...] = ()) -> LoadedPreset:
    """The preset a run directory was trained with (its resolved preset.yaml), plus `--set`
    overrides (e.g. test-time thresholds): what `aydiv train --resume`, `aydiv infer` and
    `aydiv eval --run` start from."""
    data = run.read_preset()
    for text in overrides:
        apply_override(data, text)
    source = str(run.preset_file) + (" (with --set overrides)" if overrides else "")
    return load_resolved(data, source)


def differing_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two resolved presets differ (for "trained with another preset")."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += differing_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def json_schema() -> dict[str, Any]:
    """JSON Schema of presets, with each stage field a `oneOf` over the registered stages."""
    schema = Preset.model_json_schema()
    defs = schema.setdefault("$defs", {})
    for loc, kind in stage_fields(Preset):
        options = []
        for entry in registry.entries(kind):
            cls = entry.load()
            cfg = cls.Config.model_json_schema(ref_template="#/$defs/{model}")
            for k, v in cfg.pop("$defs", {}).items():
                defs.setdefault(k, v)
            def_name = f"{kind}.{entry.name}"
            defs[def_name] = cfg
            options.append(
                {
                    "type": "object",
                    "additionalProperties": False,
                    "required": ["name"],
                    "properties": {
                        "name": {"const": entry.name},
                        "config": {"$ref": f"#/$defs/{def_name}"},
                    },
                }
            )
        node = schema
        for i, part in enumerate(loc):
            props = node.get("properties")
            if props is None and "$ref" in node:
                node = defs[node["$ref"].split("/")[-1]]
                props = node["properties"]
            if i == len(loc) - 1:
                desc = props[part].get("description", f"a {kind} stage")
                props[part] = {"description": desc, "oneOf": options}
            else:
                node = props[part]
                if "$ref" in node:
                    node = defs[node["$ref"].split("/")[-1]]
                elif "anyOf" in node:  # Optional[Model]
                    node = next(
                        defs[o["$ref"].split("/")[-1]] for o in node["anyOf"] if "$ref" in o
                    )
    defs.pop("StageSpec", None)
    return schema
