"""`aydiv stages list`: every registered stage with its origin and config fields."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from aydiv_cli import registry
from aydiv_cli.cli.common import JsonOpt, command
from aydiv_cli.console import Output
from aydiv_cli.errors import UsageError

app = typer.Typer(
    help="Inspect the stage registry (built-in and plugin stages).", no_args_is_help=True
)


@app.command(
    "list",
    epilog="Example: aydiv stages list --kind source --json",
)
@command
def list_stages(
    kind: Annotated[
        str | None, typer.Option("--kind", metavar="KIND", help="only stages of this kind")
    ] = None,
    json_mode: JsonOpt = False,
) -> None:
    """List stages: kind, name, origin distribution and config fields."""
    out = Output(json_mode)
    if kind is not None and kind not in registry.kinds():
        raise UsageError(f"unknown stage kind {kind!r} (known: {', '.join(registry.kinds())})")
    rows = []
    for entry in registry.entries(kind):
        row = {
            "kind": entry.kind,
            "name": entry.name,
            "origin": entry.origin,
            "class": entry.entry_point.value,
        }
        try:
            cls = entry.load()
            fields = registry.config_fields(cls)
        except Exception as e:  # a broken plugin is listed as broken, never fatal here
            if not isinstance(e, registry.StageLoadError):
                e = registry.StageLoadError(
                    f"stage {entry.kind}.{entry.name} from {entry.origin}: {type(e).__name__}: {e}"
                )
            row.update(summary="", config=[], error=str(e))
        else:
            doc = (cls.__doc__ or "").strip()
            row.update(summary=doc.splitlines()[0] if doc else "", config=fields)
        rows.append(row)
    if kind is None:
        for b in registry.broken():
            rows.append({"kind": "?", "summary": "", "config": [], **b})
    table = Table(title="aydiv stages", show_lines=False)
    for col in ("kind", "name", "origin", "config fields"):
        table.add_column(col, overflow="fold")
    for r in rows:
        fields = ", ".join(
            f"{f['name']}: {f['type']}" + ("" if f["required"] else f" = {f['default']!r}")
            for f in r["config"]
        )
        if "error" in r:
            fields = f"[red]{r['error']}[/red]"
        table.add_row(r["kind"], r["name"], r["origin"], fields or "-")
    out.show(table)
    out.result({"stages": rows})
