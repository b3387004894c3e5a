"""``uvc console MISSION.toml [--dry-run] [--speed N]``: run a mission from the operator console.

The mission loop runs in its own thread (built by :mod:`mission.runner`); the console
(:mod:`mission.console`) shows map, lamp, interlocks, stops, tree and events, and sends
the operator's commands: ``a`` arm (after confirming that the room is clear and the door
is shut), ``p`` pause, ``r`` resume, ``x`` abort, ``s`` skip the current stop, ``q`` quit
(refused while the lamp is on). Whatever ends the console (quit, an exception, the
terminal closing, SIGTERM), the mission is shut down: lamp off, motors stopped.

The console is on the screen at once: the preparation (lock, plan, previous run, drivers:
a plan can take a minute) runs on a worker thread while the console shows its steps and
the planner's stage with a progress bar; the panes take over when it is done. A failed
preparation ends the console with the one line and exit code ``uvc run`` gives (busy 75,
refused 12, bad input 3, planning 4, driver 5); ``q`` or a signal meanwhile stops it (the
planning cancelled, the locks released, nothing started) and exits 130, as an interrupted
run does.

``--dry-run`` runs on the sim drivers and the sim clock, in real time; ``--speed N`` runs
that clock N times faster so a person can watch an accelerated mission, and ``--scenario``
scripts events (dry runs only). ``--resume``, ``--ack-unclean`` and ``-o`` are as for
``uvc run``. The exit code is the mission's outcome's (as for ``uvc run``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import logging
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mission.errors import CliError, RunRefused
from mission.exitcodes import ExitCode
from mission.snapshot import MissionController

if TYPE_CHECKING:
    from mission.config import MissionConfig

log = logging.getLogger(__name__)

#: Once the console ended during the preparation, how long it waits for the preparation
#: to stop (its locks released) before it exits anyway (the README: 130 within 2 s; the
#: locks are ``flock`` s, which the exit releases whatever the thread was doing).
STOP_WAIT_S = 1.5
NO_RUNNER = "uvc console: the mission runner (mission.runner) is not available in this build"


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
                     scenario: Path | None = None, cfg: MissionConfig | None = None,
                     on_stage: Callable[[str], None] | None = None,
                     plan_progress: Callable[[str, float], None] | None = None) -> MissionController:
    """The mission loop the console drives: :class:`mission.threaded.ThreadedMission`, prepared
    (lock, time window, previous run, plan, drivers, tree) but not started. The runner is
    imported here, so this module and the console import without it. ``cfg`` is the
    mission's config when already loaded; ``on_stage`` and ``plan_progress`` are told the
    steps and the planner's stages (:meth:`mission.runner.Mission.prepare`)."""
    try:
        runner = importlib.import_module("mission.runner")
        threaded = importlib.import_module("mission.threaded")
    except ImportError as err:
        if err.name not in ("mission.runner", "mission.threaded", None):
            raise
        raise CliError(NO_RUNNER, ExitCode.INTERNAL) from err
    if cfg is None:
        from mission.config import load_config

        cfg = load_config(mission)
    options = runner.RunOptions(dry_run=dry_run, speed=speed, resume=resume, ack_unclean=ack_unclean,
                                run_dir=run_dir, scenario=scenario)
    try:
        prepared = runner.Mission(cfg, options)
        prepared.prepare(on_stage=on_stage, plan_progress=plan_progress)
        return threaded.ThreadedMission(prepared)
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


def run_remote_console(args: argparse.Namespace) -> int:
    """``uvc console --remote URL --robot NAME --credentials FILE``: the console over the
    API (:class:`mission.remote.RemoteController`). Quitting it leaves the mission running
    on the server; its exit code is the mission's outcome's once it ended, else 0."""
    local = [flag for flag, on in (("MISSION.toml", args.mission), ("--dry-run", args.dry_run),
                                   ("--speed", args.speed is not None), ("--scenario", args.scenario is not None),
                                   ("--resume", args.resume), ("--ack-unclean", args.ack_unclean),
                                   ("-o", args.run_dir is not None)) if on]
    if local:
        raise CliError(f"--remote takes no {', '.join(local)}: the server runs the mission", ExitCode.USAGE)
    if args.robot is None or args.credentials is None:
        raise CliError("--remote needs --robot NAME and --credentials FILE", ExitCode.USAGE)
    terminal = sys.__stderr__
    if not (sys.stdin.isatty() and terminal is not None and terminal.isatty()):
        raise CliError("uvc console needs a terminal", ExitCode.USAGE)
    from mission.auth import load_credentials
    from mission.remote import RemoteController, RemoteError

    credentials = load_credentials(args.credentials)
    try:
        controller = RemoteController(args.remote, args.robot, credentials)
    except RemoteError as err:
        raise CliError(str(err), ExitCode.DRIVER) from err
    from mission.console import create_app

    app = create_app(controller)
    try:
        with logging_off_the_terminal(""):
            app.run()
    finally:
        controller.shutdown()
    snap = controller.latest()
    if snap is not None:
        print(f"uvc console: {controller.static.name} on {args.robot}: {snap.outcome or 'still running on the server'}"
              f" at t={snap.t_s:.0f} s, lamp {snap.lamp_state}", file=sys.stderr)
    if snap is None or snap.outcome is None:
        return 0
    from mission.runner import exit_code_for

    return int(exit_code_for(snap.outcome))


