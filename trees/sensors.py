"""Sensors and driver health -> blackboard, and the hazard rule.

:class:`ReadSensors` is the first child of the root Parallel, so it runs first in
every tick. It polls every driver, writes what it read to the blackboard, decides the
hazards, and when there is one it switches the lamp off and stops the motors *itself,
in this same tick*, before any other behaviour runs (the safety guard branch then
holds the mission).

Blackboard keys (all under ``/``):

* ``safety`` [w] :class:`~drivers.base.SafetyReading`
* ``battery`` [w] :class:`~drivers.base.BatteryReading` or None
* ``health`` [w] list of :class:`~drivers.base.HealthReport`
* ``lamp_state`` [w] :class:`~drivers.base.LampState`
* ``hazards`` [w] list of str (empty when the room is safe to irradiate)
* ``battery_low`` [w] bool
* ``abort`` [w] bool (an operator asked to abort)
* ``finished`` [w] bool (the mission has its outcome: nothing may start again)
"""

from __future__ import annotations

import logging

import py_trees
from py_trees.common import Access, Status

from drivers.base import BatteryReading, HealthReport, LampState, SafetyReading
from trees.context import MissionContext, SafetyPolicy

log = logging.getLogger(__name__)

KEYS = ("safety", "battery", "health", "lamp_state", "hazards", "battery_low", "abort", "finished")


def hazards_of(
    reading: SafetyReading,
    health: list[HealthReport],
    lamp_commanded: LampState,
    lamp_state: LampState,
    *,
    now_s: float,
    max_input_age_s: float,
    paused: bool = False,
    cooldown_until_s: float = float("-inf"),
) -> list[str]:
    """Every reason the lamp must be off now (empty list: none). Pure function."""
    out: list[str] = []
    if reading.estop_pressed is None:
        out.append("e-stop state unknown")
    elif reading.estop_pressed:
        out.append("e-stop pressed")
    if reading.door_closed is None:
        out.append("door state unknown")
    elif not reading.door_closed:
        out.append("door open")
    if reading.motion is None:
        out.append("motion sensor state unknown")
    elif reading.motion:
        out.append("motion detected")
    for label, t in (
        ("door", reading.door_read_s),
        ("motion", reading.motion_read_s),
        ("e-stop", reading.estop_read_s),
    ):
        if t is not None and now_s - t > max_input_age_s:
            out.append(f"{label} input stale ({now_s - t:.2f} s old)")
    for report in health:
        if not report.ok:
            out.append(f"driver {report.name} {report.state.value}: {report.reason}".rstrip(": "))
    if lamp_commanded is LampState.OFF and lamp_state is LampState.ON:
        out.append("lamp reads ON while commanded OFF")
    if paused:
        out.append("paused by operator")
    if now_s < cooldown_until_s:
        out.append(f"lamp cool-down after the maximum on-time ({cooldown_until_s - now_s:.0f} s left)")
    return out


def battery_is_low(reading: BatteryReading | None, policy: SafetyPolicy) -> bool:
    return reading is not None and reading.fraction is not None and reading.fraction <= policy.battery_low_fraction


def lamp_confirmed_on(ctx: MissionContext) -> bool:
    """The lamp is on as far as the dose accounting may believe."""
    lamp = ctx.drivers.lamp
    state = lamp.state()
    if state is LampState.ON:
        return True
    return (
        state is LampState.UNKNOWN
        and ctx.policy.credit_unconfirmed
        and lamp.commanded() is LampState.ON
        and lamp.health().ok
    )


class ReadSensors(py_trees.behaviour.Behaviour):
    """Poll drivers, publish readings and hazards; lamp off + stop at once on a hazard.

    Always RUNNING. Also accounts lamp-on time (driving / warming) on the clock.
    """

    def __init__(self, ctx: MissionContext, name: str = "Sensors") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.bb = self.attach_blackboard_client(name=name)
        for key in KEYS:
            self.bb.register_key(key=key, access=Access.WRITE)
        self._last_s: float | None = None
        self._had_hazard = False
        self._lost_reported = False

    def initialise(self) -> None:
        self._last_s = self.ctx.clock.now()

    def update(self) -> Status:
        ctx = self.ctx
        now = ctx.clock.now()
        # Lamp-on time over the interval that just ended, from the state the previous
        # tick left behind (the tree changes the lamp only inside ticks; reading it
        # before this tick's poll counts the interval after a lamp-on, not before it).
        if self._last_s is not None and lamp_confirmed_on(ctx):
            ctx.progress.add_lamp_time(now - self._last_s, driving=ctx.driving, warming=ctx.warming)
        self._last_s = now
        # A lost lamp is a hazard for one tick (then arming starts over): forget it once
        # it was reported and the tree has let go of the lamp.
        if self._lost_reported and not ctx.lamp_held:
            ctx.lamp_lost = None
        self._lost_reported = False
        # The lamp was switched off behind the tree's back (watchdog, device reset)?
        if ctx.lamp_held and ctx.drivers.lamp.commanded() is not LampState.ON and ctx.lamp_lost is None:
            ctx.lamp_lost = "lamp switched off outside the mission tree (watchdog or device reset)"
            ctx.progress.event("lamp_lost", t_s=now, reason=ctx.lamp_lost)
        ctx.operator.drain()
        for driver in ctx.drivers.all():
            driver.poll()
        reading = ctx.drivers.safety.read()
        battery = ctx.drivers.battery.read() if ctx.drivers.battery is not None else None
        health = [d.health() for d in ctx.drivers.all()]
        lamp_state = ctx.drivers.lamp.state()
        max_age = ctx.policy.stale_periods * ctx.drivers.safety.period_s
        hazards = hazards_of(
            reading,
            health,
            ctx.drivers.lamp.commanded(),
            lamp_state,
            now_s=now,
            max_input_age_s=max_age,
            paused=ctx.operator.paused,
            cooldown_until_s=ctx.cooldown_until_s,
        )
        if ctx.lamp_lost is not None:
            hazards.append(ctx.lamp_lost)
            self._lost_reported = True

        if hazards:
            # Same tick, before anything else runs: lamp off, motors stopped.
            lamp_was_commanded = ctx.drivers.lamp.commanded() is LampState.ON
            ctx.drivers.safe_state()
            if not self._had_hazard or lamp_was_commanded:
                ctx.note(f"hazard: {'; '.join(hazards)}" + (" - lamp OFF" if lamp_was_commanded else ""))
            self.feedback_message = "; ".join(hazards)
        else:
            self.feedback_message = "clear"
        self._had_hazard = bool(hazards)

        self.bb.safety = reading
        self.bb.battery = battery
        self.bb.health = health
        self.bb.lamp_state = lamp_state
        self.bb.hazards = hazards
        self.bb.battery_low = battery_is_low(battery, ctx.policy)
        self.bb.abort = ctx.operator.abort_requested
        self.bb.finished = ctx.progress.outcome is not None
        return Status.RUNNING
