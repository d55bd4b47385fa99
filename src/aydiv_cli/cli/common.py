"""Shared command-line spellings (docs/ARCHITECTURE.md) and every subcommand's error policy."""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from typer.exceptions import TyperException

from aydiv_cli import procs, startup_gc
from aydiv_cli.console import stderr
from aydiv_cli.errors import AydivError

DEFAULT_CACHE_DIR = Path("aydiv-data/cache")

PresetOpt = Annotated[
    str,
    typer.Option(
        "--preset",
        "-p",
        metavar="NAME|FILE",
        help="built-in preset name (see `aydiv presets list`) or path to a YAML file",
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        metavar="KEY=VALUE",
        help="override a preset value, dotted.key=value (repeatable), "
        "e.g. --set model.fusion.name=none",
    ),
]
CacheDirOpt = Annotated[
    Path,
    typer.Option(
        "--cache-dir",
        metavar="DIR",
        envvar="AYDIV_CACHE_DIR",
        help="frame cache root (env AYDIV_CACHE_DIR)",
        show_default=True,
    ),
]
RunCacheDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--cache-dir",
        metavar="DIR",
        envvar="AYDIV_CACHE_DIR",
        help="frame cache root (env AYDIV_CACHE_DIR; default: the one the run trained on, "
        f"else {DEFAULT_CACHE_DIR})",
        show_envvar=False,
    ),
]
WorkersOpt = Annotated[
    int,
    typer.Option(
        "--workers", min=0, metavar="N", help="parallel worker processes (0 or 1: inline)"
    ),
]
LoaderWorkersOpt = Annotated[
    str | None,
    typer.Option(
        "--loader-workers",
        metavar="N|auto",
        help="DataLoader worker processes (0: in-process; auto, the default: 1 per 8 "
        "cores, 1 to 4)",
    ),
]
OldLoaderWorkersOpt = Annotated[
    str | None,
    typer.Option("--workers", metavar="N|auto", hidden=True, help="old name of --loader-workers"),
]
DeviceOpt = Annotated[
    str, typer.Option("--device", metavar="auto|cpu|cuda", help="where to compute")
]
JsonOpt = Annotated[
    bool,
    typer.Option("--json", help="print one JSON document on stdout; human output on stderr"),
]


DEBUG_ENV = "AYDIV_DEBUG"


def unexpected(err: BaseException) -> AydivError:
    """One line for an exception nobody anticipated (a bug, or a failure not yet named)."""
    text = str(err).strip().splitlines()
    first = f"{text[0][:300]}" if text else "(no message)"
    where = f"{err.filename}: " if isinstance(err, OSError) and err.filename else ""
    return AydivError(
        f"{where}unexpected {type(err).__name__}: {first} "
        f"(run with {DEBUG_ENV}=1 for the traceback)"
    )


def report_error(err: AydivError) -> None:
    for line in str(err).splitlines() or [type(err).__name__]:
        stderr.print(f"[red]aydiv: error:[/red] {escape(line)}", highlight=False, soft_wrap=True)


def command(fn=None, *, resumes_gc: bool = False):
    """Run a command body with aydiv's error policy: user mistakes are one line + exit code.

    The body starts by resuming the garbage collector that `main()` paused for the start-up
    (`aydiv_cli.startup_gc`), unless `resumes_gc`: then the body resumes it itself once its
    set-up is done (`aydiv train`: before the first step); it is resumed when the body ends."""
    if fn is None:
        return functools.partial(command, resumes_gc=resumes_gc)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if not resumes_gc:
            startup_gc.resume()
        try:
            with procs.stop_signals():  # SIGTERM unwinds like Ctrl-C
                return fn(*args, **kwargs)
        except AydivError as err:
            report_error(err)
            raise typer.Exit(err.exit_code) from None
        except OSError as err:  # the filesystem said no: I/O trouble, exit 1
            where = f"{err.filename}: " if err.filename else ""
            report_error(AydivError(f"{where}{err.strerror or err}"))
            raise typer.Exit(1) from None
        except KeyboardInterrupt as err:  # SIGINT or SIGTERM (procs.Terminated)
            name = "SIGTERM" if isinstance(err, procs.Terminated) else "SIGINT"
            stderr.print(
                f"aydiv: interrupted ({name}); to continue, run: {procs.rerun_command()}",
                highlight=False, markup=False, soft_wrap=True,
            )  # fmt: skip
            raise typer.Exit(procs.exit_code(err)) from None
        except Exception as err:
            if isinstance(err, typer.Exit | typer.Abort | TyperException):
                raise  # typer's own usage errors and exits
            if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
                raise
            report_error(unexpected(err))
            raise typer.Exit(1) from None
        finally:
            startup_gc.resume()

    return wrapper
