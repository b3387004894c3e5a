"""Cron expressions for ``uvc schedule``: the grammar of the cron that will run the line
(Vixie cron / cronie), checked field by field so that a mistake is one line naming the
field and the value; what an expression means (its values, when it fires next) from
croniter; and its translation to a systemd timer's ``OnCalendar=``.
"""

from __future__ import annotations

import calendar
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

from croniter import CroniterBadDateError, croniter

from mission.errors import ConfigError

log = logging.getLogger(__name__)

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
