"""``uvc console MISSION.toml [--dry-run] [--speed N]``: run a mission from the operator console.

The mission loop runs in its own thread (built by :mod:`mission.runner`); the console
(:mod:`mission.console`) shows map, lamp, interlocks, stops, tree and events, and sends
the operator's commands: ``a`` arm (after confirming that the room is clear and the door
is shut), ``p`` pause, ``r`` resume, ``x`` abort, ``s`` skip the current stop, ``q`` quit
(refused while the lamp is on). Whatever ends the console (quit, an exception, the
terminal closing, SIGTERM), the mission is shut down: lamp off, motors stopped.

``--dry-run`` runs on the sim drivers and the sim clock, in real time; ``--speed N`` runs
that clock N times faster so a person can watch an accelerated mission, and ``--scenario``
scripts events (dry runs only). ``--resume``, ``--ack-unclean`` and ``-o`` are as for
``uvc run``. The exit code is the mission's outcome's (as for ``uvc run``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mission.errors import CliError, RunRefused
from mission.exitcodes import ExitCode
from mission.snapshot import MissionController

log = logging.getLogger(__name__)


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def build_controller(mission: Path, *, dry_run: bool, speed: float | None, resume: bool = False,
                     ack_unclean: bool = False, run_dir: Path | None = None,
                     scenario: Path | None = None) -> MissionController:
    """The mission loop the console drives: :class:`mission.runner.ThreadedMission`, prepared
    (lock, time window, previous run, plan, drivers, tree) but not started. The runner is
    imported here, so this module and the console import without it."""
    try:
        runner = importlib.import_module("mission.runner")
    except ImportError as err:
        if err.name not in ("mission.runner", None):
            raise
        raise CliError("uvc console: the mission runner (mission.runner) is not available in this build",
                       ExitCode.INTERNAL) from err
    from mission.config import load_config

    cfg = load_config(mission)
    options = runner.RunOptions(dry_run=dry_run, speed=speed, resume=resume, ack_unclean=ack_unclean,
                                run_dir=run_dir, scenario=scenario)
    try:
        return runner.ThreadedMission(runner.Mission(cfg, options))  # type: ignore[no-any-return]
    except RunRefused as err:
        raise CliError(f"refused: {err}", err.code) from err


@contextlib.contextmanager
def logging_off_the_terminal(run_dir: str) -> Iterator[None]:
    """While the console owns the terminal, log records go to ``RUN_DIR/console.log``
    (when the run directory exists) instead of stderr, where they would tear the screen."""
    root = logging.getLogger()
    moved = [h for h in root.handlers if isinstance(h, logging.StreamHandler)
             and not isinstance(h, logging.FileHandler)]
    for h in moved:
        root.removeHandler(h)
    file_handler: logging.Handler | None = None
    folder = Path(run_dir) if run_dir else None
    if folder is not None and folder.is_dir():
        file_handler = logging.FileHandler(folder / "console.log", encoding="utf-8")
        file_handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root.addHandler(file_handler)
    try:
        yield
    finally:
        if file_handler is not None:
            root.removeHandler(file_handler)
            file_handler.close()
        for h in moved:
            root.addHandler(h)


def run_console(args: argparse.Namespace) -> int:
    if (args.speed is not None or args.scenario is not None) and not args.dry_run:
        raise CliError("--speed and --scenario need --dry-run (a real robot runs in real time)", ExitCode.USAGE)
    terminal = sys.__stderr__  # where Textual draws
    if not (sys.stdin.isatty() and terminal is not None and terminal.isatty()):
        raise CliError("uvc console needs a terminal; for cron use: uvc run MISSION.toml --headless",
                       ExitCode.USAGE)
    # A person watches a console dry run: real time unless --speed says otherwise (a dry
    # run of ``uvc run`` goes as fast as it can instead).
    speed = args.speed if args.speed is not None else (1.0 if args.dry_run else None)
    print(f"uvc console: preparing {args.mission} (lock, previous run, plan, drivers)…", file=sys.stderr)
    controller = build_controller(Path(args.mission), dry_run=args.dry_run, speed=speed, resume=args.resume,
                                  ack_unclean=args.ack_unclean, run_dir=args.run_dir, scenario=args.scenario)
    from mission.console import create_app  # Textual is only imported for the console

    app = create_app(controller)
    try:
        with logging_off_the_terminal(controller.static.run_dir):
            app.run()
    finally:
        controller.shutdown()  # idempotent; the app already did, unless it never started
    snap = controller.latest()
    if snap is not None:
        print(f"uvc console: {controller.static.name}: {snap.outcome or 'stopped'} at t={snap.t_s:.0f} s, "
              f"lamp {snap.lamp_state}", file=sys.stderr)
    ended_by = app.ended_by_signal
    if ended_by is not None:  # SIGHUP (the terminal closed) or SIGTERM: the README's 130
        print(f"uvc: interrupted by {ended_by}", file=sys.stderr)
        return int(ExitCode.INTERRUPTED)
    from mission.runner import exit_code_for

    return int(exit_code_for(snap.outcome if snap is not None else None))


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "console",
        help="run a mission from the operator console (Textual)",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("mission", metavar="MISSION.toml", help="the mission config")
    parser.add_argument("--dry-run", action="store_true", help="sim drivers and the sim clock")
    parser.add_argument("--speed", type=_speed, default=None, metavar="N",
                        help="with --dry-run: run the sim clock N times faster than real time")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="with --dry-run: a scenario TOML scripting events (door opens, ...)")
    parser.add_argument("--resume", action="store_true", help="continue the interrupted run in the run directory")
    parser.add_argument("--ack-unclean", action="store_true",
                        help="start afresh although the previous run ended uncleanly (its files are archived)")
    parser.add_argument("-o", "--run-dir", type=Path, default=None,
                        help="run directory (default: the config's mission.run_dir)")
    parser.set_defaults(func=run_console)
