"""Arming, in a fixed order: preflight -> room clear for the clear time -> confirmation ->
warning countdown. Only a completed countdown issues the arming token that lets
:class:`~trees.lamp.KeepLampOn` switch the lamp on; any hazard withdraws it (the
guard pre-empts the mission, and the next pass arms from the start again).
"""

from __future__ import annotations

import logging
import math

import py_trees
from py_trees.common import Access, Status

from trees.context import MissionContext
from trees.lamp import LampInterlock
from trees.progress import Outcome

log = logging.getLogger(__name__)


def _owed_plan_s(ctx: MissionContext) -> float:
    """Dwell still owed at the plan's own stops (not the compensation pass's)."""
    return sum(s.remaining_s for s in ctx.progress.stops
               if s.status.value in ("pending", "active") and not s.compensation)


def _overhead_s(ctx: MissionContext) -> float:
    """Powered seconds the rest of the mission needs besides dwell (warm-up, travel)."""
    travel_s = float(ctx.plan.extra.get("travel_s", 0.0)) if ctx.plan is not None else 0.0
    return ctx.policy.warmup_s + travel_s


def _remaining_energy_fraction(ctx: MissionContext) -> float:
    """Battery fraction the rest of the plan needs (dwell owed + travel estimate).

    The compensation pass's extra stops are not counted: their dwell is bounded by the
    battery's reach when it is planned (:func:`battery_reach_s`), and what the battery
    cannot give of it ends at the battery guard (lamp off, dock, partial), never in a
    preflight abort of the mission's own making (issue 13)."""
    energy_wh = (_owed_plan_s(ctx) + _overhead_s(ctx)) * ctx.policy.robot_draw_w / 3600.0
    return energy_wh / ctx.policy.battery_wh


def battery_reach_s(ctx: MissionContext, fraction: float) -> float:
    """Dwell (s) a battery at ``fraction`` can still give above the reserve, after what
    the rest of the plan needs (the preflight's own accounting)."""
    policy = ctx.policy
    if policy.robot_draw_w <= 0:
        return math.inf
    spare = fraction - policy.battery_reserve_fraction - _remaining_energy_fraction(ctx)
    return max(0.0, spare * policy.battery_wh * 3600.0 / policy.robot_draw_w)


class Preflight(py_trees.behaviour.Behaviour):
    """Checks that do not clear by waiting: battery enough for the plan, lamp hours.

    Hazards (door, motion, e-stop, driver health) are the guard's business and block
    the mission before it gets here. FAILURE ends the mission (recorded as the outcome).

    Blackboard: ``battery`` [r], ``health`` [r].
    """

    def __init__(self, ctx: MissionContext, name: str = "Preflight") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="battery", access=Access.READ)
        self.bb.register_key(key="health", access=Access.READ)

    def initialise(self) -> None:
        self.ctx.progress.set_phase("preflight", self.ctx.clock.now())

    def update(self) -> Status:
        ctx = self.ctx
        now = ctx.clock.now()
        unhealthy = [h for h in self.bb.health if not h.ok]
        if unhealthy:
            self.feedback_message = f"waiting for {unhealthy[0].name}: {unhealthy[0].reason}"
            return Status.RUNNING
        hours = ctx.drivers.lamp.lamp_hours
        if hours >= ctx.policy.hours_limit:
            return self._fail(now, f"lamp hours {hours:.1f} at or over the limit {ctx.policy.hours_limit:.0f}")
        battery = self.bb.battery
        if battery is not None and battery.fraction is not None:
            need = _remaining_energy_fraction(ctx) + ctx.policy.battery_reserve_fraction
            if battery.fraction < need:
                return self._fail(
                    now,
                    f"battery {battery.fraction:.0%} is less than the {need:.0%} the rest of the plan needs"
                    f" (with {ctx.policy.battery_reserve_fraction:.0%} reserve)",
                )
        self.feedback_message = "ok"
        return Status.SUCCESS

    def _fail(self, now: float, reason: str) -> Status:
        self.feedback_message = reason
        self.ctx.note(f"preflight refused: {reason}")
        self.ctx.progress.finish(Outcome.ABORTED.text(f"preflight: {reason}"), now)
        return Status.FAILURE


class ClearTime(py_trees.behaviour.Behaviour):
    """The room has been hazard-free (no motion, door shut, e-stop released) for the
    clear time, measured from the last tick a hazard was seen.

    Blackboard: ``hazards`` [r].
    """

    def __init__(self, ctx: MissionContext, name: str = "Clear time") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="hazards", access=Access.READ)
        self._clear_since_s: float | None = None

    def initialise(self) -> None:
        self._clear_since_s = self.ctx.clock.now()
        self.ctx.progress.set_phase("clear_time", self._clear_since_s)

    def update(self) -> Status:
        now = self.ctx.clock.now()
        if self.bb.hazards:
            self._clear_since_s = now
        if self._clear_since_s is None:
            raise RuntimeError("no clear-time start (initialise sets it)")
        left = self.ctx.policy.clear_time_s - (now - self._clear_since_s)
        if left <= 0:
            return Status.SUCCESS
        self.ctx.wakeups.at(now + left)
        self.feedback_message = f"room must stay clear {left:.0f} s more"
        return Status.RUNNING


class Confirm(py_trees.behaviour.Behaviour):
    """The operator confirms the room is clear and the door shut (console), or the
    unattended policy does (headless, only where the mission config allows it)."""

    def __init__(self, ctx: MissionContext, name: str = "Confirm") -> None:
        super().__init__(name)
        self.ctx = ctx

    def initialise(self) -> None:
        self.ctx.operator.awaiting_confirmation = True
        self.ctx.progress.set_phase("confirm", self.ctx.clock.now())
        if not self.ctx.operator.unattended:
            self.ctx.note("waiting for the operator to confirm the room is clear")

    def update(self) -> Status:
        if self.ctx.operator.take_confirmation():
            how = "unattended policy" if self.ctx.operator.unattended else "operator"
            self.ctx.progress.event("confirmed", t_s=self.ctx.clock.now(), by=how)
            self.feedback_message = f"confirmed by {how}"
            return Status.SUCCESS
        self.feedback_message = "waiting for confirmation"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        self.ctx.operator.end_awaiting()


class Countdown(py_trees.behaviour.Behaviour):
    """Warning countdown with the beacon on; a hazard restarts it (the guard pre-empts
    it, and re-arming starts over). On completion it issues the arming token."""

    def __init__(self, ctx: MissionContext, interlock: LampInterlock, name: str = "Countdown") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.interlock = interlock
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="hazards", access=Access.READ)
        self._start_s = 0.0

    def initialise(self) -> None:
        self._start_s = self.ctx.clock.now()
        self.ctx.progress.set_phase("countdown", self._start_s)
        self.ctx.drivers.set_beacon(True)
        self.ctx.note(f"warning countdown {self.ctx.policy.countdown_s:.0f} s")

    def update(self) -> Status:
        now = self.ctx.clock.now()
        if self.bb.hazards:  # defensive: the guard normally pre-empts first
            self._start_s = now
            self.interlock.disarm("hazard during countdown")
            return Status.RUNNING
        left = self.ctx.policy.countdown_s - (now - self._start_s)
        if left <= 0:
            self.interlock.arm()
            return Status.SUCCESS
        self.ctx.wakeups.at(now + left)
        self.feedback_message = f"{left:.0f} s"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status is not Status.SUCCESS:
            self.ctx.drivers.set_beacon(False)
