"""``uvc run MISSION.toml [--dry-run] [--headless] [--resume] [--scenario F [--strict]] [-o RUNDIR]``.

A run that is not ``--headless`` needs a person at the terminal to confirm the room is
clear before each arming: without a terminal on stdin (cron, ``</dev/null``) that
confirmation cannot come, so the run is refused at once (exit 12) with the command that
runs it headless under the unattended policy; it never waits in silence. If stdin closes
while the run waits for an answer, the run stops (lamp off, resumable) and is refused the
same way.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

from mission.config import load_config
from mission.errors import CliError, RunRefused
from mission.exitcodes import ExitCode
from mission.report import report_summary
from trees.progress import Outcome

if TYPE_CHECKING:  # the runner is imported when a run starts (see run)
    from mission.runner import Mission

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a mission (dry run: sim drivers and clock)")
    p.add_argument("mission", type=Path, help="mission TOML")
    p.add_argument("--dry-run", action="store_true", help="simulated drivers and clock, as fast as possible")
    p.add_argument("--headless", action="store_true",
                   help="no operator: confirmation by the config's unattended policy (cron)")
    p.add_argument("--resume", action="store_true", help="continue the interrupted run in the run directory")
    p.add_argument("--ack-unclean", action="store_true",
                   help="start afresh although the previous run ended uncleanly (its files are archived)")
    p.add_argument("--scenario", type=Path, help="dry run: a scenario TOML scripting events")
    p.add_argument("--strict", action="store_true",
                   help="with --scenario: exit 13 when a scripted event never took effect (tests, CI)")
    p.add_argument("--speed", type=float, help="dry run: sim seconds per wall second (default: as fast as possible)")
    p.add_argument("-o", "--run-dir", type=Path, help="run directory (default: the config's mission.run_dir)")
    p.add_argument("--log-file", type=Path, help="also log to this file (default: RUN_DIR/run.log)")
    p.set_defaults(func=run)


def _prompt_confirmations(mission: Mission, stop: threading.Event, lost: threading.Event) -> None:
    """Interactive ``uvc run``: ask on the terminal when the mission waits for it. When
    stdin ends, nobody can answer any more: ``lost`` is set and the mission stopped."""
    while not stop.wait(0.2):
        ctx = mission.ctx
        if ctx is None or not ctx.operator.awaiting_confirmation:
            continue
        try:
            answer = input("Is the room clear and the door shut? Type 'yes' to arm the lamp: ")
        except (EOFError, OSError):
            log.warning("stdin closed: nobody can confirm the room is clear; stopping the run (lamp off)")
            lost.set()
            mission.request_stop()
            return
        if answer.strip().lower() == "yes":
            ctx.operator.send("arm")


def _headless_remedy(args: argparse.Namespace, mission_file: Path, *, resume: bool = False) -> str:
    """The headless command for this run (the remedy when nobody can confirm)."""
    parts = ["uvc", "run", str(mission_file), *(["--dry-run"] if args.dry_run else []), "--headless"]
    if args.run_dir is not None:
        parts += ["-o", str(args.run_dir)]
    if args.resume or resume:
        parts.append("--resume")
    how = "safety.unattended = true" + (' and safety.unattended_resume = "resume"' if args.resume or resume else "")
    return f"`{shlex.join(parts)}` (needs {how} in {mission_file}), or run it from a terminal or `uvc console`"


def run(args: argparse.Namespace) -> int:
    from mission.runner import Mission, RunOptions

    cfg = load_config(args.mission)
    if args.speed is not None and not (args.speed > 0):
        raise CliError(f"--speed must be a positive number, got {args.speed}", ExitCode.USAGE)
    if (args.scenario is not None or args.speed is not None) and not args.dry_run:
        raise CliError("--scenario and --speed need --dry-run", ExitCode.USAGE)
    if args.strict and args.scenario is None:
        raise CliError("--strict needs --scenario (it checks that every scripted event took effect)", ExitCode.USAGE)
    if not args.headless and not _stdin_is_terminal():
        # nobody can answer the confirmation: refuse now, before anything is journalled
        print("uvc: refused: no terminal on stdin to confirm the room is clear, and the run is not --headless;"
              f" run it headless under the unattended policy: {_headless_remedy(args, args.mission)}",
              file=sys.stderr)
        return ExitCode.REFUSED
    options = RunOptions(dry_run=args.dry_run, headless=args.headless, resume=args.resume,
                         ack_unclean=args.ack_unclean, run_dir=args.run_dir, speed=args.speed,
                         scenario=args.scenario)
    mission = Mission(cfg, options)
    run_dir = mission.run_dir
    if args.dry_run:  # the robot's driver tables, checked before the (long) planning
        from drivers.clock import SimClock
        from mission.hardware import check_driver_tables

        check_driver_tables(cfg, SimClock(), run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(args.log_file or run_dir / "run.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    handler.setLevel(logging.INFO)
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level > logging.INFO:
        root.setLevel(logging.INFO)
        for h in root.handlers:
            if h is not handler and isinstance(h, logging.StreamHandler) and h.level == logging.NOTSET:
                h.setLevel(logging.WARNING)
    stop_prompt = threading.Event()
    stdin_lost = threading.Event()
    try:
        try:
            mission.prepare()
        except RunRefused as err:
            print(f"uvc: refused: {err}", file=sys.stderr)
            return err.code
        if not args.headless:
            threading.Thread(target=_prompt_confirmations, args=(mission, stop_prompt, stdin_lost),
                             daemon=True).start()
        result = mission.run()
    finally:
        stop_prompt.set()
        root.removeHandler(handler)
        handler.close()
    if stdin_lost.is_set() and result.report is None:
        print("uvc: refused: stdin closed while the run waited for the operator's confirmation (lamp off);"
              f" resume it headless with {_headless_remedy(args, args.mission, resume=True)}",
              file=sys.stderr)
        return ExitCode.REFUSED
    if result.report is not None:
        print(report_summary(result.report))
        print(f"report: {result.run_dir / 'report.json'}")
    elif result.kind is Outcome.INTERRUPTED:
        print(f"outcome: {result.outcome} (no report; resume with `{mission.command('--resume')}`)")
    else:  # the mission ended but its report was not written: a bug, said as one
        print(f"uvc: error: the mission ended ({result.outcome}) but its report could not be written;"
              f" see {args.log_file or run_dir / 'run.log'}", file=sys.stderr)
        return ExitCode.INTERNAL
    unfired = ((result.report or {}).get("scenario") or {}).get("unfired") or []
    if args.strict and unfired and result.code in (ExitCode.OK, ExitCode.PARTIAL):
        print(f"uvc: --strict: {len(unfired)} scenario event(s) never took effect"
              f" (first: {unfired[0]['event']}: {unfired[0]['why']})", file=sys.stderr)
        return ExitCode.SCENARIO
    return result.code


def _stdin_is_terminal() -> bool:
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):  # closed or replaced stdin
        return False