def run_console(args: argparse.Namespace) -> int:
    if args.remote is not None:
        return run_remote_console(args)
    if args.mission is None:
        raise CliError("uvc console needs MISSION.toml (or --remote URL)", ExitCode.USAGE)
    if args.robot is not None or args.credentials is not None:
        raise CliError("--robot and --credentials go with --remote", ExitCode.USAGE)
    if (args.speed is not None or args.scenario is not None) and not args.dry_run:
        raise CliError("--speed and --scenario need --dry-run (a real robot runs in real time)", ExitCode.USAGE)
    terminal = sys.__stderr__  # where Textual draws
    if not (sys.stdin.isatty() and terminal is not None and terminal.isatty()):
        raise CliError("uvc console needs a terminal; for cron use: uvc run MISSION.toml --headless",
                       ExitCode.USAGE)
    # A person watches a console dry run: real time unless --speed says otherwise (a dry
    # run of ``uvc run`` goes as fast as it can instead).
    speed = args.speed if args.speed is not None else (1.0 if args.dry_run else None)
    if importlib.util.find_spec("mission.runner") is None:  # found, not imported: that takes a second
        raise CliError(NO_RUNNER, ExitCode.INTERNAL)
    mission = Path(args.mission)
    from mission.config import load_config

    cfg = load_config(mission)  # a bad config is one line before the console takes the screen
    run_dir = Path(args.run_dir) if args.run_dir is not None else cfg.run_dir
    print(f"uvc console: preparing {args.mission} (lock, plan, previous run, drivers)…", file=sys.stderr)
    from mission.console import create_app  # Textual is only imported for the console
    from mission.preparation import Preparation

    def prepare(prep: Preparation) -> MissionController:
        return build_controller(mission, dry_run=args.dry_run, speed=speed, resume=args.resume,
                                ack_unclean=args.ack_unclean, run_dir=args.run_dir, scenario=args.scenario,
                                cfg=cfg, on_stage=prep.stage, plan_progress=prep.progress)

    preparation = Preparation(prepare, name=cfg.name, dry_run=args.dry_run)
    app = create_app(preparation=preparation)
    # The app's loop handles SIGHUP / SIGTERM / SIGINT while it runs and leaves them at
    # their defaults when it closes; the command line's handlers are back for what follows.
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        _make_run_dir(run_dir)
        with logging_off_the_terminal(str(run_dir)):
            app.run()
    finally:
        for sig, handler in handlers.items():
            if handler is not None:
                signal.signal(sig, handler)
        app.shutdown_controller()  # idempotent; the app already did, unless it never started
        if preparation.started and not preparation.wait(STOP_WAIT_S):
            log.warning("uvc console: the preparation did not stop within %.1f s; leaving it", STOP_WAIT_S)
        if app.controller is not None:
            app.controller.shutdown()  # idempotent
    if app.preparation_error is not None:  # one line and its exit code, as before the console
        raise app.preparation_error
    ended_by = app.ended_by_signal
    controller = app.controller
    if controller is None:  # ended while preparing: nothing was started, the lamp never on
        if ended_by is not None:
            print(f"uvc: interrupted by {ended_by}", file=sys.stderr)
        else:
            print(f"uvc console: {cfg.name}: quit while preparing; nothing started, lamp off", file=sys.stderr)
        return int(ExitCode.INTERRUPTED)
    snap = controller.latest()
    if snap is not None:
        print(f"uvc console: {controller.static.name}: {snap.outcome or 'stopped'} at t={snap.t_s:.0f} s, "
              f"lamp {snap.lamp_state}", file=sys.stderr)
    if ended_by is not None:  # SIGHUP (the terminal closed) or SIGTERM: the README's 130
        print(f"uvc: interrupted by {ended_by}", file=sys.stderr)
        return int(ExitCode.INTERRUPTED)
    from mission.runner import exit_code_for

    return int(exit_code_for(snap.outcome if snap is not None else None))


def _make_run_dir(run_dir: Path) -> None:
    """The run directory made (as the lock makes it first thing) so that the log of the
    preparation goes to its ``console.log``; one that cannot be made is the lock's to report."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        log.debug("cannot make %s yet: %s", run_dir, err)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "console",
        help="run a mission from the operator console (Textual)",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("mission", metavar="MISSION.toml", nargs="?", help="the mission config (not with --remote)")
    parser.add_argument("--remote", metavar="URL",
                        help="the console of a robot served by `uvc serve` at URL (with --robot and --credentials)")
    parser.add_argument("--robot", help="with --remote: the robot's name in the site file")
    parser.add_argument("--credentials", type=Path,
                        help="with --remote: a credentials file as uvc serve's (token, or user and password)")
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
