"""The time window a mission may start in: ``[schedule] not_before / not_after``.

Times are local wall-clock times of day in whole minutes, and both ends are inclusive
minutes: ``not_before = "22:00"``, ``not_after = "06:00"`` allows a start from 22:00:00
through 06:00:59 the next morning. A window whose ``not_before`` is later than its
``not_after`` crosses midnight. Either end may be left out: with only ``not_before`` a
start is allowed from that minute to midnight, with only ``not_after`` from midnight to
that minute; with neither, always. ``not_before == not_after`` is a one-minute window.

Every method takes ``now``; ``None`` means the local time now. An aware ``datetime`` is
converted to local time first; a naive one is taken as local time. Durations across a
daylight-saving change are measured in real seconds (via POSIX timestamps).

Finishing policy (:meth:`TimeWindow.latest_finish_ok`): ``not_after`` usually marks when
people may come back, so a mission whose estimated duration would run past it should be
*refused* at start (exit code 12, ``ExitCode.REFUSED``) rather than started and cut short:
a run stopped at the window's end leaves part of the room under-dosed and spends lamp
hours for a PARTIAL report. A window without ``not_after`` never limits the finish (only
the start). Estimates can be wrong, so the runner must still switch the lamp off when
:meth:`TimeWindow.remaining_s` reaches zero during the run.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime, time, timedelta
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, Field

from drivers.settings import Expect, Settings, parse, refuse
from mission.errors import ConfigError

log = logging.getLogger(__name__)

_MINUTE = timedelta(minutes=1)
_HHMM = "a time of day HH:MM"


def _hhmm_problem(text: str) -> str | None:
    """Why ``text`` is not ``"HH:MM"`` (two digits each, 00:00 to 23:59), else ``None``."""
    parts = text.split(":")
    if not (len(parts) == 2 and all(len(p) == 2 and p.isascii() and p.isdigit() for p in parts)):
        return f"must be {_HHMM}"
    if int(parts[0]) > 23 or int(parts[1]) > 59:
        return f"must be {_HHMM} (00:00 to 23:59)"
    return None


def _check_hhmm(text: str) -> str:
    reason = _hhmm_problem(text)
    if reason is not None:
        raise refuse("", reason, text)
    return text


#: A time of day ``"HH:MM"`` in a settings table.
HHMM = Annotated[str, Expect(_HHMM), AfterValidator(_check_hhmm)]


class ScheduleSettings(Settings):
    """A mission's ``[schedule]``: when it may start (local wall-clock, whole minutes)."""

    not_before: HHMM | None = Field(
        default=None, description="HH:MM: no start before this minute (unset: from midnight)"
    )
    not_after: HHMM | None = Field(
        default=None, description="HH:MM: no start after this minute (unset: to midnight); may cross midnight"
    )


def parse_hhmm(text: Any, *, field: str, file: str | Path | None = None) -> time:
    """``"HH:MM"`` (two digits each, 00:00 to 23:59) as a :class:`datetime.time`."""
    if not isinstance(text, str):
        raise ConfigError(f"must be {_HHMM}", file=file, field=field, value=text)
    reason = _hhmm_problem(text)
    if reason is not None:
        raise ConfigError(reason, file=file, field=field, value=text)
    return time(int(text[:2]), int(text[3:]))


def _local(now: datetime | None) -> datetime:
    """``now`` as a naive local wall-clock time."""
    if now is None:
        return datetime.now()
    if now.tzinfo is not None:
        return now.astimezone().replace(tzinfo=None)
    return now


def _minute_of_day(t: time) -> int:
    return t.hour * 60 + t.minute


def _hhmm(t: time | None) -> str:
    return "--:--" if t is None else f"{t.hour:02d}:{t.minute:02d}"


