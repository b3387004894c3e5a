"""The scenario player: plays scenarios (:mod:`drivers.sim.scenario`) on a
:class:`~drivers.sim.world.SimWorld`.

It schedules the timed events (``at_s``) on the world's clock, arms the stop, dwell and
phase triggers from the mission's progress (:meth:`SimWorld.notify`), applies each
event's effect through the world, and says why an event never fired
(:meth:`SimWorld.unfired`). Not locked: the world holds its lock around every call.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from drivers.errors import DriverError
from drivers.sim.faults import LinkState
from drivers.sim.scenario import Event, Scenario

if TYPE_CHECKING:
    from drivers.sim.world import SimWorld

log = logging.getLogger(__name__)

#: Dwell (s) a trigger may be short of its threshold and still fire: the float rounding
#: of a dry run's tick landed on it.
_DWELL_EPS_S = 1e-6

#: Scenario kinds that set a safety input: kind -> (input, value).
_INPUT_EVENTS: dict[str, tuple[str, bool]] = {
    "door_open": ("door_closed", False),
    "door_close": ("door_closed", True),
    "motion": ("motion", True),
    "motion_clear": ("motion", False),
    "estop_press": ("estop_pressed", True),
    "estop_release": ("estop_pressed", False),
}
#: The kind that undoes an input event with a ``duration_s``.
_UNDO = {"door_open": "door_close", "motion": "motion_clear", "estop_press": "estop_release"}


class ScenarioPlayer:
    """The scenarios added to ``world`` and what the mission showed of their triggers."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self._stops_xy: NDArray[np.float64] | None = None
        self._stop_blocks: list[Event] = []
        self._stop_index: int | None = None
        self._stops_seen: set[int] = set()
        self._dwell_waiting: list[Event] = []
        self._stop_waiting: list[Event] = []
        self._phase: str | None = None
        self._phase_gen = 0
        self._phase_waiting: list[Event] = []
        self._done: set[tuple[int, int]] = set()
        #: What the run showed of each stop and phase, to say why an event never fired:
        #: stop -> (most dwell reported, planned dwell); phase -> (times entered, longest s)
        self._dwell_seen: dict[int, tuple[float, float | None]] = {}
        self._phase_seen: dict[str, tuple[int, float]] = {}
        self._phase_since_s = 0.0
        #: Events that fired but could not take effect: (scenario id, index) -> why.
        self._no_effect: dict[tuple[int, int], str] = {}
        self._scenarios: list[tuple[int, Event]] = []
        self._scenario_ids = itertools.count()

    # ------------------------------------------------------------------ scheduling
    def add(self, scenario: Scenario, t0_s: float | None) -> None:
        """Schedule a scenario's events; ``at_s`` counts from ``t0_s`` (None: now)."""
        sid = next(self._scenario_ids)
        origin = self._world.t_s if t0_s is None else float(t0_s)
        for event in scenario.events:
            self._scenarios.append((sid, event))
            trig = event.trigger
            if trig.at_s is not None:
                self._world._schedule(origin + trig.at_s, self._once(sid, event))
            elif trig.at_stop is not None:
                self._stop_waiting.append(event)
                if trig.at_stop in self._stops_seen:
                    self._arm_stop(sid, event)
            else:
                self._phase_waiting.append(event)

    def _once(self, sid: int, event: Event) -> Callable[[], None]:
        def action() -> None:
            if (sid, event.index) in self._done:
                return
            self._done.add((sid, event.index))
            self._apply(event, f"{event.label} ({event.trigger.describe()})")

        return action

    def _sid_of(self, event: Event) -> int:
        for sid, ev in self._scenarios:
            if ev is event:
                return sid
        raise KeyError(event)

    def _arm_stop(self, sid: int, event: Event) -> None:
        trig = event.trigger
        if trig.on_dwell:
            self._dwell_waiting.append(event)
        elif trig.after_s is not None:
            self._world._schedule(self._world.t_s + trig.after_s, self._once(sid, event))
        else:
            self._once(sid, event)()

    def _phase_action(self, sid: int, event: Event, gen: int) -> Callable[[], None]:
        once = self._once(sid, event)

        def action() -> None:
            if self._phase_gen == gen:
                once()

        return action

    # ------------------------------------------------------------------ the mission's progress
    def set_stops(self, stops: NDArray[np.float64]) -> None:
        """The mission's stops (checked (N, 2) coordinates): block events waiting for
        them take effect now."""
        self._stops_xy = stops.copy()
        waiting, self._stop_blocks = self._stop_blocks, []
        for event in waiting:
            self._apply(event, f"{event.label} (deferred until the stops were known)")

    def notify(
        self, stop_index: int | None, dwell_elapsed_s: float | None, phase: str | None, dwell_planned_s: float | None
    ) -> None:
        """See :meth:`SimWorld.notify`."""
        if stop_index is not None:
            self._at_stop(stop_index)
        if dwell_elapsed_s is not None and self._stop_index is not None:
            self._dwelt(self._stop_index, dwell_elapsed_s, dwell_planned_s)
        if phase is not None and phase != self._phase:
            self._enter_phase(phase)

    def _at_stop(self, stop_index: int) -> None:
        if isinstance(stop_index, bool) or not isinstance(stop_index, int) or stop_index < 0:
            raise ValueError(f"stop_index must be an integer >= 0, got {stop_index!r}")
        self._stop_index = stop_index
        if stop_index not in self._stops_seen:
            self._stops_seen.add(stop_index)
            for event in [e for e in self._stop_waiting if e.trigger.at_stop == stop_index]:
                self._stop_waiting.remove(event)
                self._arm_stop(self._sid_of(event), event)

    def _dwelt(self, stop_index: int, dwell_elapsed_s: float, dwell_planned_s: float | None) -> None:
        seen, planned = self._dwell_seen.get(stop_index, (0.0, None))
        self._dwell_seen[stop_index] = (
            max(seen, float(dwell_elapsed_s)), planned if dwell_planned_s is None else float(dwell_planned_s))
        for event in list(self._dwell_waiting):
            trig = event.trigger
            if trig.at_stop != stop_index:
                continue
            due = trig.dwell_threshold_s(dwell_planned_s)
            # a dry run lands its tick on the threshold: allow the clock's float rounding
            if due is None or dwell_elapsed_s < due - _DWELL_EPS_S:
                continue
            if trig.at_dwell_frac is not None and not dwell_elapsed_s > 0:
                continue  # a fraction of a dwell fires in the dwell, never on the way there
            self._dwell_waiting.remove(event)
            self._once(self._sid_of(event), event)()

    def _enter_phase(self, phase: str) -> None:
        now = self._world.t_s
        if self._phase is not None:
            count, longest = self._phase_seen.get(self._phase, (0, 0.0))
            self._phase_seen[self._phase] = (count, max(longest, now - self._phase_since_s))
        count, longest = self._phase_seen.get(phase, (0, 0.0))
        self._phase_seen[phase] = (count + 1, longest)
        self._phase_since_s = now
        self._phase = phase
        self._phase_gen += 1
        gen = self._phase_gen
        for event in list(self._phase_waiting):
            if event.trigger.at_phase != phase:
                continue
            sid = self._sid_of(event)
            if (sid, event.index) in self._done:
                continue
            if event.trigger.after_s is None:
                self._once(sid, event)()
            else:
                self._world._schedule(self._world.t_s + event.trigger.after_s, self._phase_action(sid, event, gen))

    # ------------------------------------------------------------------ what happened
    def pending(self) -> list[Event]:
        """Scenario events that have not fired (yet)."""
        return [ev for sid, ev in self._scenarios if (sid, ev.index) not in self._done]

    def dwell_triggers_s(self, stop_index: int, planned_s: float | None) -> list[float]:
        """See :meth:`SimWorld.dwell_triggers_s`."""
        out = []
        for event in self._dwell_waiting:
            if event.trigger.at_stop == stop_index:
                due = event.trigger.dwell_threshold_s(planned_s)
                if due is not None:
                    out.append(due)
        return out

    def unfired(self) -> list[tuple[Event, str]]:
        """See :meth:`SimWorld.unfired`."""
        out = []
        n_stops = None if self._stops_xy is None else len(self._stops_xy)
        for sid, ev in self._scenarios:
            key = (sid, ev.index)
            if key in self._no_effect:
                out.append((ev, self._no_effect[key]))
            elif key not in self._done:
                out.append((ev, self._why_not(ev, n_stops)))
        return out

    def _why_not(self, event: Event, n_stops: int | None) -> str:
        trig = event.trigger
        if trig.at_s is not None:
            return f"due at {trig.at_s:g} s, the world ended at {self._world.t_s - self._world.t0_s:.0f} s"
        if trig.at_stop is not None:
            k = trig.at_stop
            if k not in self._stops_seen:
                if n_stops is not None and k >= n_stops:
                    return f"the plan has {n_stops} stops (0..{n_stops - 1}), no stop {k}"
                return f"the mission never worked on stop {k}"
            if trig.on_dwell:
                seen, planned = self._dwell_seen.get(k, (0.0, None))
                due = trig.dwell_threshold_s(planned)
                if due is None:
                    return f"the mission never reported stop {k}'s planned dwell (at_dwell_frac needs it)"
                if planned is not None and due >= planned:
                    return (f"stop {k} has {planned:.1f} s of dwell planned, the trigger needs {due:.1f} s"
                            " (at_dwell_frac fires on any plan)")
                return f"stop {k}'s dwell never reached {due:.1f} s (at most {seen:.1f} s reported)"
            return f"stop {k} was left before {trig.after_s:g} s"
        phase = trig.at_phase
        count, longest = self._phase_seen.get(phase or "", (0, 0.0))
        if phase == self._phase:
            longest = max(longest, self._world.t_s - self._phase_since_s)
        if count == 0:
            phases = ", ".join(sorted(self._phase_seen)) or "none"
            return f"the mission never entered phase {phase!r} (phases seen: {phases})"
        return f"phase {phase!r} was entered {count} time(s), never for {trig.after_s:g} s (at most {longest:.1f} s)"

    # ------------------------------------------------------------------ effects
    def _apply(self, event: Event, source: str) -> None:
        w = self._world
        kind = event.kind
        dur = event.duration_s
        if kind in _INPUT_EVENTS:
            self._apply_input(event, source)
        elif kind == "block":
            self._apply_block(event, source)
        elif kind == "unblock":
            w._remove_block_now(event.name, source)
        elif kind in ("driver_silent", "driver_unplug"):
            if event.role is None:
                raise RuntimeError("a driver event without a role (the scenario loader requires it)")
            state = LinkState.SILENT if kind == "driver_silent" else LinkState.UNPLUGGED
            w._set_link_now(event.role, state, dur, source)
        elif kind == "battery_set":
            if event.fraction is None:
                raise RuntimeError("a battery_set event without a fraction (the scenario loader requires it)")
            w._set_battery_now(event.fraction, source)
        elif kind == "localisation_jump":
            w._jump_now(event.dx_m or 0.0, event.dy_m or 0.0, event.dyaw_rad or 0.0, dur, event.describe(), source)
        else:  # pragma: no cover - parse_scenario admits only the kinds above
            raise DriverError(f"sim: unknown event kind {kind!r}")

    def _apply_input(self, event: Event, source: str) -> None:
        w = self._world
        kind = event.kind
        name, value = _INPUT_EVENTS[kind]
        w._set_input_now(name, value)
        w._record(kind, event.describe(), source)
        if event.duration_s is not None:
            undo = _UNDO[kind]

            def end() -> None:
                w._set_input_now(name, not value)
                w._record(undo, f"end of {event.label}", source)

            w._schedule(w.t_s + event.duration_s, end)

    def _apply_block(self, event: Event, source: str) -> None:
        w = self._world
        if event.radius_m is None or event.name is None:
            raise RuntimeError("a block event without radius_m or name (the scenario loader requires them)")
        if event.stop is not None:
            if self._stops_xy is None:
                self._stop_blocks.append(event)
                w._record("block_deferred", f"{event.describe()}: waits for the mission's stops", source)
                return
            if event.stop >= len(self._stops_xy):
                w._record("block_skipped", f"{event.describe()}: the plan has {len(self._stops_xy)} stops", source)
                for sid, ev in self._scenarios:
                    if ev is event:
                        self._no_effect[(sid, event.index)] = (
                            f"names stop {event.stop}, the plan has {len(self._stops_xy)} stops")
                log.warning("sim: %s names stop %d but the plan has %d", event.label, event.stop, len(self._stops_xy))
                return
            x, y = (float(v) for v in self._stops_xy[event.stop])
        else:
            if event.x_m is None or event.y_m is None:
                raise RuntimeError("a block event with neither stop nor x_m, y_m (the loader requires one)")
            x, y = event.x_m, event.y_m
        w._add_block_now(x, y, event.radius_m, event.name, source)
        if event.duration_s is not None:
            block_name = event.name
            w._schedule(w.t_s + event.duration_s, lambda: w._remove_block_now(block_name, f"end of {event.label}"))
