"""The `aydiv` command line: one typer app, one module per subcommand."""

from __future__ import annotations

import os

import typer

from aydiv_cli import __version__
from aydiv_cli.cli import completion, option_rules

app = typer.Typer(
    name="aydiv",
    help="LiDAR + camera 3D object detection with the AYDIV architecture "
    "(GCFAT, SFFA, VGA on Voxel R-CNN).",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,  # the app's own --install-completion / --show-completion SHELL
    cls=option_rules.AydivGroup,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"aydiv {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False,
        "--version",
        callback=_version,
        is_eager=True,
        help="print the version and exit",
    ),
    verify: str | None = typer.Option(
        None,
        "--verify",
        metavar="full|fast|off",
        help="check cache shards against their sha256: full (every first open), fast "
        "(default: once, then while unchanged), off (env AYDIV_VERIFY)",
    ),
    progress_seconds: float | None = typer.Option(
        None,
        "--progress-seconds",
        min=0.0,
        metavar="S",
        help="off a terminal, long commands log a progress line every S seconds (default 30, "
        "0: none; env AYDIV_PROGRESS_SECONDS)",
    ),
    show_completion: str | None = completion.option(
        "--show-completion", completion.show, "print the shell completion script"
    ),
    install_completion: str | None = completion.option(
        "--install-completion", completion.install, "install shell completion"
    ),
) -> None:
    """LiDAR + camera 3D object detection with the AYDIV architecture."""
    if progress_seconds is not None:
        from aydiv_cli.plain_progress import PERIOD_ENV

        os.environ[PERIOD_ENV] = f"{progress_seconds:g}"  # worker processes see it too
    if verify is not None:
        from aydiv_cli.cache.verify import MODES, VERIFY_ENV

        if verify not in MODES:
            raise typer.BadParameter(f"expected one of {', '.join(MODES)}", param_hint="--verify")
        os.environ[VERIFY_ENV] = verify  # so worker processes and torchrun ranks see it


def _register() -> None:
    from aydiv_cli.cli import (
        ablate_cmd,
        convert_cmd,
        depth_cmd,
        doctor_cmd,
        ensemble_cmd,
        eval_cmd,
        infer_cmd,
        presets_cmd,
        show_cmd,
        stages_cmd,
        train_cmd,
    )

    app.command("convert", epilog=convert_cmd.EXAMPLE)(convert_cmd.convert)
    app.add_typer(depth_cmd.app, name="depth")
    app.command("train", epilog=train_cmd.EXAMPLE)(train_cmd.train)
    app.command("infer", epilog=infer_cmd.EXAMPLE)(infer_cmd.infer)
    app.command("eval", epilog=eval_cmd.EXAMPLE)(eval_cmd.eval_)
    app.command("ensemble", epilog=ensemble_cmd.EXAMPLE)(ensemble_cmd.ensemble)
    app.command("ablate", epilog=ablate_cmd.EXAMPLE)(ablate_cmd.ablate)
    app.command("show", epilog=show_cmd.EXAMPLE)(show_cmd.show)
    app.add_typer(presets_cmd.app, name="presets")
    app.add_typer(stages_cmd.app, name="stages")
    app.command("doctor", epilog=doctor_cmd.EXAMPLE)(doctor_cmd.doctor)
    option_rules.apply(app)
    completion.register()


_register()


def main() -> None:
    import sys

    from aydiv_cli import startup_gc

    startup_gc.pause()  # until the command's set-up is done (cli.common.command)
    try:
        app(args=completion.bare_means_auto(sys.argv[1:]), prog_name="aydiv")
    except Exception as err:  # raised outside a command body (start-up, a callback)
        from aydiv_cli.cli.common import DEBUG_ENV, report_error, unexpected

        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        report_error(unexpected(err))
        raise SystemExit(1) from None