def _span(seconds: float) -> str:
    minutes = int(max(0.0, seconds) // 60)
    return f"{minutes // 60} h {minutes % 60:02d} min"


@dataclass(frozen=True)
class TimeWindow:
    """When a mission may start. See the module docstring for the rules."""

    not_before: time | None = None
    not_after: time | None = None

    def __post_init__(self) -> None:
        for name in ("not_before", "not_after"):
            t = getattr(self, name)
            if t is None:
                continue
            if not isinstance(t, time):
                raise TypeError(f"{name} must be a datetime.time or None, not {type(t).__name__}")
            if t.tzinfo is not None or t.second or t.microsecond:
                raise ValueError(f"{name} must be a naive whole-minute time, got {t.isoformat()}")

    @classmethod
    def from_config(
        cls, section: ScheduleSettings | Mapping[str, Any], *, file: str | Path | None = None
    ) -> TimeWindow:
        """From a mission's ``[schedule]`` (its model, or the table
        ``{"not_before": "22:00", ...}``; a missing key or ``None`` leaves that end open)."""
        if not isinstance(section, ScheduleSettings):
            section = parse(ScheduleSettings, section, error=ConfigError, file=file, prefix="schedule")
        ends: dict[str, time | None] = {}
        for key in ("not_before", "not_after"):
            value = getattr(section, key)
            ends[key] = None if value is None else parse_hhmm(value, field=f"schedule.{key}", file=file)
        return cls(**ends)

    # ----------------------------------------------------------------- queries
    @property
    def unlimited(self) -> bool:
        return self.not_before is None and self.not_after is None

    @property
    def crosses_midnight(self) -> bool:
        return (
            self.not_before is not None
            and self.not_after is not None
            and _minute_of_day(self.not_before) > _minute_of_day(self.not_after)
        )

    def allows_minute(self, minute_of_day: int) -> bool:
        """Whether a start in minute ``minute_of_day`` (0..1439) of a day is allowed."""
        lo = 0 if self.not_before is None else _minute_of_day(self.not_before)
        hi = 1439 if self.not_after is None else _minute_of_day(self.not_after)
        if self.crosses_midnight:
            return minute_of_day >= lo or minute_of_day <= hi
        return lo <= minute_of_day <= hi

    def allows(self, now: datetime | None = None) -> bool:
        """Whether a mission may start at ``now``."""
        local = _local(now)
        return self.allows_minute(local.hour * 60 + local.minute)

    def ends_at(self, now: datetime | None = None) -> datetime | None:
        """The instant (naive local) the window that contains ``now`` closes: the minute
        after ``not_after``. ``None`` when there is no ``not_after`` or ``now`` is outside."""
        local = _local(now)
        if self.not_after is None or not self.allows(local):
            return None
        end = datetime.combine(local.date(), self.not_after) + _MINUTE
        if self.crosses_midnight and local.hour * 60 + local.minute > _minute_of_day(self.not_after):
            end += timedelta(days=1)  # the evening part: it closes tomorrow morning
        return end

    def opens_at(self, now: datetime | None = None) -> datetime:
        """The next instant (naive local) at or after ``now`` when a start is allowed."""
        local = _local(now)
        if self.allows(local):
            return local
        # Outside: the window opens at not_before, or at midnight if only not_after is set.
        start = self.not_before if self.not_before is not None else time(0, 0)
        opening = datetime.combine(local.date(), start)
        if opening <= local:
            opening += timedelta(days=1)
        return opening

    def remaining_s(self, now: datetime | None = None) -> float | None:
        """Seconds until the window closes (``None``: no end; 0 when outside)."""
        local = _local(now)
        if self.not_after is None:
            return None
        end = self.ends_at(local)
        if end is None:
            return 0.0
        return max(0.0, end.timestamp() - local.timestamp())

    def latest_finish_ok(self, now: datetime | None, duration_s: float) -> bool:
        """Whether a mission started at ``now`` and taking ``duration_s`` would finish
        before the window closes. ``False`` when ``now`` is outside the window; ``True``
        when there is no ``not_after``. See the module docstring for the policy."""
        if duration_s < 0:
            raise ValueError(f"duration_s must be non-negative, got {duration_s}")
        local = _local(now)
        if not self.allows(local):
            return False
        remaining = self.remaining_s(local)
        return remaining is None or duration_s <= remaining

    # -------------------------------------------------------------- messages
    def describe(self) -> str:
        if self.unlimited:
            return "no time window"
        text = f"window {_hhmm(self.not_before)}..{_hhmm(self.not_after)}"
        if self.crosses_midnight:
            text += " (crosses midnight)"
        return text

    def explain(self, now: datetime | None = None) -> str:
        """One line saying whether ``now`` is inside the window and when it closes or opens."""
        local = _local(now)
        at = f"{local.hour:02d}:{local.minute:02d}"
        if self.unlimited:
            return f"{at}: no time window set, a start is always allowed"
        if self.allows(local):
            remaining = self.remaining_s(local)
            if remaining is None:
                return f"{at} is inside the {self.describe()}; no end time"
            return (
                f"{at} is inside the {self.describe()}; it closes after {_hhmm(self.not_after)}"
                f" (in {_span(remaining)})"
            )
        opening = self.opens_at(local)
        return (
            f"{at} is outside the {self.describe()}; it opens at {opening:%H:%M}"
            f" (in {_span(opening.timestamp() - local.timestamp())})"
        )

    def check_finish(self, now: datetime | None, duration_s: float) -> str | None:
        """``None`` if a mission of ``duration_s`` started at ``now`` finishes in time,
        else a one-line reason (for a refusal or a warning)."""
        if self.latest_finish_ok(now, duration_s):
            return None
        local = _local(now)
        if not self.allows(local):
            return self.explain(local)
        remaining = self.remaining_s(local) or 0.0
        return (
            f"a mission of {_span(duration_s)} started at {local:%H:%M} would run past the end of the"
            f" {self.describe()} ({_span(remaining)} left)"
        )
