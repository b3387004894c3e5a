"""Recovery, tick by tick: unreachable stops (bounded retries, skip, compensation),
operator commands, the maximum continuous on-time, an exception inside a tick, and the
lamp watchdog when a behaviour blocks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from itertools import pairwise

import py_trees
import pytest
from py_trees.common import Status

from drivers.base import LampState
from tests.tree_rig import DT_S, DWELL_S, FAST_POLICY, START_XY, STOPS_XY, TreeRig, clean_blackboard, make_rig
from trees.context import MissionPlan, SafetyPolicy
from trees.progress import MissionProgress, StopStatus
from trees.watchdog import LampWatchdog

__all__ = ["clean_blackboard"]


def _dwell_until(rig: TreeRig, stop: int, delivered_s: float) -> None:
    rig.tick_until(
        lambda r: r.tip() == "Dwell" and r.ctx.at_stop == stop and r.delivered()[stop] >= delivered_s,
        what=f"{delivered_s} s delivered at stop {stop}",
    )


# -- unreachable stops ------------------------------------------------------------------
def test_unreachable_stop_is_retried_a_bounded_number_of_times_then_skipped() -> None:
    with make_rig() as rig:
        x, y = STOPS_XY[0]
        rig.world.add_block(x, y, 0.1, "box")
        end = rig.run_to_end()
        stop0 = rig.progress.stops[0]
        assert stop0.status is StopStatus.SKIPPED
        assert stop0.attempts == rig.ctx.nav_retries + 1 == 3
        assert stop0.reason.startswith("unreachable after 3 attempts: path blocked")
        assert stop0.delivered_s == 0.0
        failed = rig.sink.of("nav_attempt_failed")
        assert [f["attempt"] for f in failed] == [1, 2, 3] and all(f["stop"] == 0 for f in failed)
        # the tour went on to the other stops and dwelt there in full
        assert [s.status for s in rig.progress.stops[1:]] == [StopStatus.DONE, StopStatus.DONE]
        assert [s.delivered_s for s in rig.progress.stops] == [0.0, DWELL_S[1], DWELL_S[2]]
        assert rig.progress.outcome == "partial: 1 stop(s) skipped"
        assert end.status is Status.SUCCESS
        # no credit anywhere near the blocked stop, the robot never dwelt there
        assert all(not (r.tip == "Dwell" and r.delivered_s[0] > 0) for r in rig.history)
        # between attempts it backed off, then tried an alternative approach pose
        assert rig.world.collisions == 3
        assert rig.progress.compensation_done  # no compensation function: recorded as done


def test_compensation_pass_visits_the_extra_stop() -> None:
    calls: list[tuple[list[str], str]] = []

    def compensate(progress: MissionProgress, plan: MissionPlan) -> list[tuple[float, float, float]]:
        calls.append(([s.status.value for s in progress.stops], plan.plan_hash))
        return [(1.5, 2.0, 3.0), (2.0, 2.0, 0.0)]  # a zero-dwell stop is dropped

    with make_rig(compensate=compensate) as rig:
        rig.world.add_block(*STOPS_XY[0], 0.1, "box")
        rig.run_to_end(max_ticks=60000)
        assert calls == [(["skipped", "done", "done"], "rig-plan")]
        stops = rig.progress.stops
        assert len(stops) == 4
        extra = stops[3]
        assert extra.compensation and (extra.x_m, extra.y_m, extra.planned_s) == (1.5, 2.0, 3.0)
        assert extra.status is StopStatus.DONE and extra.delivered_s == 3.0
        assert rig.progress.outcome == "partial: 1 stop(s) skipped"
        # the extra stop was dwelt at with the lamp on (never switched off since the main
        # tour), after the main tour, before the return
        phases = [f["phase"] for f in rig.sink.of("phase")]
        assert phases[-6:] == ["dwell", "compensation", "navigate", "dwell", "return", "finished"]
        main_done = next(r for r in rig.history if r.delivered_s[2] == DWELL_S[2])
        comp_dwell = [r for r in rig.history if r.tip == "Dwell" and len(r.delivered_s) == 4 and r.delivered_s[3] < 3.0]
        assert comp_dwell and comp_dwell[0].index > main_done.index
        assert all(r.lamp_energised for r in rig.history if main_done.index <= r.index <= comp_dwell[-1].index)
        assert len(rig.lamp_on_commands()) == 1
        assert len(rig.sink.of("compensation_planned")) == 1


def test_a_failing_compensation_is_recorded_and_the_mission_goes_home() -> None:
    def compensate(progress: MissionProgress, plan: MissionPlan) -> list[tuple[float, float, float]]:
        raise RuntimeError("LP infeasible")

    with make_rig(compensate=compensate) as rig:
        rig.world.add_block(*STOPS_XY[0], 0.1, "box")
        rig.run_to_end(max_ticks=60000)
        assert [f["reason"] for f in rig.sink.of("compensation_failed")] == ["LP infeasible"]
        assert len(rig.progress.stops) == 3
        assert rig.progress.outcome == "partial: 1 stop(s) skipped"
        assert not rig.lamp_on()


# -- operator commands -----------------------------------------------------------------
def test_pause_switches_the_lamp_off_in_the_same_tick_and_resume_rearms() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        rig.ctx.operator.send("pause")
        hit = rig.tick()
        assert hit.tip == "Hold safe" and not hit.lamp_energised
        assert "paused by operator" in hit.hazards
        held = rig.tick_n(100)
        assert all(not r.lamp_energised and r.tip == "Hold safe" for r in held)
        rig.ctx.operator.send("resume")
        clear = rig.tick()
        assert clear.tip == "Clear time"
        countdown = rig.tick_until_tip("Countdown")
        assert countdown.t_s == clear.t_s + FAST_POLICY.clear_time_s
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        assert [(i.cause, i.stop) for i in rig.progress.interruptions] == [("paused by operator", 0)]


def test_abort_switches_the_lamp_off_and_returns_to_the_dock() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 1, 1.0)
        rig.ctx.operator.send("abort")
        hit = rig.tick()
        assert hit.tip == "Abort: lamp off, return" and not hit.lamp_energised
        end = rig.run_to_end()
        assert end.status is Status.SUCCESS
        assert rig.progress.outcome == "aborted by operator"
        pose = rig.world.pose()
        assert math.hypot(pose.x_m - START_XY[0], pose.y_m - START_XY[1]) <= rig.ctx.arrival_tolerance_m
        assert all(not r.lamp_energised for r in rig.history if r.index >= hit.index)
        assert rig.progress.stops[1].delivered_s == 1.0 + DT_S


def test_abort_during_a_hazard_ends_the_run_where_the_robot_stands() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        rig.world.set_input("door_closed", False)
        rig.tick()
        pose = rig.world.pose()
        rig.ctx.operator.send("abort")
        end = rig.tick()
        assert rig.ticker.done() and end.tip == "Hold safe"
        assert rig.progress.outcome == "aborted by operator"
        assert rig.world.pose() == pose and not end.lamp_energised


def test_skip_while_navigating_skips_that_stop() -> None:
    with make_rig() as rig:
        rig.tick_until(lambda r: r.tip() == "Navigate" and r.delivered() == [DWELL_S[0], 0.0, 0.0])
        rig.ctx.operator.send("skip")
        rig.tick()
        assert rig.progress.stops[1].status is StopStatus.SKIPPED
        assert rig.progress.stops[1].reason == "skipped by operator"
        rig.run_to_end()
        assert [s.delivered_s for s in rig.progress.stops] == [DWELL_S[0], 0.0, DWELL_S[2]]
        assert rig.progress.outcome == "partial: 1 stop(s) skipped"


def test_skip_while_dwelling_skips_the_current_stop_and_keeps_its_credit() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 1, 2.0)
        rig.ctx.operator.send("skip")
        r = rig.tick()
        assert rig.progress.stops[1].status is StopStatus.SKIPPED
        assert r.tip == "Navigate" and r.lamp_energised  # on to stop 2 at once
        rig.run_to_end()
        assert [s.status.value for s in rig.progress.stops] == ["done", "skipped", "done"]
        assert [s.delivered_s for s in rig.progress.stops] == [DWELL_S[0], 2.0 + DT_S, DWELL_S[2]]


# -- maximum continuous on-time ----------------------------------------------------------
def test_max_continuous_on_time_cools_down_rearms_and_keeps_the_dwell_exact() -> None:
    policy = SafetyPolicy(**{**FAST_POLICY.__dict__, "max_continuous_on_s": 6.0, "cooldown_s": 3.0})
    with make_rig(policy=policy) as rig:
        rig.run_to_end(max_ticks=100000)
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)  # exact
        cmds = [c for c in rig.lamp.commands]
        # lamp-on periods from the device commands: none longer than the limit
        periods: list[tuple[float, float]] = []
        on_at: float | None = None
        for c in cmds:
            if c.on and on_at is None:
                on_at = c.t_s
            elif not c.on and on_at is not None:
                periods.append((on_at, c.t_s))
                on_at = None
        assert on_at is None
        assert len(periods) >= 3
        assert all(off - on <= policy.max_continuous_on_s for on, off in periods)
        max_on = rig.sink.of("lamp_max_on_time")
        assert len(max_on) == len(periods) - 1  # every period but the last ended at the limit
        for event in max_on:
            assert event["on_s"] == policy.max_continuous_on_s  # off in the very tick it was reached
        # after each max-on switch-off: the lamp stays off for the cool-down, then the
        # clear time and the countdown, before it comes on again
        for (_, off1), (on2, _) in pairwise(periods):
            assert on2 - off1 >= policy.cooldown_s + policy.clear_time_s + policy.countdown_s
        causes = {i.cause.split(" (")[0] for i in rig.progress.interruptions}
        assert causes == {"lamp cool-down after the maximum on-time"}
        # the dwell is credited only while the lamp was on at the stop: sum of credit
        # per stop never exceeds the time the lamp was on
        assert rig.progress.lamp_on_s == pytest.approx(sum(off - on for on, off in periods))


def test_max_on_time_switch_off_credits_nothing_after_it() -> None:
    """The tick the maximum on-time is reached the lamp goes off before the dwell runs,
    so neither that tick nor the pre-empting one credits lamp-off time."""
    policy = SafetyPolicy(**{**FAST_POLICY.__dict__, "max_continuous_on_s": 6.0, "cooldown_s": 3.0})
    with make_rig(policy=policy) as rig:
        off = rig.tick_until(lambda r: bool(r.sink.of("lamp_max_on_time")))
        assert not off.lamp_energised
        credited = off.delivered_s
        on_at = rig.lamp_on_commands()[0].t_s
        assert off.t_s == on_at + policy.max_continuous_on_s
        nxt = rig.tick()
        assert nxt.tip == "Hold safe" and nxt.delivered_s == credited
        # credited up to the switch-off instant exactly: robot arrived at stop 0 when?
        arrived = next(r for r in rig.history if r.tip == "Dwell")
        assert credited[0] == off.t_s - arrived.t_s


# -- exceptions and the watchdog ----------------------------------------------------------
class _Raiser(py_trees.behaviour.Behaviour):
    def __init__(self, error: BaseException) -> None:
        super().__init__("Raiser")
        self.error = error
        self.armed = False

    def update(self) -> Status:
        if self.armed:
            raise self.error
        return Status.RUNNING


@pytest.mark.parametrize(
    "error", [RuntimeError("boom"), KeyboardInterrupt()], ids=["RuntimeError", "KeyboardInterrupt"]
)
def test_an_exception_inside_a_tick_leaves_the_lamp_off_and_the_motors_stopped(error: BaseException) -> None:
    with make_rig(navigator="diff") as rig:
        raiser = _Raiser(error)
        rig.root.insert_child(raiser, 0)  # ticks first, before the sensors
        rig.tick_until(lambda r: r.tip() == "Navigate" and r.lamp_on() and r.world.commanded_wheels() != (0.0, 0.0),
                       max_ticks=100000)
        raiser.armed = True
        with pytest.raises(type(error)):
            rig.tick()
        assert not rig.world.lamp_energised
        assert rig.drivers.lamp.commanded() is LampState.OFF
        assert rig.world.commanded_wheels() == (0.0, 0.0)
        assert not rig.world.beacon_on
        assert [f["error"] for f in rig.sink.of("tick_exception")] == [f"{type(error).__name__}: {error}"]
        rig.ticker.shutdown()  # does not raise; still safe
        assert not rig.world.lamp_energised and rig.world.commanded_wheels() == (0.0, 0.0)


class _Blocker(py_trees.behaviour.Behaviour):
    """Blocks the tick for ``block_s`` of wall time when armed, watching the lamp."""

    def __init__(self, rig: TreeRig, block_s: float) -> None:
        super().__init__("Blocker")
        self.rig = rig
        self.block_s = block_s
        self.armed = False
        self.lamp_on_at_start: bool | None = None
        self.lamp_off_at: float | None = None

    def update(self) -> Status:
        if not self.armed:
            return Status.RUNNING
        self.armed = False
        self.lamp_on_at_start = self.rig.world.lamp_energised
        t_end = time.monotonic() + self.block_s
        while time.monotonic() < t_end:
            if self.lamp_off_at is None and not self.rig.world.lamp_energised:
                self.lamp_off_at = time.monotonic()
            time.sleep(0.0005)
        return Status.RUNNING


def test_watchdog_switches_the_lamp_off_within_100_ms_when_a_behaviour_blocks() -> None:
    tick_period_s = 0.02
    with make_rig() as rig:
        blocker = _Blocker(rig, 0.5)
        rig.root.insert_child(blocker, 0)  # ticks first, before the sensors
        _dwell_until(rig, 0, 1.0)
        trips: list[float] = []
        watchdog = LampWatchdog(rig.drivers, tick_period_s, on_trip=lambda stalled_s: trips.append(stalled_s))
        rig.ticker.watchdog = watchdog
        with watchdog:
            for _ in range(10):  # a healthy real-time loop: no trip
                rig.tick()
                time.sleep(tick_period_s)
            assert watchdog.trips == 0 and rig.lamp_on()
            before = rig.tick()
            blocker.armed = True
            last_kick = time.monotonic()  # (that tick kicked the watchdog just before this)
            blocked = rig.tick()
        assert blocker.lamp_on_at_start is True
        assert blocker.lamp_off_at is not None, "the lamp stayed on while the loop was blocked"
        latency_s = blocker.lamp_off_at - last_kick
        assert latency_s < 0.1, f"lamp-off latency {latency_s * 1000:.1f} ms"
        assert watchdog.trips == 1 and len(trips) == 1
        assert watchdog.last_trip_latency_s is not None and watchdog.last_trip_latency_s < 0.1
        assert rig.world.commanded_wheels() == (0.0, 0.0)
        # the rest of the blocked tick (the sensors ran after the block) saw it: a hazard,
        # no credit for the interval in which the lamp went off, then the whole arming
        # order again
        assert blocked.tip == "Hold safe" and not blocked.lamp_energised
        assert any(h.startswith("lamp switched off outside the mission tree") for h in blocked.hazards)
        assert blocked.delivered_s == before.delivered_s
        assert rig.progress.interruptions[-1].cause.startswith("lamp switched off outside the mission tree")
        assert [f["reason"] for f in rig.sink.of("lamp_lost")] == [rig.progress.interruptions[-1].cause]
        clear = rig.tick()
        assert clear.tip == "Clear time" and clear.hazards == ()
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        print(f"\nwatchdog lamp-off latency: {latency_s * 1000:.1f} ms (limit 3 x {tick_period_s * 1000:.0f} ms)")


def test_watchdog_leaves_a_safe_robot_alone_and_checks_its_period() -> None:
    with make_rig() as rig:
        rig.tick()  # clear time: lamp off, motors stopped
        watchdog = LampWatchdog(rig.drivers, 0.01)
        with watchdog:
            time.sleep(0.1)  # stalled, but nothing to switch off
        assert watchdog.trips == 0
    with pytest.raises(ValueError, match="tick_period_s must be positive, got 0"):
        LampWatchdog(rig.drivers, 0.0)


def test_dry_run_does_not_skip_mission_time_while_the_planner_thread_works() -> None:
    """A slow compensation solve (0.5 s of wall time) must not burn mission time (and the
    battery) in a dry run: the clock waits for the worker instead of jumping ahead."""
    import time as _time

    from trees.runtime import run_until_done

    solve_t: list[float] = []

    def compensate(progress: MissionProgress, plan: MissionPlan) -> list[tuple[float, float, float]]:
        _time.sleep(0.5)
        return [(1.5, 2.0, 3.0)]

    with make_rig(compensate=compensate) as rig:
        rig.world.add_block(*STOPS_XY[0], 0.1, "box")

        def watch() -> None:
            if rig.progress.phase == "compensation":
                solve_t.append(rig.clock.now())

        run_until_done(rig.ticker, rig.clock, tick_period_s=DT_S, dry_run=True, max_step_s=5.0,
                       advance=rig.world.step, on_tick=watch)
        assert rig.progress.outcome == "partial: 1 stop(s) skipped"
        assert solve_t and max(solve_t) - min(solve_t) < 1.0  # not 5 s per tick for 0.5 s of solving
        assert rig.progress.stops[3].delivered_s == 3.0


def _wall_at(now: list[float]) -> Callable[[], float]:
    """A wall clock reading ``now[0]`` (a test moves it)."""
    return lambda: now[0]


def test_a_dry_runs_watchdog_waits_its_minimum_and_a_robots_does_not() -> None:
    # A 0.3 s stall of wall time (what a loaded 2-core machine does to a dry run), the
    # wall clock injected: the robot's watchdog (3 periods of 0.05 s) trips, a dry run's
    # (at least 1 s) does not, and trips once the stall passes its minimum.
    from mission.runner import DRY_RUN_WATCHDOG_MIN_S

    for min_limit_s, trips_at_0_3_s in ((0.0, 1), (DRY_RUN_WATCHDOG_MIN_S, 0)):
        with make_rig() as rig:
            _dwell_until(rig, 0, 1.0)
            assert rig.lamp_on()
            now = [100.0]
            watchdog = LampWatchdog(rig.drivers, 0.05, periods=3.0, min_limit_s=min_limit_s, wall=_wall_at(now))
            with watchdog:
                now[0] += 0.3
                time.sleep(0.1)
                assert watchdog.trips == trips_at_0_3_s
                if min_limit_s:
                    now[0] += 0.75
                    time.sleep(0.1)
                    assert watchdog.trips == 1 and not rig.lamp_on()
