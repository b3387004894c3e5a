"""Guards: the higher-priority branches of the root Selector (memory=False).

Each guard is a Sequence[condition, action]: the condition reads the blackboard and
fails when the guard does not apply, so the Selector falls through to the mission.
When a guard applies, the Selector pre-empts the mission branch (its running
behaviours' ``terminate`` switches the lamp off and stops the motors) and the
guard's action holds the robot safe.
"""

from __future__ import annotations

import logging
import math

import py_trees
from py_trees.common import Access, Status

from trees.context import MissionContext
from trees.lamp import LampInterlock
from trees.progress import Outcome
from trees.tour import ReturnHome

log = logging.getLogger(__name__)


class BlackboardFlag(py_trees.behaviour.Behaviour):
    """SUCCESS when a blackboard key is truthy (a non-empty list, True), else FAILURE."""

    def __init__(self, key: str, name: str) -> None:
        super().__init__(name)
        self.key = key
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key=key, access=Access.READ)

    def update(self) -> Status:
        value = self.bb.get(self.key)
        self.feedback_message = str(value) if value else "no"
        return Status.SUCCESS if value else Status.FAILURE


class HoldSafe(py_trees.behaviour.Behaviour):
    """Lamp off, motors stopped, arming withdrawn; RUNNING while the hazard lasts.

    Records the interruption (with its cause) on the mission progress; after
    ``max_hold_s`` of continuous hazard the mission is aborted for safety.

    Blackboard: ``hazards`` [r].
    """

    def __init__(self, ctx: MissionContext, interlock: LampInterlock, *, max_hold_s: float = math.inf,
                 name: str = "Hold safe") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.interlock = interlock
        self.max_hold_s = max_hold_s
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="hazards", access=Access.READ)
        self.bb.register_key(key="abort", access=Access.READ)
        self._since_s = 0.0

    def initialise(self) -> None:
        self._since_s = self.ctx.clock.now()
        self.ctx.drivers.safe_state()
        self.interlock.disarm("hazard")
        if self.ctx.progress.phase not in ("start", "finished"):
            self.ctx.progress.interrupt("; ".join(self.bb.hazards), self._since_s, self.ctx.at_stop)

    def update(self) -> Status:
        self.ctx.drivers.safe_state()
        now = self.ctx.clock.now()
        self.feedback_message = "; ".join(self.bb.hazards)
        # Never FAILURE: falling through to the mission under a hazard is not an option.
        # Ending the run sets the outcome; the runner stops the loop on it.
        if self.bb.abort:
            # An abort under a hazard ends the run where the robot stands (lamp off).
            if self.ctx.progress.outcome is None:
                self.ctx.progress.finish(Outcome.ABORTED.text("by operator", sep=" "), now)
            return Status.RUNNING
        if now - self._since_s > self.max_hold_s:
            reason = f"hazard did not clear within {self.max_hold_s:.0f} s: {self.feedback_message}"
            if self.ctx.progress.outcome is None:
                self.ctx.note(f"abort: {reason}")
                self.ctx.progress.finish(Outcome.ABORTED.text(f"for safety: {reason}", sep=" "), now)
            return Status.RUNNING
        self.ctx.wakeups.at(self._since_s + self.max_hold_s + 1e-6)
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        self.ctx.progress.clear_interruption(self.ctx.clock.now())


def GoToDock(ctx: MissionContext, outcome: str, name: str) -> py_trees.behaviour.Behaviour:  # noqa: N802 - a subtree factory, named like a behaviour
    """Lamp off, drive to the dock (or the start pose), end the mission with ``outcome``."""
    return ReturnHome(ctx, name, outcome=outcome, phase="dock")


class Idle(py_trees.behaviour.Behaviour):
    """The last resort: lamp off, motors stopped, RUNNING. Marks an ended mission that
    failed without an outcome as aborted."""

    def __init__(self, ctx: MissionContext, name: str = "Idle") -> None:
        super().__init__(name)
        self.ctx = ctx

    def update(self) -> Status:
        self.ctx.drivers.safe_state()
        if self.ctx.progress.outcome is None:
            self.ctx.progress.finish(Outcome.ABORTED.text("the mission failed"), self.ctx.clock.now())
        self.feedback_message = self.ctx.progress.outcome or "idle"
        return Status.RUNNING


def safety_guard(ctx: MissionContext, interlock: LampInterlock, *, max_hold_s: float) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(
        "Safety guard",
        memory=False,
        children=[BlackboardFlag("hazards", "Hazard?"), HoldSafe(ctx, interlock, max_hold_s=max_hold_s)],
    )


def finished_guard(ctx: MissionContext) -> py_trees.behaviour.Behaviour:
    """Once the mission has its outcome nothing starts again (a tick after the end
    must not re-arm and light the lamp): lamp off, stopped, idle."""
    return py_trees.composites.Sequence(
        "Finished guard",
        memory=False,
        children=[BlackboardFlag("finished", "Finished?"), Idle(ctx, name="Finished: idle")],
    )


def battery_guard(ctx: MissionContext) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(
        "Battery guard",
        memory=False,
        children=[
            BlackboardFlag("battery_low", "Battery low?"),
            GoToDock(ctx, Outcome.PARTIAL.text("battery low, returned to dock"), "Battery low: lamp off, dock"),
        ],
    )


def abort_guard(ctx: MissionContext) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(
        "Abort guard",
        memory=False,
        children=[
            BlackboardFlag("abort", "Abort?"),
            GoToDock(ctx, Outcome.ABORTED.text("by operator", sep=" "), "Abort: lamp off, return"),
        ],
    )
