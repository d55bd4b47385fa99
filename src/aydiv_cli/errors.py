"""Errors a user can cause, each with its exit code (docs/ARCHITECTURE.md, Command line).

The CLI prints `aydiv: error: <message>` for these and exits with `exit_code`; any other
exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class AydivError(Exception):
    """Base class: the message is shown as-is, one line per problem."""

    exit_code = 1


class DataError(AydivError):
    """The work failed: bad or missing data, I/O trouble (exit 1)."""

    exit_code = 1


class UsageError(AydivError):
    """Bad command-line usage, an invalid preset or override, an unknown stage (exit 2)."""

    exit_code = 2


class BelowThreshold(AydivError):
    """A metric fell below a `--fail-under` bound (exit 3)."""

    exit_code = 3
