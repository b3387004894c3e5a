"""``uvc schedule MISSION.toml --cron "0 2 * * *" [--install | --systemd DIR] [--uvc PATH] [--dry-run]``.

Validates the cron expression and the mission file, then prints a crontab entry (a
marker comment and the line) that runs ``UVC run /abs/MISSION.toml --headless`` at those
times, output appended to ``RUN_DIR/cron.log``:

    0 2 * * * mkdir -p RUN_DIR && /usr/bin/flock -n -E 75 RUN_DIR/.cron.lock \
        /abs/uvc run /abs/MISSION.toml --headless >> RUN_DIR/cron.log 2>&1

``flock -n`` on ``RUN_DIR/.cron.lock`` is a second guard against overlapping runs; the run
itself takes its :class:`~mission.runlock.RunLock` on ``RUN_DIR/.lock``. They must be two
files: ``flock(1)`` keeps its descriptor open in the child, and the run's own lock opens
the file again (a second open file description), which would conflict with ``flock(1)``'s
and make every run report itself busy. A start refused by either lock exits 75 (BUSY).
``--dry-run`` schedules a rehearsal: the line runs ``uvc run ... --headless --dry-run``
(the simulated robot and clock), the same lock, log and time window.
All paths are absolute, since cron runs with a minimal ``PATH`` and ``$HOME`` as working
folder. ``cron.log`` only grows: rotate it with logrotate if the mission runs for years.

``--install`` puts the entry into the user's crontab (``crontab -l`` / ``crontab -``).
The marker comment names the mission file; installing again for the same file replaces
the marker and the line after it, so re-running never duplicates. ``--systemd DIR``
writes ``uvc-mission-NAME.service`` (oneshot, the same command through the same lock)
and ``uvc-mission-NAME.timer`` instead (``OnCalendar=`` translated from the cron
expression; see :meth:`mission.cron.CronExpr.to_on_calendar` for what is refused).

The uvc executable is ``--uvc PATH``, else ``uvc`` found on ``PATH``, else this Python
interpreter running the ``mission`` package from its source folder.

Exit codes: 0 done; 3 bad cron expression, bad mission file, a cron expression that can
never fire or never inside the mission's ``[schedule]`` window, or one that has no clean
systemd translation; 5 ``crontab`` or ``flock`` missing or failing (a system tool the
schedule needs, reported like a driver that cannot be opened).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import mission
from mission.config import MissionConfig, load_config
from mission.cron import CronExpr, parse_cron
from mission.errors import CliError, ConfigError
from mission.exitcodes import ExitCode
from mission.window import TimeWindow

log = logging.getLogger(__name__)

CRON_LOCK = ".cron.lock"
CRON_LOG = "cron.log"
MARKER_PREFIX = "# uvc-schedule: "
CRONTAB_TIMEOUT_S = 30.0

@dataclass(frozen=True)
class Invocation:
    """How cron or systemd starts the run: argv and the folder to start it in."""

    argv: list[str]
    cwd: Path | None  #: needed when running the package from its source folder


def resolve_uvc(given: str | None) -> Invocation:
    if given is not None:
        path = Path(given).expanduser().absolute()
        if not path.is_file() or not os.access(path, os.X_OK):
            raise ConfigError("not an executable file", field="--uvc", value=given)
        return Invocation([str(path)], None)
    found = shutil.which("uvc")
    if found is not None:
        return Invocation([str(Path(found).absolute())], None)
    # Not installed as a script: this interpreter (not resolved: a venv's python is a
    # symlink whose target would lose the venv), started in the package's folder.
    root = Path(mission.__file__).resolve().parent.parent
    if importlib.util.find_spec("mission.__main__") is not None:
        return Invocation([sys.executable, "-m", "mission"], root)
    # not ``-m mission.cli``: that would load mission/cli.py twice (as __main__ and as
    # mission.cli, when anything imports it).
    code = "import sys; from mission.cli import main; sys.exit(main())"
    return Invocation([sys.executable, "-c", code], root)


def _tool(name: str) -> str:
    found = shutil.which(name)
    if found is None:
        raise CliError(f"{name} not found on PATH (needed by uvc schedule)", ExitCode.DRIVER)
    return str(Path(found).absolute())


def _no_newline(value: str, what: str) -> str:
    if "\n" in value or "\r" in value:
        raise ConfigError("contains a line break, which cron and systemd cannot run", field=what, value=value)
    return value


@dataclass(frozen=True)
class Schedule:
    """Everything ``uvc schedule`` needs to print or install."""

    cron: CronExpr
    config: MissionConfig
    mission_file: Path
    run_dir: Path
    invocation: Invocation
    flock: str
    #: a rehearsal: the line runs the mission on the simulated robot (``uvc run --dry-run``)
    dry_run: bool = False

    @property
    def run_argv(self) -> list[str]:
        return [*self.invocation.argv, "run", str(self.mission_file), "--headless",
                *(["--dry-run"] if self.dry_run else [])]

    @property
    def locked_argv(self) -> list[str]:
        """The run wrapped in ``flock -n``; a held lock exits 75 (BUSY), like RunBusy."""
        return [self.flock, "-n", "-E", str(int(ExitCode.BUSY)), str(self.run_dir / CRON_LOCK), *self.run_argv]

    @property
    def marker(self) -> str:
        return (
            f"{MARKER_PREFIX}{self.mission_file} (mission {self.config.name}; written by"
            " 'uvc schedule --install', installing again replaces the next line)"
        )

    def shell_command(self) -> str:
        """The command part of the crontab line, for ``/bin/sh`` (before ``%`` escaping)."""
        steps = [f"mkdir -p {shlex.quote(str(self.run_dir))}"]
        if self.invocation.cwd is not None:
            steps.append(f"cd {shlex.quote(str(self.invocation.cwd))}")
        steps.append(
            f"{shlex.join(self.locked_argv)} >> {shlex.quote(str(self.run_dir / CRON_LOG))} 2>&1"
        )
        return " && ".join(steps)

    def crontab_line(self) -> str:
        # cron turns an unescaped '%' into a newline (stdin): escape it.
        return f"{self.cron.text} {self.shell_command().replace('%', chr(92) + '%')}"

    def crontab_block(self) -> list[str]:
        return [self.marker, self.crontab_line()]


def build_schedule(mission_path: str | Path, cron_text: str, uvc: str | None, *, dry_run: bool = False) -> Schedule:
    cron = parse_cron(cron_text)
    config = load_config(mission_path)
    mission_file = _no_newline(str(Path(mission_path).absolute()), "MISSION")
    _no_newline(config.name, "mission.name")
    run_dir = Path(_no_newline(str(config.run_dir), "mission.run_dir"))
    invocation = resolve_uvc(uvc)
    for arg in invocation.argv:
        _no_newline(arg, "--uvc")
    _check_window(cron, config)
    return Schedule(cron, config, Path(mission_file), run_dir, invocation, _tool("flock"), dry_run=dry_run)


def _check_window(cron: CronExpr, config: MissionConfig) -> None:
    window = TimeWindow.from_config(config.schedule, file=config.path)
    if window.unlimited:
        return
    firing = cron.minutes_of_day()
    outside = [m for m in firing if not window.allows_minute(m)]
    if len(outside) == len(firing):
        raise ConfigError(
            f"never fires inside the mission's {window.describe()}, set by [schedule] in"
            f" {config.path}: every run would be refused",
            field="--cron", value=cron.text,
        )
    if outside:
        first = outside[0]
        print(
            f"uvc: warning: {len(outside)} of {len(firing)} daily firing times are outside the"
            f" mission's {window.describe()}, first {first // 60:02d}:{first % 60:02d}; those runs"
            " will be refused",
            file=sys.stderr,
        )


# ------------------------------------------------------------------ crontab
def replace_block(current: str, marker_key: str, block: Sequence[str]) -> tuple[str, bool]:
    """``current`` crontab text with every entry whose marker starts with ``marker_key``
    (the marker line and the line after it) removed and ``block`` appended. Returns the
    new text (ending in a newline, which cron requires) and whether an entry was replaced."""
    lines = current.splitlines()
    kept: list[str] = []
    replaced = False
    skip_next = False
    for line in lines:
        if skip_next:
            skip_next = False
            if line.strip() and not line.startswith(MARKER_PREFIX):
                continue
        if line.startswith(marker_key):
            replaced = True
            skip_next = True
            continue
        kept.append(line)
    while kept and not kept[-1].strip():
        kept.pop()
    return "\n".join([*kept, *block]) + "\n", replaced


def _crontab(crontab: str, args: list[str], stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(
            [crontab, *args], input=stdin, capture_output=True, text=True, timeout=CRONTAB_TIMEOUT_S, check=False
        )
    except subprocess.TimeoutExpired:
        raise CliError(
            f"crontab {' '.join(args)} did not finish in {CRONTAB_TIMEOUT_S:.0f} s", ExitCode.DRIVER
        ) from None
    except OSError as err:
        raise CliError(f"cannot run {crontab}: {err.strerror or err}", ExitCode.DRIVER) from err


def _first_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[0].strip() if lines else "no message"


def install_crontab(schedule: Schedule) -> bool:
    """Install ``schedule``'s entry into the user's crontab; ``True`` if it replaced one."""
    crontab = _tool("crontab")
    listed = _crontab(crontab, ["-l"])
    if listed.returncode == 0:
        current = listed.stdout
    elif "no crontab" in listed.stderr.lower():
        current = ""
    else:
        raise CliError(f"crontab -l failed (exit {listed.returncode}): {_first_line(listed.stderr)}", ExitCode.DRIVER)
    key = f"{MARKER_PREFIX}{schedule.mission_file} ("
    text, replaced = replace_block(current, key, schedule.crontab_block())
    written = _crontab(crontab, ["-"], text)
    if written.returncode != 0:
        raise CliError(f"crontab - failed (exit {written.returncode}): {_first_line(written.stderr)}", ExitCode.DRIVER)
    check = _crontab(crontab, ["-l"])
    if check.returncode != 0 or schedule.crontab_line() not in check.stdout.splitlines():
        raise CliError("crontab did not keep the new entry (crontab -l does not show it)", ExitCode.DRIVER)
    return replaced


# ------------------------------------------------------------------ systemd
_UNIT_SAFE = re.compile(r"[A-Za-z0-9_.\-]")


def unit_name(mission_name: str) -> str:
    """``uvc-mission-NAME`` with characters systemd does not allow escaped as ``\\xNN``."""
    escaped = "".join(
        c if _UNIT_SAFE.fullmatch(c) else "".join(f"\\x{b:02x}" for b in c.encode()) for c in mission_name
    )
    return f"uvc-mission-{escaped}"


def systemd_quote(arg: str) -> str:
    """One argument for ``ExecStart=``: ``%`` specifiers and ``$`` expansion escaped,
    quoted when it holds blanks, quotes or backslashes."""
    arg = arg.replace("%", "%%").replace("$", "$$")
    if arg and not re.search(r"[\s\"'\\;]", arg):
        return arg
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _exec_line(argv: Iterable[str]) -> str:
    return " ".join(systemd_quote(a) for a in argv)


def systemd_units(schedule: Schedule) -> dict[str, str]:
    """File name -> text of the service and the timer."""
    on_calendar = schedule.cron.to_on_calendar()
    name = unit_name(schedule.config.name)
    header = (
        f"# Written by 'uvc schedule' for mission {schedule.config.name} ({schedule.mission_file}).\n"
        "# Run it again to regenerate; edits here are overwritten.\n"
    )
    cwd = schedule.invocation.cwd
    workdir = "" if cwd is None else f"WorkingDirectory={systemd_quote(str(cwd))}\n"
    service = (
        header
        + "\n[Unit]\n"
        f"Description=UVC disinfection mission {schedule.config.name}"
        f" (headless{', dry run on the simulated robot' if schedule.dry_run else ''})\n"
        "\n[Service]\n"
        "Type=oneshot\n"
        + workdir
        + f"ExecStartPre={_exec_line([_tool('mkdir'), '-p', str(schedule.run_dir)])}\n"
        f"ExecStart={_exec_line(schedule.locked_argv)}\n"
        "# A mission can take hours: no start timeout.\n"
        "TimeoutStartSec=infinity\n"
        "# Stop with SIGINT, which uvc handles as an interrupt (lamp off, motors stopped,\n"
        "# exit 130); systemd's default SIGTERM would end Python without that cleanup.\n"
        "KillSignal=SIGINT\n"
        "TimeoutStopSec=60\n"
    )
    calendar_lines = "".join(f"OnCalendar={line}\n" for line in on_calendar)
    timer = (
        header
        + "\n[Unit]\n"
        f"Description=Schedule of UVC disinfection mission {schedule.config.name} (cron: {schedule.cron.text})\n"
        "\n[Timer]\n"
        f"Unit={name}.service\n"
        + calendar_lines
        + "# Start on time, to the second, as cron does (the default allows a minute late).\n"
        "AccuracySec=1s\n"
        "# Persistent=false: a run missed while the machine was off or asleep is skipped, not\n"
        "# made up at boot. Making it up would light the lamp at whatever hour the machine\n"
        "# comes back (noon, with people in the room); the mission's own time window would\n"
        "# refuse that start as well, but the timer must not even try.\n"
        "Persistent=false\n"
        "\n[Install]\n"
        "WantedBy=timers.target\n"
    )
    return {f"{name}.service": service, f"{name}.timer": timer}


def write_units(schedule: Schedule, folder: Path) -> list[Path]:
    units = systemd_units(schedule)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(
            f"cannot create the folder: {err.strerror or err}", field="--systemd", value=str(folder)
        ) from err
    written: list[Path] = []
    for file_name, text in units.items():
        path = folder / file_name
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, path)
        except OSError as err:
            raise ConfigError(f"cannot write: {err.strerror or err}", field="--systemd", value=str(path)) from err
        written.append(path)
    return written


# ------------------------------------------------------------------ the subcommand
def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "schedule",
        help="print or install a crontab line (or systemd units) that runs a mission headless",
        description=(
            "Validate a cron expression and a mission file, then print a crontab entry that runs "
            "'uvc run MISSION --headless' through a lock, install it into your crontab, or write "
            "a systemd service and timer pair."
        ),
    )
    parser.add_argument("mission", type=Path, metavar="MISSION.toml", help="the mission file")
    parser.add_argument("--cron", required=True, metavar="EXPR", help='five cron fields, e.g. "0 2 * * *"')
    target = parser.add_mutually_exclusive_group()
    target.add_argument("--install", action="store_true", help="add (or replace) the entry in your crontab")
    target.add_argument(
        "--systemd", type=Path, metavar="DIR", help="write uvc-mission-NAME.service and .timer into DIR instead"
    )
    parser.add_argument("--uvc", metavar="PATH", help="the uvc executable to run (default: uvc on PATH)")
    parser.add_argument(
        "--dry-run", action="store_true",
        help="a rehearsal: the scheduled run uses the simulated robot and clock (uvc run --dry-run)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    schedule = build_schedule(args.mission, args.cron, args.uvc, dry_run=args.dry_run)
    ambiguity = schedule.cron.day_rule_ambiguity()
    if ambiguity is not None and args.systemd is None:
        print(f"uvc: warning: {ambiguity}; cron here reads it as Vixie cron/cronie do", file=sys.stderr)
    upcoming = schedule.cron.next_times(datetime.now(), 3)
    if args.systemd is not None:
        paths = write_units(schedule, args.systemd)
        for path in paths:
            print(path)
        timer = paths[1].name
        print(
            f"uvc: enable with: systemctl --user daemon-reload && systemctl --user enable --now {timer}"
            " (and 'loginctl enable-linger' so it runs while you are logged out)",
            file=sys.stderr,
        )
    else:
        for line in schedule.crontab_block():
            print(line)
        if args.install:
            replaced = install_crontab(schedule)
            print(f"uvc: {'replaced the' if replaced else 'added an'} entry in your crontab", file=sys.stderr)
    if upcoming:
        print(f"uvc: next runs: {', '.join(f'{t:%a %Y-%m-%d %H:%M}' for t in upcoming)}", file=sys.stderr)
    return int(ExitCode.OK)
