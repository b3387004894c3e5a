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
from typing import Annotated, Any

from pydantic import Field, model_validator

from drivers.errors import DriverConfigError
from drivers.registry import ROLES
from drivers.settings import Expect, NonEmptyStr, Settings, Words, fraction, non_negative, parse, positive, refuse

log = logging.getLogger(__name__)

TRIGGER_KEYS: tuple[str, ...] = ("at_s", "at_stop", "at_phase")

_TOP_KEYS = frozenset({"name", "description", "event"})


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
# the event tables' models: the trigger's keys, then one model per kind
Number = Annotated[float, Expect("a finite number")]
AtLeast0 = Annotated[float, Expect("a number >= 0", non_negative)]
Above0 = Annotated[float, Expect("a number > 0", positive)]
Index = Annotated[int, Expect("an integer >= 0", non_negative)]
Share = Annotated[float, Expect("a number within [0, 1]", fraction)]
DwellShare = Annotated[float, Expect(
    "a number within [0, 1) (a fraction of the stop's planned dwell; at 1 the stop is done)", lambda v: 0 <= v < 1
)]
Yaw = Annotated[float, Expect(f"a number within [-{math.pi:g}, {math.pi:g}]", lambda v: abs(v) <= math.pi)]


class TriggerSettings(Settings):
    """An event's trigger: exactly one of ``at_s``, ``at_stop``, ``at_phase``, and what
    may go with it (see the module docstring)."""

    at_s: AtLeast0 | None = Field(default=None, description="seconds after the scenario's origin")
    at_stop: Index | None = Field(default=None, description="a stop index in visiting order")
    at_phase: NonEmptyStr | None = Field(default=None, description="a phase the mission reports")
    after_dwell_s: AtLeast0 | None = Field(default=None, description="dwell delivered at at_stop (s)")
    at_dwell_frac: DwellShare | None = Field(default=None, description="share of at_stop's planned dwell")
    after_s: AtLeast0 | None = Field(default=None, description="seconds after at_stop or into at_phase")

    @model_validator(mode="after")
    def _one_trigger(self) -> TriggerSettings:
        given = [key for key in TRIGGER_KEYS if getattr(self, key) is not None]
        if not given:
            raise refuse("at_s", f"missing trigger (one of {', '.join(TRIGGER_KEYS)})")
        if len(given) > 1:
            raise refuse(given[1], f"only one trigger allowed, {given[0]} is given too", getattr(self, given[1]))
        if self.after_dwell_s is not None and self.at_stop is None:
            raise refuse("after_dwell_s", "only allowed with at_stop", self.after_dwell_s)
        if self.at_dwell_frac is not None and self.at_stop is None:
            raise refuse("at_dwell_frac", "only allowed with at_stop", self.at_dwell_frac)
        if self.after_s is not None and self.at_s is not None:
            raise refuse("after_s", "only allowed with at_stop or at_phase", self.after_s)
        extra = [k for k in ("after_dwell_s", "at_dwell_frac", "after_s") if getattr(self, k) is not None]
        if len(extra) > 1:
            raise refuse(extra[1], f"give either {extra[0]} or {extra[1]}, not both", getattr(self, extra[1]))
        return self

    def trigger(self) -> Trigger:
        return Trigger(at_s=self.at_s, at_stop=self.at_stop, at_phase=self.at_phase, after_dwell_s=self.after_dwell_s,
                       after_s=self.after_s, at_dwell_frac=self.at_dwell_frac)


class _Bare(TriggerSettings):
    """``door_close``, ``motion_clear``, ``estop_release``: the trigger only."""


class _Lasting(TriggerSettings):
    """``door_open``, ``motion``, ``estop_press``: undone after ``duration_s`` if given."""

    duration_s: Above0 | None = Field(default=None, description="undone after this long (s)")


