"""No cyclic garbage collection while a command starts up.

Importing torch, spconv and the rest of a training run builds ~200 k long-lived objects,
and CPython's cyclic collector traverses all of them on each full collection it triggers
on the way: four full passes, ~0.25 CPU s of `aydiv train`'s ~2 s before its first step,
for garbage that is not there (imports create live objects). So `aydiv`'s entry point
pauses the collector (`pause`), and a command resumes it once its set-up is done
(`resume`): `aydiv train` right before its first step (or the `--max-minutes` probe's),
every other command as its body starts (`cli.common.command`). Resuming first freezes
what exists (`gc.freeze`: modules, classes, the model), so that later full collections
skip it, and forked DataLoader workers share those pages instead of copying them when the
collector would touch them.

Only the command line pauses: importing aydiv as a library changes nothing.
"""

from __future__ import annotations

import gc

_paused = False


def pause() -> None:
    """Stop the cyclic collector until `resume` (a no-op if it is already off)."""
    global _paused
    if gc.isenabled():
        gc.disable()
        _paused = True


def resume() -> None:
    """Freeze the objects that exist and start the collector again, if `pause` stopped it."""
    global _paused
    if _paused:
        _paused = False
        gc.freeze()
        gc.enable()


def paused() -> bool:
    return _paused
