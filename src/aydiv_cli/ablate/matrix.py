"""Ablation matrices: named rows of `--set` overrides on a preset, read from YAML.

    description: what the study is
    reference: full              # the row others are compared with (default: the first row)
    keep_shared_config: true     # a row that switches a stage keeps the settings both share
    rows:                        # row name -> list of dotted.key=value overrides
      full: [model.fusion.name=sffa]
      no_sffa: [model.fusion.name=none]
    tables:                      # optional: how ablation.md groups the rows
      - {title: "Table 4: components", rows: [full, no_sffa]}

`matrix: paper` names the file shipped in the presets' `ablations/` folder; anything else is
a path. Every problem (unknown key, duplicate row name, a row that is not a list of
`key=value` strings, a table naming an unknown row) is one line naming its place, and the
whole set is a UsageError (exit 2).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from aydiv_cli.errors import UsageError
from aydiv_cli.preset import loader

ROW_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def _override(text: str) -> str:
    try:
        loader.parse_override(text)
    except UsageError:
        raise ValueError(f"expected a dotted.key=value override (got {text!r})") from None
    return text


def _none_is_empty(v: Any) -> Any:
    return [] if v is None else v


def _row_name(name: str) -> str:
    if not ROW_NAME.match(name):
        raise ValueError(
            f"row name {name!r}: use letters, digits, '_', '-' and '.' (it names a directory)"
        )
    return name


Override = Annotated[str, Field(strict=True), AfterValidator(_override)]
RowName = Annotated[str, AfterValidator(_row_name)]


class TableSpec(BaseModel):
    """One table of ablation.md: a title and the rows it shows, in order."""

    model_config = ConfigDict(extra="forbid")

    title: str
    rows: list[str] = Field(min_length=1)
    note: str = ""


class Matrix(BaseModel):
    """The rows of an ablation study (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")

    description: str = ""
    reference: str | None = Field(
        None, description="row the drops are measured against (default: the first row)"
    )
    keep_shared_config: bool = Field(
        True,
        description="a row that switches a stage (X.name=other) keeps the values of the "
        "preset's stage config that the other stage also has (e.g. embed_dim, depths, heads, "
        "window from gcfat to gcvit), so rows differ only in the component",
    )
    rows: dict[RowName, Annotated[list[Override], BeforeValidator(_none_is_empty)]] = Field(
        min_length=1
    )
    tables: list[TableSpec] = Field(default_factory=list)

    @property
    def reference_row(self) -> str:
        return self.reference or next(iter(self.rows))


def builtin_dir() -> Path:
    return loader.builtin_dir() / "ablations"


def builtin_names() -> list[str]:
    return sorted(p.stem for p in builtin_dir().glob("*.yaml"))


def find_matrix(ref: str) -> Path:
    """`paper` (a shipped matrix) or a path to a YAML file."""
    if ref.endswith(loader.PRESET_SUFFIXES) or "/" in ref:
        path = Path(ref)
        if not path.is_file():
            raise UsageError(f"--matrix {ref}: no such file")
        return path
    path = builtin_dir() / f"{ref}.yaml"
    if not path.is_file():
        raise UsageError(
            f"--matrix {ref!r}: unknown matrix (shipped: {', '.join(builtin_names())}); "
            "or give a path to a .yaml file"
        )
    return path


def _duplicates(node: yaml.Node, where: tuple = ()) -> list[tuple[str, str]]:
    """Mapping keys given twice anywhere in a composed YAML document (safe_load keeps the last
    one silently)."""
    out: list[tuple[str, str]] = []
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            k = str(key.value)
            line = key.start_mark.line + 1
            if k in seen:
                what = "duplicate row name" if where == ("rows",) else "duplicate key"
                out.append((".".join((*where, k)), f"{what} (lines {seen[k]} and {line})"))
            else:
                seen[k] = line
            out += _duplicates(value, (*where, k))
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            out += _duplicates(item, (*where, str(i)))
    return out


def load_matrix(ref: str) -> tuple[Matrix, Path]:
    """The validated matrix named by `ref` and its file; UsageError, one line per problem."""
    path = find_matrix(ref)
    try:
        text = path.read_text()
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except OSError as e:
        raise UsageError(f"{path}: cannot read the matrix ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise UsageError(f"{path}: not a UTF-8 text file (byte {e.start})") from None
    except yaml.YAMLError as e:
        raise loader.yaml_problem(path, e) from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: a matrix is a YAML mapping with `rows:` at the top level")
    problems = _duplicates(node) if node is not None else []
    matrix = None
    try:
        matrix = Matrix.model_validate(data)
    except ValidationError as e:
        problems += loader._problems(e)
    if matrix is not None:
        if matrix.reference is not None and matrix.reference not in matrix.rows:
            problems.append(("reference", f"no row named {matrix.reference!r}"))
        for i, table in enumerate(matrix.tables):
            for j, name in enumerate(table.rows):
                if name not in matrix.rows:
                    problems.append((f"tables.{i}.rows.{j}", f"no row named {name!r}"))
    if problems:
        raise UsageError("\n".join(f"{path}: {loc or '<top>'}: {msg}" for loc, msg in problems))
    return matrix, path
