"""Rules every aydiv command's options follow, applied by the command classes of the app.

- Help shows what a value is, never a Python type name: an option without an explicit
  metavar gets one from its type (PATH, N, X, TEXT), a flag gets none, a positional
  argument only its name (typer would print `<bool>`, `<str>`, `<list[str]>`, `<int range>`).
- An option that takes one value may be given once: `--preset a --preset b` is a usage error
  (exit 2) instead of silently keeping the last. Options marked repeatable (list-typed,
  click `multiple`) take every repeat.
"""

from __future__ import annotations

from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

try:
    from typer._click.exceptions import UsageError as _ClickUsageError
except ImportError:  # typer releases built on click itself
    from click.exceptions import UsageError as _ClickUsageError


def metavar_of(param) -> str:
    """The help metavar of an option that names none: by its type, none for a flag."""
    if isinstance(param, TyperOption) and (param.is_flag or param.count):
        return ""
    desc = getattr(param, "type_descriptor", None)
    if desc is None:
        return "VALUE"
    if desc.is_path:
        return "PATH"
    annotation = desc.annotation
    if desc.is_list:
        args = getattr(annotation, "__args__", ())
        annotation = args[0] if args else str
    return {int: "N", float: "X"}.get(annotation, "TEXT")


class _Argument(TyperArgument):
    """A positional argument whose help shows its name (PRESET), not also a type (<str>)."""

    def display_type_rich(self, ctx) -> str | None:
        return None


def _fill_metavars(params) -> None:
    for param in params:
        if isinstance(param, TyperOption) and param.metavar is None:
            param.metavar = metavar_of(param)
        elif type(param) is TyperArgument:
            param.__class__ = _Argument  # only the help rendering differs


def _reject_repeats(command, ctx, args: list[str]) -> None:
    """A usage error naming the first one-value option given more than once."""
    try:
        _, _, order = command.make_parser(ctx).parse_args(args=list(args))
    except Exception:  # malformed input: the real parse below reports it
        return
    seen: dict[str, int] = {}
    for param in order:
        if not isinstance(param, TyperOption) or param.multiple or param.count or param.is_flag:
            continue  # repeatable, or a flag (twice means the same as once)
        seen[param.name] = seen.get(param.name, 0) + 1
        if seen[param.name] == 2:
            name = max(param.opts, key=len)
            raise _ClickUsageError(
                f"{name} was given more than once; it takes one value (only options "
                "documented as repeatable take repeats)",
                ctx,
            )


class _Rules:
    """The help metavars and the repeat check, mixed into typer's command classes."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        _fill_metavars(params)
        return params

    def parse_args(self, ctx, args):
        _reject_repeats(self, ctx, args)
        return super().parse_args(ctx, args)


class AydivCommand(_Rules, TyperCommand):
    """A subcommand with aydiv's option rules (module docstring)."""


class AydivGroup(_Rules, TyperGroup):
    """A command group (the app, `aydiv depth`) with aydiv's option rules."""


def apply(app) -> None:
    """Give every command and group of a typer app (recursively) the aydiv classes."""
    for info in app.registered_commands:
        if info.cls in (None, TyperCommand):
            info.cls = AydivCommand
    for group in app.registered_groups:
        group.cls = AydivGroup
        group.typer_instance.info.cls = AydivGroup
        apply(group.typer_instance)
