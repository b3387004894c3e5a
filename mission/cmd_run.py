"""``uvc run MISSION.toml [--dry-run] [--headless] [--resume] [-o RUNDIR]``."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from pathlib import Path

from mission.config import load_config
from mission.exitcodes import ExitCode
from mission.report import report_summary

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
    p.add_argument("--speed", type=float, help="dry run: sim seconds per wall second (default: as fast as possible)")
    p.add_argument("-o", "--run-dir", type=Path, help="run directory (default: the config's mission.run_dir)")
    p.add_argument("--log-file", type=Path, help="also log to this file (default: RUN_DIR/run.log)")
    p.set_defaults(func=run)


def _prompt_confirmations(mission: object, stop: threading.Event) -> None:
    """Interactive ``uvc run``: ask on the terminal when the mission waits for it."""
    from mission.runner import Mission

    assert isinstance(mission, Mission)
    while not stop.wait(0.2):
        ctx = mission.ctx
        if ctx is None or not ctx.operator.awaiting_confirmation:
            continue
        try:
            answer = input("Is the room clear and the door shut? Type 'yes' to arm the lamp: ")
        except EOFError:
            return
        if answer.strip().lower() == "yes":
            ctx.operator.send("arm")


def run(args: argparse.Namespace) -> int:
    from mission.runner import Mission, RunOptions, RunRefused

    cfg = load_config(args.mission)
    if args.speed is not None and not (args.speed > 0):
        from mission.cli import CliError

        raise CliError(f"--speed must be a positive number, got {args.speed}", ExitCode.USAGE)
    if (args.scenario is not None or args.speed is not None) and not args.dry_run:
        from mission.cli import CliError

        raise CliError("--scenario and --speed need --dry-run", ExitCode.USAGE)
    options = RunOptions(dry_run=args.dry_run, headless=args.headless, resume=args.resume,
                         ack_unclean=args.ack_unclean, run_dir=args.run_dir, speed=args.speed,
                         scenario=args.scenario)
    mission = Mission(cfg, options)
    run_dir = mission.run_dir
    if args.dry_run:  # the robot's driver tables, checked before the (long) planning
        from drivers.clock import SimClock
        from mission.runner import check_driver_tables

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
    try:
        try:
            mission.prepare()
        except RunRefused as err:
            print(f"uvc: refused: {err}", file=sys.stderr)
            return err.code
        if not args.headless and sys.stdin.isatty():
            threading.Thread(target=_prompt_confirmations, args=(mission, stop_prompt), daemon=True).start()
        result = mission.run()
    finally:
        stop_prompt.set()
        root.removeHandler(handler)
        handler.close()
    if result.report is not None:
        print(report_summary(result.report))
        print(f"report: {result.run_dir / 'report.json'}")
    else:
        print(f"outcome: {result.outcome} (no report; resume with --resume)")
    return result.code
