"""`aydiv doctor`: the environment a run would see, and what in it is broken (exit 1)."""

from __future__ import annotations

from rich.table import Table

from aydiv_cli.cli.common import DEFAULT_CACHE_DIR, CacheDirOpt, JsonOpt, command
from aydiv_cli.console import Output
from aydiv_cli.errors import AydivError

EXAMPLE = "Example: aydiv doctor --json > env.json"


def _rows(env: dict) -> list[tuple[str, str]]:
    cuda, sp, cpu, cache = env["cuda"], env["spconv"], env["cpu"], env["cache"]
    tv = env["torch"]
    gpus = ", ".join(f"{g['index']}: {g['name']} {g['memory_gib']} GiB" for g in cuda["gpus"])
    bf16 = ", ".join(k for k, v in cpu["bf16_units"].items() if v) or "none found"
    rows = [
        ("aydiv", env["aydiv"]),
        ("python", f"{env['python']['version']} ({env['python']['executable']})"),
        ("torch", f"{tv['version']} (CUDA build: {tv['cuda_build'] or 'none'})"),
        ("CUDA", f"runtime {cuda['runtime'] or '-'}, driver {cuda['driver'] or '-'}, "
                 f"cuDNN {cuda['cudnn'] or '-'}"),
        ("GPUs", gpus or "none"),
        ("spconv", f"{', '.join(sp['distributions']) or 'not installed'}; matches torch: "
                   f"{'yes' if sp.get('matches_torch') else 'NO'} (for this torch: "
                   f"{sp['recommended']})"),
        ("CPU", f"{cpu['cores']} cores, torch threads {cpu['torch_threads']}, bfloat16 units: "
                f"{bf16}"),
    ]  # fmt: skip
    if cache:
        state = "" if cache["exists"] else " (not created yet)"
        rows.append(("cache", f"{cache['path']}{state}, {cache['free_gib']} GiB free"))
    st = env["stages"]
    rows.append(("stages", f"{st['registered']} registered, {len(st['broken'])} failing to import"))
    return rows


@command
def doctor(cache_dir: CacheDirOpt = DEFAULT_CACHE_DIR, json_mode: JsonOpt = False) -> None:
    """Versions (aydiv, Python, torch, CUDA, cuDNN, spconv), GPUs, threads, cache disk and
    stages; exits 1 naming what a run needs that is broken (e.g. a spconv/CUDA mismatch)."""
    from aydiv_cli import environment

    out = Output(json_mode)
    env = environment.collect(cache_dir)
    table = Table(title="aydiv doctor", show_header=False)
    table.add_column("what", style="bold")
    table.add_column("found", overflow="fold")
    for k, v in _rows(env):
        table.add_row(k, v)
    out.show(table)
    for w in env["warnings"]:
        out.warn(w)
    out.result(env)
    if env["problems"]:
        raise AydivError("\n".join(env["problems"]))
    out.info("everything a run needs is in place")
