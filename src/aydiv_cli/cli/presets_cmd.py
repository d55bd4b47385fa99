"""`aydiv presets list | show | schema`."""

from __future__ import annotations

import json
import sys
from typing import Annotated

import typer
import yaml
from rich.table import Table

from aydiv_cli.cli.common import JsonOpt, SetOpt, command
from aydiv_cli.console import Output
from aydiv_cli.preset import loader

app = typer.Typer(help="List, show and validate presets.", no_args_is_help=True)


@app.command("list", epilog="Example: aydiv presets list")
@command
def list_presets(json_mode: JsonOpt = False) -> None:
    """List the built-in presets with their descriptions."""
    out = Output(json_mode)
    rows = []
    for name in loader.builtin_names():
        raw = loader.read_yaml(loader.builtin_dir() / f"{name}.yaml")
        rows.append(
            {"name": name, "base": raw.get("base"), "description": raw.get("description", "")}
        )
    table = Table(title="built-in presets")
    for col in ("name", "base", "description"):
        table.add_column(col, overflow="fold")
    for r in rows:
        table.add_row(r["name"], r["base"] or "-", r["description"])
    out.show(table)
    out.result({"presets": rows})


@app.command(
    "show", epilog="Example: aydiv presets show synth-tiny --resolved --set train.epochs=2"
)
@command
def show(
    preset: Annotated[str, typer.Argument(help="preset name or YAML path")],
    resolved: Annotated[
        bool,
        typer.Option("--resolved", help="merge bases, apply --set, fill every default"),
    ] = False,
    overrides: SetOpt = None,
    json_mode: JsonOpt = False,
) -> None:
    """Print a preset as written, or fully resolved and validated with --resolved."""
    if resolved or overrides:
        loaded = loader.load(preset, overrides or [])
        doc = {"hash": loaded.hash, **loaded.resolved} if json_mode else loaded.resolved
    else:
        path = loader.find_preset(preset)
        if not json_mode:
            sys.stdout.write(path.read_text())
            return
        doc = loader.read_yaml(path)
    if json_mode:
        Output(True).result(doc)
    else:
        sys.stdout.write(yaml.safe_dump(doc, sort_keys=False))


@app.command("schema", epilog="Example: aydiv presets schema > aydiv-preset.schema.json")
@command
def schema() -> None:
    """Print the JSON Schema of presets (stage configs included) on stdout."""
    sys.stdout.write(json.dumps(loader.json_schema(), indent=2) + "\n")
