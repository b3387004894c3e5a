"""Scenario files: scripted events for the sim world.

A scenario is a TOML file (``sim_fixtures/scenarios/*.toml``)::

    name = "door opens mid-dwell"
    description = "someone opens the door 30 s into the dwell at stop 1"

    [[event]]
    at_stop = 1
    after_dwell_s = 30.0
    kind = "door_open"
    duration_s = 20.0

Each ``[[event]]`` has a ``kind`` and exactly one trigger:

* ``at_s``: seconds after the scenario's origin on the sim clock (the world's start);
* ``at_stop`` (0-based stop index in visiting order, as the mission reports it with
  :meth:`drivers.sim.world.SimWorld.notify`), optionally with ``after_dwell_s`` (fires once
  the mission reports that much delivered dwell at that stop), ``at_dwell_frac``
  (``0 <= f < 1``: fires once the delivered dwell there reaches ``f`` times the stop's
  own planned dwell, and some dwell was delivered; so a file works on any plan) or
  ``after_s`` (seconds after the mission first reported that stop);
* ``at_phase`` (a phase name the mission reports, e.g. ``"countdown"``), optionally with
  ``after_s`` (seconds into that phase; cancelled if the phase ends sooner and armed
  again the next time the phase starts).

Kinds and their fields (``duration_s`` is optional everywhere it is allowed: the
effect is undone after that long, else it lasts):

=================  =============================================================
``door_open``       ``duration_s``
``door_close``      --
``motion``          ``duration_s`` (a person enters; leaves after it)
``motion_clear``    -- (the person leaves)
``estop_press``     ``duration_s``
``estop_release``   --
``block``           ``x_m`` and ``y_m``, or ``stop`` (the stop's position, once the
                    mission told the world its stops); ``radius_m``; ``name``
                    (default ``block<i>``); ``duration_s``
``unblock``         ``name`` (omitted: every block)
``driver_silent``   ``role``; ``duration_s``
``driver_unplug``   ``role``; ``duration_s`` (plugged back in after it)
``battery_set``     ``fraction`` (0..1)
``localisation_jump`` ``dx_m``, ``dy_m`` (default 0), ``dyaw_rad`` (default 0);
                    ``duration_s``: the robot's reported map pose (its odometry)
                    jumps by that offset, the true pose stays; it lasts
                    ``duration_s``, or without it until the sim navigator next sets
                    off (the robot re-localises while driving)
=================  =============================================================

Events are numbered from 0 in file order (``event[0]``); every bad key or value is
rejected with a one-line :class:`ScenarioError` naming the file, the field and the value.
A trigger that the run never meets (a dwell shorter than ``after_dwell_s``, a stop the
plan does not have, a phase never reached) leaves its event unfired; the world lists
those with the reason (:meth:`drivers.sim.world.SimWorld.unfired`), the run report warns, and
``uvc run --strict`` exits non-zero.
"""

from __future__ import annotations

import logging
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.errors import DriverConfigError
from drivers.registry import ROLES

log = logging.getLogger(__name__)

TRIGGER_KEYS: tuple[str, ...] = ("at_s", "at_stop", "at_phase")

#: Fields each kind accepts besides ``kind`` and the trigger keys.
KIND_FIELDS: dict[str, frozenset[str]] = {
    "door_open": frozenset({"duration_s"}),
    "door_close": frozenset(),
    "motion": frozenset({"duration_s"}),
    "motion_clear": frozenset(),
    "estop_press": frozenset({"duration_s"}),
    "estop_release": frozenset(),
    "block": frozenset({"x_m", "y_m", "stop", "radius_m", "name", "duration_s"}),
    "unblock": frozenset({"name"}),
    "driver_silent": frozenset({"role", "duration_s"}),
    "driver_unplug": frozenset({"role", "duration_s"}),
    "battery_set": frozenset({"fraction"}),
    "localisation_jump": frozenset({"dx_m", "dy_m", "dyaw_rad", "duration_s"}),
}

_TOP_KEYS = frozenset({"name", "description", "event"})
_TRIGGER_EXTRA = frozenset({"after_dwell_s", "at_dwell_frac", "after_s"})


class ScenarioError(DriverConfigError):
    """A scenario file is unreadable or one of its fields is invalid (one line:
    ``FILE: FIELD = VALUE: REASON``)."""


