"""The mission layer's exceptions that several of its modules raise or catch.

Each renders as one line (blanks and line breaks collapsed). :mod:`mission.cli` turns
:class:`CliError` into ``uvc: error: ...`` and its exit code, :class:`ConfigError` (an
:class:`~planning.errors.InputError`) into exit code 3; ``uvc run`` and ``uvc console``
turn :class:`RunRefused` into ``uvc: refused: ...`` and its exit code. Errors that only
one module raises and catches stay in it (:class:`mission.journal.JournalError`,
:class:`mission.runlock.RunLockError` and :class:`~mission.runlock.RunBusy`, which
carry the lock's details).

This module imports nothing heavy (no planner, no drivers), so every command can raise
these errors without loading the planner.
"""

from __future__ import annotations

from mission.exitcodes import ExitCode
from planning.errors import InputError


class CliError(Exception):
    """An error the command line reports as one line with a given exit code."""

    def __init__(self, message: str, code: ExitCode) -> None:
        super().__init__(" ".join(message.split()))
        self.code = code


class ConfigError(InputError):
    """A mission TOML is missing, unreadable, or has a bad key or value."""


class RunRefused(Exception):
    """The mission must not start now (busy, outside its window, unclean previous run)."""

    def __init__(self, message: str, code: ExitCode) -> None:
        super().__init__(" ".join(message.split()))
        self.code = code
