"""The ``uvc`` command.

Each subcommand lives in its own module ``mission/cmd_*.py`` exposing
``register(subparsers)``; :func:`main` turns every error of the layers below into one
line on stderr and an exit code from :mod:`mission.exitcodes`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

from drivers.errors import DriverConfigError, DriverError
from mission.errors import CliError
from mission.exitcodes import ExitCode
from planning import interrupt
from planning.errors import InputError, PlanningError

log = logging.getLogger("uvc")

#: Modules that add subcommands, in the order ``uvc --help`` lists them.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "mission.cmd_map",
    "mission.cmd_plan",
    "mission.cmd_run",
    "mission.cmd_console",
    "mission.cmd_tree",
    "mission.cmd_drivers",
    "mission.cmd_schedule",
    "mission.cmd_site",
    "mission.cmd_serve",
)


#: The module of each subcommand. ``uvc COMMAND ...`` imports only that one: all of them
#: import planning's modules, over a second (two under load) that ``uvc console`` would
#: otherwise spend before its first screen.
SUBCOMMAND_OF: dict[str, str] = {
    "map": "mission.cmd_map",
    "plan": "mission.cmd_plan",
    "run": "mission.cmd_run",
    "console": "mission.cmd_console",
    "tree": "mission.cmd_tree",
    "drivers": "mission.cmd_drivers",
    "schedule": "mission.cmd_schedule",
    "site": "mission.cmd_site",
    "serve": "mission.cmd_serve",
}


def _modules_for(argv: Sequence[str]) -> tuple[str, ...]:
    """The subcommand modules to import for ``argv``: the named command's alone when it
    is one of :data:`SUBCOMMAND_MODULES`, else all (``uvc --help``, a typo)."""
    command = next((a for a in argv if not a.startswith("-")), None)  # uvc's own options take no value
    module = SUBCOMMAND_OF.get(command) if command is not None else None
    return (module,) if module in SUBCOMMAND_MODULES else SUBCOMMAND_MODULES


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``uvc`` parser; given the command line, with only the subcommand it names."""
    parser = argparse.ArgumentParser(
        prog="uvc", description="Plan and run UVC-disinfection missions."
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES if argv is None else _modules_for(argv):
        importlib.import_module(name).register(sub)
    return parser


def _setup_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _raise_interrupted(signum: int, frame: FrameType | None) -> None:
    """SIGINT / SIGTERM outside the mission loop (loading, planning, writing files): stop
    every solve in progress and unwind the main thread (the mission loop installs its
    own handlers, which put the robot in its safe state and end the loop instead)."""
    interrupt.request_stop(signum)
    raise interrupt.Interrupted(signum)


def _install_interrupt_handlers() -> list[tuple[int, Any]]:
    if threading.current_thread() is not threading.main_thread():
        return []
    return [(sig, signal.signal(sig, _raise_interrupted)) for sig in (signal.SIGINT, signal.SIGTERM)]


def main(argv: Sequence[str] | None = None) -> int:
    # The handlers first: a SIGTERM while the subcommand's modules load (the planner,
    # a second or two under load) ends with 130 and its line too, not the shell's 143.
    previous = _install_interrupt_handlers()
    try:
        try:
            parser = build_parser(sys.argv[1:] if argv is None else argv)
            args = parser.parse_args(argv)
            _setup_logging(args.verbose)
        except KeyboardInterrupt as err:
            code = _interrupted(err)
        else:
            code = _dispatch(args)
    finally:
        for sig, handler in previous:
            signal.signal(sig, handler)
        interrupt.clear()
    if argv is None and code == ExitCode.INTERRUPTED:
        _exit_now(code)
    return code


def _exit_now(code: int) -> None:
    """Leave at once after an interrupt (run as a program, not called in-process): the
    lamp is off, the journal closed and the locks released by now; what is left is the
    interpreter's teardown of a planning heap (0.4-1.5 s seen under load) and the join of
    worker threads still computing (a compensation solve), which a stop must not wait for."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    logging.shutdown()
    os._exit(int(code))


def _interrupted(err: KeyboardInterrupt) -> int:
    signum = err.signum if isinstance(err, interrupt.Interrupted) else signal.SIGINT
    print(f"uvc: interrupted by {interrupt.signal_name(signum)}", file=sys.stderr)
    return ExitCode.INTERRUPTED


def _dispatch(args: argparse.Namespace) -> int:
    try:
        code = args.func(args)
    except KeyboardInterrupt as err:
        return _interrupted(err)
    except CliError as err:
        print(f"uvc: error: {err}", file=sys.stderr)
        return err.code
    except (InputError, DriverConfigError) as err:
        print(f"uvc: error: {err}", file=sys.stderr)
        return ExitCode.INPUT
    except PlanningError as err:
        print(f"uvc: error: {err}", file=sys.stderr)
        return ExitCode.PLANNING
    except DriverError as err:
        print(f"uvc: error: {err}", file=sys.stderr)
        return ExitCode.DRIVER
    except Exception as err:  # a bug: one line for the user, the traceback in the log
        log.debug("unexpected error", exc_info=True)
        print(
            f"uvc: internal error: {type(err).__name__}: {' '.join(str(err).split())}"
            " (run with -vv for the traceback)",
            file=sys.stderr,
        )
        return ExitCode.INTERNAL
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