@dataclass(frozen=True)
class Trigger:
    """When an event fires; exactly one of ``at_s``, ``at_stop``, ``at_phase`` is set."""

    at_s: float | None = None
    at_stop: int | None = None
    at_phase: str | None = None
    after_dwell_s: float | None = None
    after_s: float | None = None
    #: fraction (0 <= f < 1) of the stop's planned dwell (with ``at_stop``)
    at_dwell_frac: float | None = None

    @property
    def on_dwell(self) -> bool:
        """Fires on the dwell delivered at its stop (``after_dwell_s`` or ``at_dwell_frac``)."""
        return self.at_stop is not None and (self.after_dwell_s is not None or self.at_dwell_frac is not None)

    def dwell_threshold_s(self, planned_s: float | None) -> float | None:
        """The delivered dwell at its stop at which it fires (None: not a dwell trigger,
        or a fraction of a dwell not known)."""
        if self.after_dwell_s is not None:
            return self.after_dwell_s
        if self.at_dwell_frac is not None and planned_s is not None:
            return self.at_dwell_frac * planned_s
        return None

    def describe(self) -> str:
        if self.at_s is not None:
            return f"at {self.at_s:g} s"
        if self.at_stop is not None:
            base = f"at stop {self.at_stop}"
        else:
            base = f"in phase {self.at_phase!r}"
        if self.after_dwell_s is not None:
            return f"{base} after {self.after_dwell_s:g} s of dwell"
        if self.at_dwell_frac is not None:
            return f"{base} at {self.at_dwell_frac:g} of its planned dwell"
        if self.after_s is not None:
            return f"{base} after {self.after_s:g} s"
        return base


@dataclass(frozen=True)
class Event:
    """One scripted event (fields not used by its kind are None)."""

    index: int
    kind: str
    trigger: Trigger
    duration_s: float | None = None
    role: str | None = None
    x_m: float | None = None
    y_m: float | None = None
    stop: int | None = None
    radius_m: float | None = None
    name: str | None = None
    fraction: float | None = None
    dx_m: float | None = None
    dy_m: float | None = None
    dyaw_rad: float | None = None

    @property
    def label(self) -> str:
        return f"event[{self.index}] {self.kind}"

    def describe(self) -> str:
        parts = [self.kind]
        if self.role is not None:
            parts.append(f"role={self.role}")
        if self.kind == "block":
            where = f"stop {self.stop}" if self.stop is not None else f"({self.x_m:g}, {self.y_m:g})"
            parts.append(f"{self.name} at {where} r={self.radius_m:g} m")
        elif self.name is not None:
            parts.append(self.name)
        if self.fraction is not None:
            parts.append(f"fraction={self.fraction:g}")
        if self.kind == "localisation_jump":
            parts.append(f"by ({self.dx_m or 0.0:g}, {self.dy_m or 0.0:g}) m, {self.dyaw_rad or 0.0:g} rad")
        if self.duration_s is not None:
            parts.append(f"for {self.duration_s:g} s")
        return " ".join(parts) + f" ({self.trigger.describe()})"


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    events: tuple[Event, ...] = ()
    file: str | None = None


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    file = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as err:
        raise ScenarioError(f"cannot read: {err.strerror or err}", file=file) from err
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"invalid TOML: {err}", file=file) from err
    default_name = Path(path).stem
    return parse_scenario(data, file=file, default_name=default_name)


def parse_scenario(data: Mapping[str, Any], *, file: str | None = None, default_name: str = "scenario") -> Scenario:
    """Validate a scenario already parsed from TOML (or built in code)."""
    for key in data:
        if key not in _TOP_KEYS:
            raise ScenarioError(
                f"unknown key (expected {', '.join(sorted(_TOP_KEYS))})", file=file, field=str(key), value=data[key]
            )
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError("must be a non-empty string", file=file, field="name", value=name)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError("must be a string", file=file, field="description", value=description)
    raw_events = data.get("event", [])
    if not isinstance(raw_events, list):
        raise ScenarioError("must be an array of tables ([[event]])", file=file, field="event", value=raw_events)
    events = tuple(_parse_event(i, raw, file) for i, raw in enumerate(raw_events))
    log.debug("scenario %s: %d events", name, len(events))
    return Scenario(name=name, description=description, events=events, file=file)