class _Block(_Lasting):
    x_m: Number | None = Field(default=None, description="the block's centre (m; with y_m)")
    y_m: Number | None = Field(default=None, description="the block's centre (m; with x_m)")
    stop: Index | None = Field(default=None, description="the block at this stop's position")
    radius_m: Above0 | None = Field(default=None, description="the block's radius (m)")
    name: NonEmptyStr | None = Field(default=None, description="the block's name (default block<i>)")

    @model_validator(mode="after")
    def _where(self) -> _Block:
        if (self.x_m is not None or self.y_m is not None) and self.stop is not None:
            raise refuse("stop", "give either x_m and y_m or stop, not both", self.stop)
        if self.stop is None:
            for key in ("x_m", "y_m"):
                if getattr(self, key) is None:
                    raise refuse(key, "missing (a block needs x_m and y_m, or stop)")
        if self.radius_m is None:
            raise refuse("radius_m", "missing")
        return self


class _Unblock(TriggerSettings):
    name: NonEmptyStr | None = Field(default=None, description="the block to remove (omitted: every block)")


class _Driver(_Lasting):
    role: NonEmptyStr | None = Field(default=None, description="the driver's role")

    @model_validator(mode="after")
    def _role(self) -> _Driver:
        if self.role is None:
            raise refuse("role", f"missing (one of {', '.join(ROLES)})")
        if self.role not in ROLES:
            raise refuse("role", f"unknown role (one of {', '.join(ROLES)})", self.role)
        return self


class _BatterySet(TriggerSettings):
    fraction: Share = Field(description="the state of charge it sets")


class _Jump(_Lasting):
    dx_m: Number | None = Field(default=None, description="the jump's x offset (m)")
    dy_m: Number | None = Field(default=None, description="the jump's y offset (m)")
    dyaw_rad: Yaw | None = Field(default=None, description="the jump's heading offset (rad)")

    @model_validator(mode="after")
    def _some(self) -> _Jump:
        if self.dx_m is None and self.dy_m is None and self.dyaw_rad is None:
            raise refuse("dx_m", "missing (a jump needs dx_m, dy_m or dyaw_rad)")
        return self


#: The model of each kind's table (besides ``kind``).
KIND_MODELS: dict[str, type[TriggerSettings]] = {
    "door_open": _Lasting,
    "door_close": _Bare,
    "motion": _Lasting,
    "motion_clear": _Bare,
    "estop_press": _Lasting,
    "estop_release": _Bare,
    "block": _Block,
    "unblock": _Unblock,
    "driver_silent": _Driver,
    "driver_unplug": _Driver,
    "battery_set": _BatterySet,
    "localisation_jump": _Jump,
}
#: Fields each kind accepts besides ``kind`` and the trigger keys.
KIND_FIELDS: dict[str, frozenset[str]] = {
    kind: frozenset(model.model_fields) - frozenset(TriggerSettings.model_fields) for kind, model in KIND_MODELS.items()
}


def _parse_event(index: int, raw: Any, file: str | None) -> Event:
    field = f"event[{index}]"
    if not isinstance(raw, Mapping):
        raise ScenarioError("must be a table", file=file, field=field, value=raw)
    if "kind" not in raw:
        raise ScenarioError(f"missing (one of {', '.join(KIND_MODELS)})", file=file, field=f"{field}.kind")
    kind = raw["kind"]
    if not isinstance(kind, str) or kind not in KIND_MODELS:
        raise ScenarioError(f"unknown kind (one of {', '.join(KIND_MODELS)})", file=file, field=f"{field}.kind",
                            value=kind)
    words = Words(unknown=f"unknown field for kind {kind!r}", missing="missing")
    table = {k: v for k, v in raw.items() if k != "kind"}
    s = parse(KIND_MODELS[kind], table, error=ScenarioError, file=file, prefix=field, words=words)
    values = {key: getattr(s, key) for key in KIND_FIELDS[kind]}
    if kind == "block" and values["name"] is None:
        values["name"] = f"block{index}"
    return Event(index=index, kind=kind, trigger=s.trigger(), **values)
