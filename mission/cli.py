"""The ``uvc`` command.

Each subcommand lives in its own module ``mission/cmd_*.py`` exposing
``register(subparsers)``; :func:`main` turns every error of the layers below into one
line on stderr and an exit code from :mod:`mission.exitcodes`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from drivers.errors import DriverConfigError, DriverError
from mission.exitcodes import ExitCode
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
)


class CliError(Exception):
    """An error the command line reports as one line with a given exit code."""

    def __init__(self, message: str, code: ExitCode) -> None:
        super().__init__(" ".join(message.split()))
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uvc", description="Plan and run UVC-disinfection missions."
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _setup_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose)
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        print("uvc: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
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
