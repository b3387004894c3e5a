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
expression; see :meth:`CronExpr.to_on_calendar` for what is refused).

The uvc executable is ``--uvc PATH``, else ``uvc`` found on ``PATH``, else this Python
interpreter running the ``mission`` package from its source folder.

Exit codes: 0 done; 3 bad cron expression, bad mission file, a cron expression that can
never fire or never inside the mission's ``[schedule]`` window, or one that has no clean
systemd translation; 5 ``crontab`` or ``flock`` missing or failing (a system tool the
schedule needs, reported like a driver that cannot be opened).
"""

from __future__ import annotations

import argparse
import calendar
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

from croniter import CroniterBadDateError, croniter

import mission
from mission.config import MissionConfig, load_config
from mission.errors import CliError, ConfigError
from mission.exitcodes import ExitCode
from mission.window import TimeWindow

log = logging.getLogger(__name__)

CRON_LOCK = ".cron.lock"
CRON_LOG = "cron.log"
MARKER_PREFIX = "# uvc-schedule: "
CRONTAB_TIMEOUT_S = 30.0

# ------------------------------------------------------------------ cron expressions
# croniter computes what an expression means (its values, when it fires next). This
# file checks only that the text is in the grammar of the cron that will run the line
# (Vixie cron / cronie), field by field, so that a mistake is one line naming the field
# and the value: croniter accepts a superset that cron refuses or reads otherwise
# ('L', 'W', '#', '?', 'H', seconds and years, '5/10', wrapping ranges such as
# 'fri-mon', macros) and reads '5-5' as every minute, where cron reads minute 5.
_MONTHS = {name.lower(): i for i, name in enumerate(calendar.month_abbr) if name}
_WEEKDAYS = {"sun": 0, "mon": 1, "tue": 2, "wed": 3, "thu": 4, "fri": 5, "sat": 6}
#: systemd's weekday names, indexed by cron day-of-week (0 = Sunday).
_SYSTEMD_DAYS = ("Sun", "Mon", "Tue", "Wed", "Thu", "Fri", "Sat")
#: Where the search for a first firing starts when an expression is checked: croniter
#: looks 50 years ahead, and a Feb 29 on each weekday comes by 2024.
_NEVER_FIRES_BASE = datetime(2000, 1, 1)


@dataclass(frozen=True)
class CronField:
    name: str
    lo: int
    hi: int
    names: dict[str, int] | None = None

    @property
    def full(self) -> frozenset[int]:
        hi = 6 if self.name == "day-of-week" else self.hi
        return frozenset(range(self.lo, hi + 1))


FIELDS: tuple[CronField, ...] = (
    CronField("minute", 0, 59),
    CronField("hour", 0, 23),
    CronField("day-of-month", 1, 31),
    CronField("month", 1, 12, _MONTHS),
    CronField("day-of-week", 0, 7, _WEEKDAYS),
)


def _error(spec: CronField, value: str, reason: str) -> ConfigError:
    return ConfigError(reason, field=f"--cron {spec.name}", value=value)


def _number(spec: CronField, token: str, item: str) -> int:
    key = token.lower()
    if spec.names is not None and key in spec.names:
        return spec.names[key]
    if not (token.isascii() and token.isdigit()):
        names = f" or a name ({', '.join(spec.names)})" if spec.names else ""
        raise _error(spec, item, f"{token!r} is not a number{names}")
    value = int(token)
    if not spec.lo <= value <= spec.hi:
        raise _error(spec, item, f"{value} is out of range {spec.lo}-{spec.hi}")
    return value


def _check_field(spec: CronField, text: str) -> str:
    """One field checked against cron's grammar (a list of ``*``, ``N`` or ``N-M``, each
    but ``N`` with an optional ``/STEP``); returned in numbers, as croniter is to read it
    (names as numbers, ``N-N`` as ``N``, ``*`` in a list as the whole range)."""
    items: list[str] = []
    for item in text.split(","):
        if not item:
            raise _error(spec, text, "empty list item")
        body, slash, step_text = item.partition("/")
        step = 1
        if slash:
            if not (step_text.isascii() and step_text.isdigit()) or int(step_text) == 0:
                raise _error(spec, item, f"step {step_text!r} must be a positive integer")
            step = int(step_text)
        if body == "*":
            lo, hi, numeric = spec.lo, max(spec.full), "*"
        elif "-" in body:
            first, _, last = body.partition("-")
            lo, hi = _number(spec, first, item), _number(spec, last, item)
            if lo > hi:
                raise _error(spec, item, f"range start {first} is after its end {last}")
            numeric = f"{lo}-{hi}" if lo < hi else str(lo)
        else:
            if slash:
                raise _error(spec, item, f"a step needs a range or '*' (e.g. '{body}-{spec.hi}/{step}')")
            lo = hi = _number(spec, body, item)
            numeric = str(lo)
        if slash and step > hi - lo:
            raise _error(spec, item, f"step {step} does not fit in {lo}-{hi} (it would fire only at {lo})")
        items.append(f"{numeric}/{step}" if slash else numeric)
    if len(items) > 1 and "*" in items:
        # croniter reads a list holding '*' as a bare '*', which changes its day rule
        items = [f"{spec.lo}-{max(spec.full)}" if i == "*" else i for i in items]
    return ",".join(items)


def _values(spec: CronField, expanded: Sequence[int | str]) -> frozenset[int]:
    """A field's values from :meth:`croniter.expand` (``['*']`` for all of them)."""
    if list(expanded) == ["*"]:
        return spec.full
    return frozenset(int(v) for v in expanded)


