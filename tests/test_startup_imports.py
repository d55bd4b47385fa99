"""Start-up: what the command line imports before it needs it (fresh interpreters).

`aydiv --help`, `aydiv eval --help` and every command's option parsing import no torch,
spconv, cv2, pandas or scipy; `aydiv train` imports torch and spconv (it builds a model)
but neither pandas (pyarrow's `to_numpy` pulled it in) nor the stages its preset does not
name (run.json counted them by importing each). The garbage collector `main()` pauses for
the start-up runs again afterwards, with the start-up's objects frozen (`startup_gc`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from trainkit import micro_cache, micro_preset

from aydiv_cli.cache import FrameCache
from aydiv_cli.data.gtdb import ensure_database

HEAVY = ("torch", "spconv", "cv2", "pandas", "scipy", "matplotlib")


def _imported_after(code: str, watch: tuple[str, ...]) -> list[str]:
    """The modules of `watch` that are in sys.modules after running `code`."""
    return _run(code, f"[m for m in {watch!r} if m in sys.modules]")


def _run(code: str, expr: str):
    """The value of the Python expression `expr` after running `code` in a fresh process."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps({expr}))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "100"},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _cli(*args: str) -> str:
    """Python code running `aydiv ARGS` as the entry point does, then noting the collector's
    state (`GC = (enabled, objects frozen)`)."""
    return (
        "import gc, sys\nfrom aydiv_cli.cli import main\n"
        f"sys.argv = ['aydiv', *{list(args)!r}]\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "GC = (gc.isenabled(), gc.get_freeze_count())\n"
    )


def test_importing_the_cli_imports_no_heavy_library():
    assert _imported_after("import aydiv_cli.cli", HEAVY) == []


def test_help_pages_import_no_heavy_library():
    assert _imported_after(_cli("--help"), HEAVY) == []
    assert _imported_after(_cli("eval", "--help"), HEAVY) == []
    assert _imported_after(_cli("train", "--help"), HEAVY) == []


def test_train_imports_torch_but_not_pandas_nor_unused_stages(tmp_path_factory, tmp_path):
    preset, cache = micro_preset(tmp_path_factory), micro_cache(tmp_path_factory)
    ensure_database(FrameCache(cache / "synth-micro" / "train"))  # as a second run finds it
    args = ["train", "--preset", str(preset), "--cache-dir", str(cache), "--out",
            str(tmp_path / "run"), "--loader-workers", "0", "--max-steps", "1",
            "--set", "train.val.every=0", "--json"]  # fmt: skip
    unused = ("aydiv_stages.metrics.av2", "aydiv_stages.sources.waymo", "pyarrow.compute")
    watch = ("torch", "spconv", "pandas", *unused)
    got, (gc_on, frozen) = _run(_cli(*args), f"[[m for m in {watch!r} if m in sys.modules], GC]")
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()
    assert got == ["torch", "spconv"]
    assert gc_on and frozen > 100_000  # resumed before the first step, torch's objects frozen


def test_other_commands_resume_the_collector_as_they_start():
    gc_on, frozen = _run(_cli("presets", "list", "--json"), "GC")
    assert gc_on and frozen > 10_000
    assert _run("import gc\nimport aydiv_cli.cli", "gc.isenabled()") is True  # as a library
