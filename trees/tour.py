"""The tour: for each stop still owed dose, navigate there (with bounded recovery) and
dwell; then a compensation pass for what skipped stops left under-dosed.

Progress lives in :class:`~trees.progress.MissionProgress`, not in the tree's memory:
after any pre-emption (a hazard) the tour picks up at the first stop still owed dose,
with its remaining dwell exact.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from drivers.base import NavState
from trees.arming import battery_reach_s
from trees.context import MissionContext, MissionPlan
from trees.progress import DWELL_EPS_S, Outcome, StopProgress, StopStatus
from trees.sensors import lamp_confirmed_on

log = logging.getLogger(__name__)

#: Back off this far along the reverse of the way in before a re-approach.
BACK_OFF_M = 0.3
#: A navigation failure marks a disc this far ahead of the stopped robot, of this
#: radius (robot centre excluded), as blocked: later paths go around it
#: (``MissionContext.avoid_discs``, honoured by the runner's path planner).
BLOCKED_AHEAD_M = 0.65
BLOCKED_RADIUS_M = 0.5
#: During a dwell the robot's map pose is journalled at lamp-on, every this much
#: credited dwell, at the end and on interruption (issue 12, "as driven").
POSE_PERIOD_S = 10.0
#: ... and at once when it moved this far from the last record (a localisation jump).
POSE_MOVED_M = 0.02


def _pose_xy(ctx: MissionContext) -> tuple[float, float]:
    pose = ctx.drivers.drive.odometry()
    return (pose.x_m, pose.y_m)


class Navigate(py_trees.behaviour.Behaviour):
    """Drive to the next stop owed dose; recovery: back off and re-approach, then an
    alternative approach pose, ``nav_retries`` attempts in all; then skip the stop.

    SUCCESS when at the stop or when the stop was skipped (the tour goes on).
    """

    def __init__(self, ctx: MissionContext, name: str = "Navigate") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.pos: int | None = None
        self._target: tuple[float, float] | None = None
        self._backing_off = False
        self._started = False

    def initialise(self) -> None:
        self.pos = self.ctx.progress.next_stop()
        self._backing_off = False
        self._started = False
        if self.pos is None:
            return
        self.ctx.progress.set_phase("navigate", self.ctx.clock.now())
        stop = self.ctx.progress.stops[self.pos]
        self._target = (stop.x_m, stop.y_m)
        if self._at_target():
            return
        self._go(self._target)

    def _at_target(self, pose: tuple[float, float] | None = None) -> bool:
        """Within the arrival tolerance; ``pose`` (the navigator's own, fresher than the
        drive's last polled odometry) by default the drive's odometry."""
        if self._target is None:
            raise RuntimeError("no target stop (initialise sets it)")
        x, y = pose if pose is not None else _pose_xy(self.ctx)
        return math.hypot(x - self._target[0], y - self._target[1]) <= self.ctx.arrival_tolerance_m

    def _go(self, goal: tuple[float, float], *, path: np.ndarray | None = None) -> bool:
        nav = self.ctx.navigator
        if nav is None or self.ctx.path_to is None:
            return False
        if path is None:
            path = self.ctx.path_to(_pose_xy(self.ctx), goal)
        if path is None:
            return False
        nav.start(path)
        self._started = True
        self.ctx.driving = True
        self.ctx.at_stop = None
        return True

    def update(self) -> Status:
        ctx = self.ctx
        if self.pos is None:
            return Status.SUCCESS
        now = ctx.clock.now()
        if ctx.operator.take_skip():
            return self._skip(now, "skipped by operator")
        if not self._started:
            if self._at_target():
                return self._arrived()
            return self._failed(now, "no path to the stop")
        if ctx.navigator is None:
            raise RuntimeError("navigating without a navigator")
        status = ctx.navigator.update()
        if status.state is NavState.RUNNING:
            self.feedback_message = f"stop {self.pos}: {status.remaining_m:.1f} m to go"
            return Status.RUNNING
        ctx.driving = False
        if status.state is NavState.SUCCEEDED:
            if self._backing_off:
                self._backing_off = False
                if self._target is None:
                    raise RuntimeError("no target stop (initialise sets it)")
                if not self._go(self._target):
                    return self._failed(now, "no path to the stop after backing off")
                return Status.RUNNING
            if self._at_target((status.pose.x_m, status.pose.y_m)):
                return self._arrived()
            return self._failed(now, "navigator finished away from the stop")
        if self._started:
            # Something blocks the way where the robot stopped: plan around it from now on.
            pose = status.pose
            ahead = BLOCKED_AHEAD_M
            self.ctx.avoid_discs.append(
                (pose.x_m + ahead * math.cos(pose.yaw_rad), pose.y_m + ahead * math.sin(pose.yaw_rad), BLOCKED_RADIUS_M)
            )
        return self._failed(now, status.reason or "navigation failed")

    def _arrived(self) -> Status:
        self.ctx.driving = False
        self.ctx.at_stop = self.pos
        self.feedback_message = f"at stop {self.pos}"
        return Status.SUCCESS

    def _failed(self, now: float, reason: str) -> Status:
        if self.pos is None or self._target is None:
            raise RuntimeError("no stop (initialise sets it)")
        attempts = self.ctx.progress.attempt(self.pos, now, reason)
        self.ctx.note(f"stop {self.pos}: {reason} (attempt {attempts})")
        if attempts > self.ctx.nav_retries:
            return self._skip(now, f"unreachable after {attempts} attempts: {reason}")
        if attempts == self.ctx.nav_retries and self.ctx.nav_retries > 0:
            # last try: an alternative approach pose beside the stop
            alt = self._alternative_pose()
            if alt is not None and self._go(alt):
                return Status.RUNNING
        back = self._back_off_point()
        if back is not None and self._go(back, path=np.array([_pose_xy(self.ctx), back])):
            self._backing_off = True
            return Status.RUNNING
        if self._go(self._target):
            return Status.RUNNING
        return self._skip(now, f"unreachable: {reason}")

    def _back_off_point(self) -> tuple[float, float] | None:
        pose = self.ctx.drivers.drive.odometry()
        x = pose.x_m - BACK_OFF_M * math.cos(pose.yaw_rad)
        y = pose.y_m - BACK_OFF_M * math.sin(pose.yaw_rad)
        if self.ctx.path_to is None or self.ctx.path_to(_pose_xy(self.ctx), (x, y)) is None:
            return None
        return (x, y)

    def _alternative_pose(self) -> tuple[float, float] | None:
        """A point within the arrival tolerance of the stop, on the far side from the robot."""
        if self._target is None or self.ctx.path_to is None:
            raise RuntimeError("no target stop or no path planner")
        x, y = _pose_xy(self.ctx)
        tx, ty = self._target
        heading = math.atan2(ty - y, tx - x)
        r = 0.9 * self.ctx.arrival_tolerance_m
        for turn in (0.0, math.pi / 2, -math.pi / 2):
            cand = (tx + r * math.cos(heading + turn), ty + r * math.sin(heading + turn))
            if self.ctx.path_to((x, y), cand) is not None:
                return cand
        return None

    def _skip(self, now: float, reason: str) -> Status:
        if self.pos is None:
            raise RuntimeError("no stop (initialise sets it)")
        self.ctx.progress.skip_stop(self.pos, now, reason)
        self.ctx.note(f"stop {self.pos} skipped: {reason}")
        self.ctx.drivers.drive.stop()
        return Status.SUCCESS

    def terminate(self, new_status: Status) -> None:
        if self._started and new_status is not Status.SUCCESS and self.ctx.navigator is not None:
            self.ctx.navigator.cancel()
        self.ctx.driving = False
        self._started = False


class Dwell(py_trees.behaviour.Behaviour):
    """Count the stop's remaining dwell down while the lamp is confirmed on at it.

    Dwell is credited for an interval only when the lamp was confirmed on and the
    robot at the stop at its start; an interval cut short by a hazard (the sensors
    behaviour switched the lamp off in this tick, so ``terminate`` is called) is
    credited up to that instant. Remaining time is therefore exact across any number
    of interruptions.

    The robot's map pose (:meth:`~trees.context.MissionContext.map_pose`) is journalled
    (:meth:`~trees.progress.MissionProgress.record_pose`) when the lamp is confirmed on
    at the stop, every :data:`POSE_PERIOD_S` of credited dwell (a wake-up is set for
    it), as soon as it moved :data:`POSE_MOVED_M` from the last record, at the dwell's
    end and when the dwell is interrupted. The report splits the stop's dwell over
    these poses (:meth:`~trees.progress.StopProgress.dwell_poses`).
    """

    def __init__(self, ctx: MissionContext, name: str = "Dwell") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.pos: int | None = None
        self._last_s: float | None = None
        self._lit = False
        self._init_s = -math.inf
        self._lamp_on_at: tuple[float, float] | None = None
        self._gated: str | None = None

    def initialise(self) -> None:
        self.pos = self.ctx.progress.next_stop()
        self._last_s = self.ctx.clock.now()
        self._lit = self._ok()
        if self.pos is not None and self.ctx.at_stop == self.pos:
            self.ctx.progress.set_phase("dwell", self._last_s)
        self._init_s = self._last_s
        self._lamp_on_at = None
        if self._lit:
            self._record_pose(self._last_s, "lamp_on")

    def _ok(self) -> bool:
        return self.pos is not None and self.ctx.at_stop == self.pos and lamp_confirmed_on(self.ctx) \
            and not self.ctx.warming and self._trusted()

    def _trusted(self) -> bool:
        """The context's credit gate (localisation good enough for the plan) allows credit;
        each change is journalled (``credit_gate``) and noted."""
        gate = self.ctx.credit_gate
        reason = None if gate is None else gate()
        if reason != self._gated:
            now = self.ctx.clock.now()
            self.ctx.progress.event("credit_gate", t_s=now, stop=self.pos, reason=reason, credited=reason is None)
            self.ctx.note(f"stop {self.pos}: dwell not credited: {reason}" if reason is not None
                          else f"stop {self.pos}: dwell credited again")
            self._gated = reason
        return reason is None

    def _credit_to(self, now: float) -> None:
        # Nothing is credited for an interval in which the lamp was switched off
        # behind the tree's back (when is not known): conservative.
        if self.ctx.lamp_lost is not None:
            self._lit = False
        if self.pos is not None and self._lit and self._last_s is not None and now > self._last_s:
            durable = False
            self.ctx.progress.credit(self.pos, now - self._last_s, now, durable=durable)
        self._last_s = now

    def _record_pose(self, now: float, why: str) -> None:
        if self.pos is None:
            raise RuntimeError("no stop (initialise sets it)")
        if why == "lamp_on" and now <= self._init_s:
            # In the tick the robot arrived, the drive's odometry is from this tick's poll,
            # before the navigator's last step: the lamp-on pose is read in the next tick
            # (the robot stands) and stamped with this instant.
            self._lamp_on_at = (now, self.ctx.progress.stops[self.pos].delivered_s)
            self.ctx.wakeups.at(now + self.ctx.tick_period_s)
            return
        pose = self.ctx.map_pose()
        if self._lamp_on_at is not None:  # the lamp-on record owed since initialise comes first
            t_s, delivered_s = self._lamp_on_at
            self._lamp_on_at = None
            self.ctx.progress.record_pose(self.pos, t_s, pose.x_m, pose.y_m, pose.yaw_rad, "lamp_on",
                                          delivered_s=delivered_s)
            if why == "lamp_on":
                return
        self.ctx.progress.record_pose(self.pos, now, pose.x_m, pose.y_m, pose.yaw_rad, why)

    def _pose_due(self, now: float) -> str | None:
        """Why the pose must be journalled now while the dwell goes on (None: not due)."""
        if self.pos is None:
            raise RuntimeError("no stop (initialise sets it)")
        stop = self.ctx.progress.stops[self.pos]
        if not stop.poses:
            return "lamp_on"
        last = stop.poses[-1]
        pose = self.ctx.map_pose()
        if math.hypot(pose.x_m - last.x_m, pose.y_m - last.y_m) >= POSE_MOVED_M:
            return "moved"
        if stop.delivered_s >= last.delivered_s + POSE_PERIOD_S - DWELL_EPS_S:
            return "periodic"
        return None

    def update(self) -> Status:
        ctx = self.ctx
        if self.pos is None:
            return Status.SUCCESS
        stop = ctx.progress.stops[self.pos]
        if stop.status is StopStatus.SKIPPED or ctx.at_stop != self.pos:
            return Status.SUCCESS  # skipped, or drifted off: the tour re-navigates
        now = ctx.clock.now()
        was_lit = self._lit
        self._credit_to(now)
        if self._lamp_on_at is not None and now > self._init_s:
            self._record_pose(now, "lamp_on")
        if ctx.operator.take_skip():
            if was_lit:
                self._record_pose(now, "interrupted")
            ctx.progress.skip_stop(self.pos, now, "skipped by operator")
            ctx.note(f"stop {self.pos} skipped by the operator after {stop.delivered_s:.0f} s")
            self._lit = False
            return Status.SUCCESS
        self._lit = self._ok()
        if stop.remaining_s <= DWELL_EPS_S:
            if was_lit:
                self._record_pose(now, "end")
            ctx.progress.finish_stop(self.pos, now)
            ctx.note(f"stop {self.pos} done: {stop.delivered_s:.0f} s")
            return Status.SUCCESS
        if self._lit and not was_lit:
            self._record_pose(now, "lamp_on")
        elif was_lit and not self._lit:
            self._record_pose(now, "interrupted")
        elif self._lit and self._lamp_on_at is None:
            why = self._pose_due(now)
            if why is not None:
                self._record_pose(now, why)
        if self._lit:
            if self._lamp_on_at is not None:
                ctx.wakeups.at(now + ctx.tick_period_s)
            wake_s = stop.remaining_s
            if stop.poses:  # the next periodic pose (the first one waits for the tick above)
                next_pose_s = stop.poses[-1].delivered_s + POSE_PERIOD_S - stop.delivered_s
                wake_s = min(wake_s, max(next_pose_s, 0.0))
            if wake_s > 0:  # a wake-up "now" would let the dry-run clock jump past the others
                ctx.wakeups.at(now + wake_s)
            self.feedback_message = f"stop {self.pos}: {stop.remaining_s:.0f} s left"
        else:
            self.feedback_message = f"stop {self.pos}: paused ({ctx.drivers.lamp.state().value})"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status is Status.INVALID:
            was_lit = self._lit
            now = self.ctx.clock.now()
            self._credit_to(now)  # pre-empted: credit up to the lamp-off
            if was_lit and self.pos is not None and self.ctx.progress.stops[self.pos].status is StopStatus.ACTIVE:
                try:  # a record, not a safety action: it must not stop the other terminates
                    self._record_pose(now, "interrupted")
                except Exception:
                    log.exception("could not record the interruption pose of stop %s", self.pos)
        self._lit = False
        self._lamp_on_at = None


class ForEachStop(py_trees.decorators.Decorator):
    """Run the visit subtree once per stop still owed dose; SUCCESS when none is."""

    def __init__(self, ctx: MissionContext, child: py_trees.behaviour.Behaviour, name: str = "For each stop") -> None:
        super().__init__(name=name, child=child)
        self.ctx = ctx

    def tick(self) -> Iterator[py_trees.behaviour.Behaviour]:
        # One visit per stop still owed dose; when a visit ends, the next one (or the
        # end of the tour) starts in this same tick, so the lamp is not left on at a
        # finished stop until the next tick. Bounded: every finished visit leaves the
        # stop done or skipped.
        if self.status != Status.RUNNING:
            self.initialise()
        for _ in range(len(self.ctx.progress.stops) + 1):
            if self.ctx.progress.next_stop() is None:
                if self.decorated.status == Status.RUNNING:
                    self.decorated.stop(Status.INVALID)
                self.stop(Status.SUCCESS)
                self.status = Status.SUCCESS
                yield self
                return
            yield from self.decorated.tick()
            if self.decorated.status is not Status.SUCCESS:
                break
        new_status = self.update()
        if new_status != Status.RUNNING:
            self.stop(new_status)
        self.status = new_status
        yield self

    def update(self) -> Status:
        if self.decorated.status is Status.FAILURE:
            return Status.FAILURE
        pos = self.ctx.progress.next_stop()
        self.feedback_message = "all stops visited" if pos is None else f"next stop {pos}"
        return Status.RUNNING


def visit_stops(ctx: MissionContext, name: str = "Tour") -> py_trees.behaviour.Behaviour:
    visit = py_trees.composites.Sequence("Visit", memory=True, children=[Navigate(ctx), Dwell(ctx)])
    return ForEachStop(ctx, visit, name=name)


class Compensate(py_trees.behaviour.Behaviour):
    """After the tour: when stops were skipped or dwelt outside their disc
    (``ctx.position_error_m``), re-solve the dose over the stops that
    were reached, with the dose already delivered as credit, and append the extra
    dwell as new stops. Runs the solver in a worker thread (ticks do not block)."""

    def __init__(self, ctx: MissionContext, name: str = "Compensation plan") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.bb = self.attach_blackboard_client(name=name)
        self.bb.register_key(key="battery", access=Access.READ)
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._future: concurrent.futures.Future[Any] | None = None

    def _wanted(self) -> tuple[int, int]:
        """(skipped stops, stops that dwelt outside their disc)."""
        progress = self.ctx.progress
        skipped = sum(1 for s in progress.stops if s.status is StopStatus.SKIPPED)
        delta = self.ctx.position_error_m
        outside = 0 if delta is None else len(progress.outside_disc(delta))
        return skipped, outside

    def initialise(self) -> None:
        progress = self.ctx.progress
        if self._future is not None and not progress.compensation_done:
            # pre-empted while solving (a hazard, the watchdog): the solve goes on, its
            # result is taken when it is done; solving again would start from scratch
            # each time the mission re-arms
            progress.set_phase("compensation", self.ctx.clock.now())
            return
        skipped, outside = self._wanted()
        if progress.compensation_done or not (skipped or outside) or self.ctx.compensate is None \
                or self.ctx.plan is None:
            self._future = None
            return
        try:
            battery = self.bb.battery
        except KeyError:  # no reading yet
            battery = None
        fraction = getattr(battery, "fraction", None)
        self.ctx.battery_reach_s = None if fraction is None else battery_reach_s(self.ctx, fraction)
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="compensate")
        self._future = self._pool.submit(self.ctx.compensate, progress, self.ctx.plan)
        progress.set_phase("compensation", self.ctx.clock.now())
        why = [f"{skipped} skipped stop(s)"] if skipped else []
        if outside:
            why.append(f"{outside} stop(s) dwelt outside their {self.ctx.position_error_m:g} m disc")
        self.ctx.note(f"compensation: re-planning for {' and '.join(why)}")

    def update(self) -> Status:
        progress = self.ctx.progress
        if self._future is None:
            if not progress.compensation_done and any(self._wanted()):
                progress.compensation_done = True
            return Status.SUCCESS
        if not self._future.done():
            self.feedback_message = "solving"
            self.ctx.waiting_on_worker = True
            return Status.RUNNING
        now = self.ctx.clock.now()
        summary: dict[str, Any] | None = None
        try:
            extra = self._future.result()
        except Exception as err:  # a planning failure leaves the area under-dosed, reported
            log.exception("compensation failed")
            self.ctx.note(f"compensation failed: {err}")
            progress.event("compensation_failed", t_s=now, reason=str(err))
            extra = []
        if hasattr(extra, "stops"):
            summary = extra.to_json()
            extra = extra.stops
        self._release_pool()
        base = len(progress.stops)
        stops = [
            StopProgress(index=base + i, x_m=float(x), y_m=float(y), planned_s=float(t), compensation=True)
            for i, (x, y, t) in enumerate(extra)
            if t > 0
        ]
        progress.add_compensation_stops(stops, now, summary=summary)
        note = f"compensation: {len(stops)} extra stop(s), {sum(s.planned_s for s in stops):.0f} s"
        if summary is not None and summary.get("left"):
            left_m2 = sum(part["area_m2"] for part in summary["left"])
            budget = summary.get("budget_s")
            note += (f"; {left_m2:.2f} m^2 left under-dosed"
                     + (f" (budget {budget:.0f} s, {summary.get('budget_from', '')})" if budget is not None else ""))
        self.ctx.note(note)
        self._future = None
        return Status.SUCCESS

    def _release_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def terminate(self, new_status: Status) -> None:
        # pre-empted mid-solve: the worker keeps solving (see initialise); done or not
        # started: nothing to keep
        if self._future is None or self._future.done() and self.ctx.progress.compensation_done:
            self._release_pool()


class LoadPlan(py_trees.behaviour.Behaviour):
    """Load the map and plan (or the cached / saved plan) in a worker thread, once."""

    def __init__(self, ctx: MissionContext, name: str = "Load map and plan") -> None:
        super().__init__(name)
        self.ctx = ctx
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._future: concurrent.futures.Future[MissionPlan] | None = None

    def initialise(self) -> None:
        if self.ctx.plan is not None or self.ctx.make_plan is None or self._future is not None:
            return
        self.ctx.progress.set_phase("plan", self.ctx.clock.now())
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="plan")
        self._future = self._pool.submit(self.ctx.make_plan)

    def update(self) -> Status:
        if self.ctx.plan is not None:
            return Status.SUCCESS
        if self._future is None:
            self.feedback_message = "no planner"
            self.ctx.progress.finish(Outcome.ABORTED.text("no plan"), self.ctx.clock.now())
            return Status.FAILURE
        if not self._future.done():
            self.feedback_message = "planning"
            self.ctx.waiting_on_worker = True
            return Status.RUNNING
        try:
            self.ctx.plan = self._future.result()
        except Exception as err:
            self.feedback_message = f"planning failed: {err}"
            self.ctx.note(self.feedback_message)
            self.ctx.progress.finish(Outcome.ABORTED.text(f"planning failed: {err}"), self.ctx.clock.now())
            return Status.FAILURE
        finally:
            self._future = None
        return Status.SUCCESS

    def terminate(self, new_status: Status) -> None:
        if new_status is not Status.INVALID and self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None


class ReturnHome(py_trees.behaviour.Behaviour):
    """Drive to the dock (or back to the start) with the lamp off; failure is noted,
    not fatal. With ``outcome``, the mission ends with it on arrival (the battery and
    abort guards' "lamp off, go to the dock")."""

    def __init__(self, ctx: MissionContext, name: str = "Return", *, outcome: str | None = None,
                 phase: str = "return") -> None:
        super().__init__(name)
        self.ctx = ctx
        self.outcome = outcome
        self.phase = phase
        self._driving = False

    def initialise(self) -> None:
        self.ctx.drivers.lamp.off()
        self._driving = False
        self.ctx.progress.set_phase(self.phase, self.ctx.clock.now())
        target = self.ctx.dock_xy or self.ctx.start_xy
        if target is None or self.ctx.navigator is None or self.ctx.path_to is None:
            return
        path = self.ctx.path_to(_pose_xy(self.ctx), target)
        if path is None:
            self.ctx.note(f"{self.name}: no path to the {'dock' if self.ctx.dock_xy else 'start'}; staying here")
            return
        self.ctx.navigator.start(path)
        self._driving = True
        self.ctx.driving = True
        self.ctx.at_stop = None
        self.ctx.note(f"{self.name}: returning to the {'dock' if self.ctx.dock_xy else 'start'}")

    def update(self) -> Status:
        self.ctx.drivers.lamp.off()
        if self._driving and self.ctx.navigator is not None:
            status = self.ctx.navigator.update()
            if status.state is NavState.RUNNING:
                self.feedback_message = f"{status.remaining_m:.1f} m to go"
                return Status.RUNNING
            if status.state is NavState.FAILED:
                self.ctx.note(f"return failed: {status.reason}")
        self._driving = False
        self.ctx.driving = False
        self.ctx.drivers.drive.stop()
        if self.outcome is not None and self.ctx.progress.outcome is None:
            self.ctx.progress.finish(self.outcome, self.ctx.clock.now())
        return Status.SUCCESS

    def terminate(self, new_status: Status) -> None:
        if self._driving and new_status is not Status.SUCCESS and self.ctx.navigator is not None:
            self.ctx.navigator.cancel()
        self._driving = False
        self.ctx.driving = False


class Report(py_trees.behaviour.Behaviour):
    """Set the outcome (complete, or partial when stops were skipped) and hand the
    progress to the mission layer's report writer."""

    def __init__(self, ctx: MissionContext, name: str = "Report") -> None:
        super().__init__(name)
        self.ctx = ctx

    def update(self) -> Status:
        progress = self.ctx.progress
        if progress.outcome is None:
            skipped = [s for s in progress.stops if s.status is StopStatus.SKIPPED]
            if skipped:
                outcome = Outcome.PARTIAL.text(f"{len(skipped)} stop(s) skipped")
            else:
                outcome = Outcome.COMPLETE.text()
            progress.finish(outcome, self.ctx.clock.now())
        if self.ctx.on_finished is not None:
            self.ctx.on_finished(progress)
        self.feedback_message = progress.outcome or ""
        return Status.SUCCESS