# ----------------------------------------------------------------------------------
class _EventReader:
    def __init__(self, index: int, raw: Mapping[str, Any], file: str | None) -> None:
        self.index = index
        self.raw = raw
        self.file = file

    def err(self, key: str, reason: str) -> ScenarioError:
        field = f"event[{self.index}].{key}"
        if key in self.raw:
            return ScenarioError(reason, file=self.file, field=field, value=self.raw[key])
        return ScenarioError(reason, file=self.file, field=field)

    def number(
        self, key: str, *, minimum: float | None = None, positive: bool = False, maximum: float | None = None
    ) -> float | None:
        if key not in self.raw:
            return None
        value = self.raw[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.err(key, "must be a finite number")
        if positive and not value > 0:
            raise self.err(key, "must be > 0")
        if minimum is not None and value < minimum:
            raise self.err(key, f"must be >= {minimum:g}")
        if maximum is not None and value > maximum:
            raise self.err(key, f"must be <= {maximum:g}")
        return float(value)

    def index_value(self, key: str) -> int | None:
        if key not in self.raw:
            return None
        value = self.raw[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise self.err(key, "must be an integer >= 0")
        return value

    def text(self, key: str) -> str | None:
        if key not in self.raw:
            return None
        value = self.raw[key]
        if not isinstance(value, str) or not value.strip():
            raise self.err(key, "must be a non-empty string")
        return value


def _parse_event(index: int, raw: Any, file: str | None) -> Event:
    if not isinstance(raw, Mapping):
        raise ScenarioError("must be a table", file=file, field=f"event[{index}]", value=raw)
    r = _EventReader(index, raw, file)
    if "kind" not in raw:
        raise r.err("kind", f"missing (one of {', '.join(KIND_FIELDS)})")
    kind = raw["kind"]
    if not isinstance(kind, str) or kind not in KIND_FIELDS:
        raise r.err("kind", f"unknown kind (one of {', '.join(KIND_FIELDS)})")
    allowed = KIND_FIELDS[kind] | set(TRIGGER_KEYS) | _TRIGGER_EXTRA | {"kind"}
    for key in raw:
        if key not in allowed:
            raise r.err(str(key), f"unknown field for kind {kind!r}")
    trigger = _parse_trigger(r)

    duration_s = r.number("duration_s", positive=True)
    role = r.text("role")
    if kind in ("driver_silent", "driver_unplug"):
        if role is None:
            raise r.err("role", f"missing (one of {', '.join(ROLES)})")
        if role not in ROLES:
            raise r.err("role", f"unknown role (one of {', '.join(ROLES)})")
    x_m = r.number("x_m")
    y_m = r.number("y_m")
    stop = r.index_value("stop")
    radius_m = r.number("radius_m", positive=True)
    name = r.text("name")
    if kind == "block":
        has_xy = x_m is not None or y_m is not None
        if has_xy and stop is not None:
            raise r.err("stop", "give either x_m and y_m or stop, not both")
        if stop is None:
            if x_m is None:
                raise r.err("x_m", "missing (a block needs x_m and y_m, or stop)")
            if y_m is None:
                raise r.err("y_m", "missing (a block needs x_m and y_m, or stop)")
        if radius_m is None:
            raise r.err("radius_m", "missing")
        if name is None:
            name = f"block{index}"
    fraction = r.number("fraction", minimum=0.0, maximum=1.0)
    if kind == "battery_set" and fraction is None:
        raise r.err("fraction", "missing")
    dx_m = r.number("dx_m")
    dy_m = r.number("dy_m")
    dyaw_rad = r.number("dyaw_rad", minimum=-math.pi, maximum=math.pi)
    if kind == "localisation_jump":
        if dx_m is None and dy_m is None and dyaw_rad is None:
            raise r.err("dx_m", "missing (a jump needs dx_m, dy_m or dyaw_rad)")
    return Event(
        index=index,
        kind=kind,
        trigger=trigger,
        duration_s=duration_s,
        role=role,
        x_m=x_m,
        y_m=y_m,
        stop=stop,
        radius_m=radius_m,
        name=name,
        fraction=fraction,
        dx_m=dx_m,
        dy_m=dy_m,
        dyaw_rad=dyaw_rad,
    )


def _parse_trigger(r: _EventReader) -> Trigger:
    given = [key for key in TRIGGER_KEYS if key in r.raw]
    if not given:
        raise r.err("at_s", f"missing trigger (one of {', '.join(TRIGGER_KEYS)})")
    if len(given) > 1:
        raise r.err(given[1], f"only one trigger allowed, {given[0]} is given too")
    at_s = r.number("at_s", minimum=0.0)
    at_stop = r.index_value("at_stop")
    at_phase = r.text("at_phase")
    after_dwell_s = r.number("after_dwell_s", minimum=0.0)
    after_s = r.number("after_s", minimum=0.0)
    at_dwell_frac = r.number("at_dwell_frac", minimum=0.0)
    if at_dwell_frac is not None and not at_dwell_frac < 1.0:
        raise r.err("at_dwell_frac", "must be < 1 (a fraction of the stop's planned dwell; at 1 the stop is done)")
    if after_dwell_s is not None and at_stop is None:
        raise r.err("after_dwell_s", "only allowed with at_stop")
    if at_dwell_frac is not None and at_stop is None:
        raise r.err("at_dwell_frac", "only allowed with at_stop")
    if after_s is not None and at_s is not None:
        raise r.err("after_s", "only allowed with at_stop or at_phase")
    given = [k for k in ("after_dwell_s", "at_dwell_frac", "after_s") if k in r.raw]
    if len(given) > 1:
        raise r.err(given[1], f"give either {given[0]} or {given[1]}, not both")
    return Trigger(at_s=at_s, at_stop=at_stop, at_phase=at_phase, after_dwell_s=after_dwell_s, after_s=after_s,
                   at_dwell_frac=at_dwell_frac)
