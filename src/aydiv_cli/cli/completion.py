"""Shell completion: `aydiv --show-completion SHELL` and `aydiv --install-completion SHELL`.

typer's own pair of flags only auto-detects the shell (and silently ignores a shell name
after it), so the app declares these two options itself, each taking bash, zsh, fish,
powershell, pwsh or auto (the shell this process runs under; also what a bare
`aydiv --install-completion` means), and uses typer's completion scripts and installers.
Completion requests (`_AYDIV_COMPLETE=complete_bash ...`) are answered by typer's command
classes as usual once its completion classes are registered.
"""

from __future__ import annotations

import typer

SHELLS = ("bash", "zsh", "fish", "powershell", "pwsh")
PROG = "aydiv"
COMPLETE_VAR = "_AYDIV_COMPLETE"


def bare_means_auto(argv: list[str]) -> list[str]:
    """`aydiv --install-completion` (typer's familiar spelling, no shell) means `... auto`."""
    if argv and argv[-1] in ("--install-completion", "--show-completion"):
        return [*argv, "auto"]
    return argv


def register() -> None:
    """Register typer's completion classes (what answers `_AYDIV_COMPLETE` requests)."""
    from typer._completion_classes import completion_init

    completion_init()


def _shell(value: str, option: str) -> str:
    if value == "auto":
        from typer._completion_shared import _get_shell_name

        detected = _get_shell_name()
        if detected not in SHELLS:
            raise typer.BadParameter(
                "could not detect the shell; name it: " + ", ".join(SHELLS), param_hint=option
            )
        return detected
    if value not in SHELLS:
        raise typer.BadParameter(
            f"{value!r}: expected one of {', '.join(SHELLS)} or auto", param_hint=option
        )
    return value


def show(ctx: typer.Context, value: str | None) -> None:
    """Print the completion script of a shell and exit."""
    if value is None or ctx.resilient_parsing:
        return
    from typer._completion_shared import get_completion_script

    shell = _shell(value, "--show-completion")
    typer.echo(get_completion_script(prog_name=PROG, complete_var=COMPLETE_VAR, shell=shell))
    raise typer.Exit()


def install(ctx: typer.Context, value: str | None) -> None:
    """Install the completion script into the shell's start-up files and exit."""
    if value is None or ctx.resilient_parsing:
        return
    from typer._completion_shared import install as _install

    shell = _shell(value, "--install-completion")
    shell, path = _install(shell=shell, prog_name=PROG, complete_var=COMPLETE_VAR)
    typer.echo(f"{shell} completion installed in {path}; it takes effect in a new shell")
    raise typer.Exit()


def option(name: str, callback, what: str):
    """An eager root option `name SHELL` running `callback` (show or install)."""
    return typer.Option(
        None,
        name,
        metavar="SHELL",
        callback=callback,
        is_eager=True,
        expose_value=False,
        help=f"{what} (bash, zsh, fish, powershell, pwsh, auto)",
    )