def _compress(values: Sequence[int], fmt: str, sep: str = "..") -> str:
    """Sorted ints as ``a..b`` runs (three or more) and single values, comma-separated."""
    parts: list[str] = []
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and values[j + 1] == values[j] + 1:
            j += 1
        if j - i >= 2:
            parts.append(f"{fmt.format(values[i])}{sep}{fmt.format(values[j])}")
        else:
            parts.extend(fmt.format(v) for v in values[i : j + 1])
        i = j + 1
    return ",".join(parts)


def _systemd_numbers(values: frozenset[int], spec: CronField) -> str:
    if values == spec.full:
        return "*"
    ordered = sorted(values)
    if len(ordered) >= 3:
        step = ordered[1] - ordered[0]
        if step > 1 and ordered == list(range(ordered[0], spec.hi + 1, step)):
            return f"{ordered[0]:02d}/{step}"  # systemd: start, then every step up to the maximum
    return _compress(ordered, "{:02d}")


def _systemd_weekdays(values: frozenset[int]) -> str:
    monday_first = sorted((d - 1) % 7 for d in values)  # Mon=0 .. Sun=6
    names = [_SYSTEMD_DAYS[(i + 1) % 7] for i in range(7)]
    return ",".join(_runs_named(monday_first, names))


def _runs_named(ordered: list[int], names: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        if j - i >= 2:
            out.append(f"{names[ordered[i]]}..{names[ordered[j]]}")
        else:
            out.extend(names[k] for k in ordered[i : j + 1])
        i = j + 1
    return out


@dataclass(frozen=True)
class CronExpr:
    """A checked five-field cron expression with Vixie cron / cronie semantics; croniter
    expands it and computes its firings.

    Day rule: when the day-of-month or the day-of-week field *starts with* ``*``, a day
    must match both; otherwise a day matching either field fires (the classic OR).
    croniter is told which (``day_or``): its own rule (OR unless a field is exactly
    ``*``) differs for e.g. ``*/2``.
    """

    text: str
    fields: tuple[str, str, str, str, str]
    #: the expression in numbers, as croniter reads it (see :func:`_check_field`)
    numeric: str
    minutes: frozenset[int]
    hours: frozenset[int]
    days: frozenset[int]
    months: frozenset[int]
    weekdays: frozenset[int]  #: 0 = Sunday .. 6 = Saturday

    @classmethod
    def parse(cls, text: str) -> CronExpr:
        if not isinstance(text, str) or "\n" in text or "%" in text:
            raise ConfigError("must be one line of five cron fields, without '%'", field="--cron", value=text)
        stripped = text.strip()
        if stripped.startswith("@"):
            raise ConfigError(
                "macros are not accepted; write the five fields (e.g. '0 0 * * *' for @daily)",
                field="--cron", value=text,
            )
        parts = stripped.split()
        if len(parts) != 5:
            raise ConfigError(
                f"expected 5 fields (minute hour day-of-month month day-of-week), got {len(parts)}",
                field="--cron", value=text,
            )
        numeric = " ".join(_check_field(spec, part) for spec, part in zip(FIELDS, parts, strict=True))
        expanded, _ = croniter.expand(numeric)
        sets = [_values(spec, values) for spec, values in zip(FIELDS, expanded, strict=True)]
        expr = cls(stripped, (parts[0], parts[1], parts[2], parts[3], parts[4]), numeric, *sets)
        if expr.next_after(_NEVER_FIRES_BASE) is None:
            # only both day fields ANDed can never fire: a day-of-week always comes round
            raise ConfigError(
                "never fires: no chosen day-of-month exists in the chosen months",
                field="--cron", value=stripped,
            )
        return expr

    # ------------------------------------------------------------ semantics
    @property
    def dom_star(self) -> bool:
        return self.fields[2].startswith("*")

    @property
    def dow_star(self) -> bool:
        return self.fields[4].startswith("*")

    @property
    def days_anded(self) -> bool:
        """Vixie/cronie: AND the two day fields if either starts with ``*``, else OR."""
        return self.dom_star or self.dow_star

    def _iterator(self, start: datetime) -> croniter:
        return croniter(self.numeric, start, day_or=not self.days_anded)

    def matches(self, when: datetime) -> bool:
        """Whether the expression fires in the minute of ``when``."""
        return bool(croniter.match(self.numeric, when, day_or=not self.days_anded))

    def next_after(self, when: datetime) -> datetime | None:
        """The first firing strictly after ``when`` (naive local time), or ``None``."""
        times = self.next_times(when, 1)
        return times[0] if times else None

    def next_times(self, when: datetime, count: int) -> list[datetime]:
        """The next ``count`` firings after ``when`` (fewer when it stops firing)."""
        found = self._iterator(when)
        out: list[datetime] = []
        while len(out) < count:
            try:
                out.append(found.get_next(datetime))
            except CroniterBadDateError:  # no firing in croniter's 50 years
                break
        return out

    def minutes_of_day(self) -> list[int]:
        """Every time of day (minutes after midnight) the expression fires at."""
        return sorted(h * 60 + m for h in self.hours for m in self.minutes)

    # ------------------------------------------------------------- systemd
    def day_rule_ambiguity(self) -> str | None:
        """A reason when other crons read the day fields differently from Vixie/cronie.

        Vixie/cronie decide AND/OR by whether a field *starts with* ``*``; POSIX and
        other crons by whether it is *restricted*. They disagree for e.g. ``*/2`` (starts
        with ``*`` but restricted) or ``1-31`` (every day, but no ``*``)."""
        dom_full, dow_full = self.days == FIELDS[2].full, self.weekdays == FIELDS[4].full
        by_content = dom_full or dow_full
        if by_content == self.days_anded or (dom_full and dow_full):
            return None
        hints: list[str] = []
        for raw, star, full, spec in (
            (self.fields[2], self.dom_star, dom_full, FIELDS[2]),
            (self.fields[4], self.dow_star, dow_full, FIELDS[4]),
        ):
            if star and not full:
                hints.append(f"write {raw.replace('*', f'{spec.lo}-{max(spec.full)}', 1)!r} for {raw!r}")
            elif full and not star:
                hints.append(f"write '*' for {raw!r}")
        return (
            f"day-of-month {self.fields[2]!r} with day-of-week {self.fields[4]!r} is read differently by"
            f" different crons (either-day or both-days); {' and '.join(hints)}"
        )

    def to_on_calendar(self) -> list[str]:
        """systemd ``OnCalendar=`` values that fire exactly when this expression does.

        Minute, hour, day-of-month and month sets become lists, ``a..b`` ranges or
        ``start/step`` repetitions; day-of-week sets become ``Mon..Fri``-style lists.
        systemd ANDs the weekday with the date, so cron's OR of both day fields becomes
        two ``OnCalendar=`` lines (a timer fires when any of them matches). Refused (one
        line, exit 3): day fields whose AND/OR reading differs between crons
        (:meth:`day_rule_ambiguity`), as the translation would have to guess."""
        ambiguity = self.day_rule_ambiguity()
        if ambiguity is not None:
            raise ConfigError(
                f"no clean systemd OnCalendar translation: {ambiguity}", field="--cron", value=self.text
            )
        minute = _systemd_numbers(self.minutes, FIELDS[0])
        hour = _systemd_numbers(self.hours, FIELDS[1])
        dom = _systemd_numbers(self.days, FIELDS[2])
        month = _systemd_numbers(self.months, FIELDS[3])
        dow = "" if self.weekdays == FIELDS[4].full else _systemd_weekdays(self.weekdays) + " "
        clock = f"{hour}:{minute}:00"
        if self.days_anded or self.days == FIELDS[2].full or self.weekdays == FIELDS[4].full:
            if not self.days_anded:  # OR with one field unrestricted: every day
                dow, dom = "", "*"
            return [f"{dow}*-{month}-{dom} {clock}"]
        return [f"{dow}*-{month}-* {clock}", f"*-{month}-{dom} {clock}"]


def parse_cron(text: str) -> CronExpr:
    return CronExpr.parse(text)


# ------------------------------------------------------------------ commands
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
