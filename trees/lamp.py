"""Lamp control behaviours.

The lamp is switched on in exactly one place, :class:`KeepLampOn.initialise`, and only
when the interlock allows it: no hazard on the blackboard, the arming token issued by
this mission pass's :class:`~trees.arming.Countdown` (arming done in order), and no
cool-down pending. It is switched off in that behaviour's ``terminate`` whatever the
outcome (success, failure, or pre-emption by a guard), by :class:`LampOff`, by the
sensors behaviour on any hazard, by the tick wrapper on any exception, by the signal
handlers and exit hooks of the runner, and by the watchdog thread when ticks stall.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import py_trees
from py_trees.common import Access, Status

from drivers.base import LampState
from drivers.errors import DriverError
from trees.context import MissionContext
from trees.sensors import lamp_confirmed_on

log = logging.getLogger(__name__)


class LampInterlock:
    """The one gate for switching the lamp on; also owns the arming token."""

    def __init__(self, ctx: MissionContext) -> None:
        self.ctx = ctx
        self.armed = False

    def arm(self) -> None:
        self.armed = True
        self.ctx.progress.event("armed", t_s=self.ctx.clock.now())

    def disarm(self, reason: str) -> None:
        if self.armed:
            self.armed = False
            self.ctx.progress.event("disarmed", t_s=self.ctx.clock.now(), reason=reason)

    def refusal(self, hazards: list[str]) -> str | None:
        """Why the lamp may not go on now (None: it may)."""
        if hazards:
            return "hazard: " + "; ".join(hazards)
        if not self.armed:
            return "not armed"
        if self.ctx.clock.now() < self.ctx.cooldown_until_s:
            return "lamp cooling down"
        for driver in self.ctx.drivers.all():
            report = driver.health()
            if not report.ok:
                return f"driver {report.name} {report.state.value}"
        return None


class KeepLampOn(py_trees.decorators.Decorator):
    """Lamp on for the whole of its child (warm-up, tour, compensation).

    Blackboard: ``hazards`` [r].
    """

    def __init__(self, ctx: MissionContext, interlock: LampInterlock, child: py_trees.behaviour.Behaviour,
                 name: str = "Lamp on") -> None:
        super().__init__(name=name, child=child)
        self.ctx = ctx
        self.interlock = interlock
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="hazards", access=Access.READ)
        self._on_since_s: float | None = None
        self._refused: str | None = None

    def initialise(self) -> None:
        self._on_since_s = None
        self._refused = self.interlock.refusal(list(self.bb.hazards))
        if self._refused is not None:
            self.feedback_message = f"refused: {self._refused}"
            return
        try:
            self.ctx.drivers.lamp.on()
        except DriverError as err:
            self._refused = f"lamp on failed: {err}"
            self.ctx.drivers.safe_state()
            self.feedback_message = self._refused
            return
        self._on_since_s = self.ctx.clock.now()
        self.ctx.lamp_held = True
        self.interlock.armed = False  # one arming, one lamp-on
        self.ctx.progress.event("lamp_on", t_s=self._on_since_s)
        self.ctx.note("lamp ON")
        self.ctx.drivers.set_beacon(True)

    def tick(self) -> Iterator[py_trees.behaviour.Behaviour]:
        # Do not tick the child when the lamp could not be switched on. A refusal (or a
        # failed lamp-on) is not the mission's failure: it becomes a hazard in the next
        # tick (ctx.lamp_lost), the guard holds the robot, and arming starts over.
        if self.status != Status.RUNNING:
            self.initialise()
        if self._refused is not None:
            if self.ctx.lamp_lost is None:
                self.ctx.lamp_lost = f"lamp not switched on: {self._refused}"
                self.ctx.progress.event("lamp_refused", t_s=self.ctx.clock.now(), reason=self._refused)
                self.ctx.note(self.ctx.lamp_lost)
            self.status = Status.RUNNING
            yield self
            return
        self.status = Status.RUNNING  # so Decorator.tick does not initialise again
        # The maximum on-time is enforced before the child runs, so a dwell ticking in
        # this same tick already sees the lamp off (and credits nothing after it).
        self._enforce_max_on_time()
        yield from super().tick()

    def _enforce_max_on_time(self) -> None:
        if self._on_since_s is None:
            return
        now = self.ctx.clock.now()
        on_for = now - self._on_since_s
        limit = self.ctx.policy.max_continuous_on_s
        if on_for < limit:
            return
        self.ctx.drivers.lamp.off()
        self.ctx.lamp_held = False
        self.ctx.cooldown_until_s = now + self.ctx.policy.cooldown_s
        self.ctx.progress.event("lamp_max_on_time", t_s=now, on_s=on_for)
        self.ctx.note(f"lamp OFF: maximum continuous on-time {limit:.0f} s reached; cooling down")
        self._on_since_s = None
        self.ctx.drivers.set_beacon(False)

    def update(self) -> Status:
        child = self.decorated.status
        if child in (Status.SUCCESS, Status.FAILURE):
            return child
        if self._on_since_s is None:
            # switched off at the maximum on-time: the cool-down hazard pre-empts next tick
            self.feedback_message = "off: maximum on-time reached, cooling down"
            return Status.RUNNING
        now = self.ctx.clock.now()
        on_for = now - self._on_since_s
        self.ctx.wakeups.at(self._on_since_s + self.ctx.policy.max_continuous_on_s)
        self.feedback_message = f"on for {on_for:.0f} s"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        lamp = self.ctx.drivers.lamp
        was_on = self._on_since_s is not None
        try:
            lamp.off()
        except DriverError as err:  # one line: the safe state below counts its repeats
            log.error("lamp off failed in terminate (%s: %s); forcing safe state", type(err).__name__, err)
            log.debug("lamp off failed in terminate", exc_info=True)
            self.ctx.drivers.safe_state()
        self.ctx.lamp_held = False
        self.ctx.warming = False
        self.ctx.drivers.set_beacon(False)
        if was_on:
            self.ctx.progress.event("lamp_off", t_s=self.ctx.clock.now(), status=new_status.value)
            self.ctx.note(f"lamp OFF ({new_status.value.lower()})")
        self._on_since_s = None


class WarmUp(py_trees.behaviour.Behaviour):
    """Wait until the lamp has been confirmed on for the warm-up time (no dose credit)."""

    def __init__(self, ctx: MissionContext, name: str = "Warm-up") -> None:
        super().__init__(name)
        self.ctx = ctx
        self._since_s: float | None = None

    def initialise(self) -> None:
        self._since_s = None
        self.ctx.warming = True
        self.ctx.progress.set_phase("warmup", self.ctx.clock.now())

    def update(self) -> Status:
        now = self.ctx.clock.now()
        if not lamp_confirmed_on(self.ctx):
            self._since_s = None
            self.feedback_message = f"waiting for the lamp to read ON ({self.ctx.drivers.lamp.state().value})"
            return Status.RUNNING
        if self._since_s is None:
            self._since_s = now
        left = self.ctx.policy.warmup_s - (now - self._since_s)
        if left <= 0:
            self.ctx.warming = False
            return Status.SUCCESS
        self.ctx.wakeups.at(now + left)
        self.feedback_message = f"{left:.0f} s left"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        self.ctx.warming = False


class LampOff(py_trees.behaviour.Behaviour):
    """Switch the lamp off (and check it reads back OFF where it can)."""

    def __init__(self, ctx: MissionContext, name: str = "Lamp off") -> None:
        super().__init__(name)
        self.ctx = ctx

    def update(self) -> Status:
        lamp = self.ctx.drivers.lamp
        lamp.off()
        state = lamp.state()
        if state is LampState.ON:
            self.feedback_message = "lamp still reads ON"
            return Status.RUNNING
        self.feedback_message = f"lamp {state.value}"
        return Status.SUCCESS
