"""The mission tree on sim drivers, tick by tick: a mission with nothing going wrong.

Arming order (clear time -> confirmation -> countdown with the beacon -> warm-up with
no credit), every stop navigated then dwelt with exactly its planned dwell, lamp off in
the tick the last dwell ends, return to the dock, report.
"""

from __future__ import annotations

import math
from itertools import pairwise

import pytest
from py_trees.common import Status

from drivers.base import LampState
from drivers.clock import SimClock
from tests.tree_rig import DT_S, DWELL_S, FAST_POLICY, START_XY, STOPS_XY, TickRecord, clean_blackboard, make_rig
from trees.context import Operator
from trees.runtime import run_until_done

__all__ = ["clean_blackboard"]


def _spans(history: list[TickRecord]) -> list[tuple[str | None, int, int]]:
    """Runs of equal tips: (tip, first tick index, last tick index)."""
    spans: list[tuple[str | None, int, int]] = []
    for r in history:
        if spans and spans[-1][0] == r.tip:
            spans[-1] = (r.tip, spans[-1][1], r.index)
        else:
            spans.append((r.tip, r.index, r.index))
    return spans


def test_nominal_mission_tick_by_tick() -> None:
    finished: list[str | None] = []
    with make_rig() as rig:
        rig.ctx.on_finished = lambda progress: finished.append(progress.outcome)
        rig.run_to_end()
        h = rig.history
        policy = FAST_POLICY

        # -- the order of what the tree did, by its tip
        tips = [tip for tip, _, _ in _spans(h)]
        assert tips == [
            "Clear time", "Countdown", "Warm-up",
            "Navigate", "Dwell", "Navigate", "Dwell", "Navigate", "Dwell",
            "Return", "Report",
        ]
        phases = [f["phase"] for f in rig.sink.of("phase")]
        assert phases == [
            "preflight", "clear_time", "confirm", "countdown", "warmup",
            "navigate", "dwell", "navigate", "dwell", "navigate", "dwell", "return", "finished",
        ]
        # the unattended policy confirmed (the tip never rests on Confirm)
        assert [f["by"] for f in rig.sink.of("confirmed")] == ["unattended policy"]

        # -- clear time: from the first tick, exactly clear_time_s
        first_t = h[0].t_s
        countdown = next(r for r in h if r.tip == "Countdown")
        assert countdown.t_s == first_t + policy.clear_time_s
        for r in h:
            if r.tip == "Clear time":
                assert not r.lamp_energised and not r.beacon_on and r.lamp_commanded is LampState.OFF

        # -- countdown with the beacon, lamp off throughout
        countdown_ticks = [r for r in h if r.tip == "Countdown"]
        assert all(r.beacon_on and not r.lamp_energised for r in countdown_ticks)
        lamp_on_tick = next(r for r in h if r.lamp_energised)
        assert lamp_on_tick.t_s == countdown.t_s + policy.countdown_s
        assert lamp_on_tick.tip == "Warm-up"
        # exactly one lamp-on command, in that tick, and never before the countdown ended
        ons = rig.lamp_on_commands()
        assert [(c.tick, c.t_s) for c in ons] == [(lamp_on_tick.index, lamp_on_tick.t_s)]
        assert all(not r.lamp_energised for r in h if r.t_s < lamp_on_tick.t_s)

        # -- warm-up: lamp on, no credit, exactly warmup_s
        warm = [r for r in h if r.tip == "Warm-up"]
        assert all(r.lamp_energised and r.delivered_s == (0.0, 0.0, 0.0) for r in warm)
        first_nav = next(r for r in h if r.tip == "Navigate")
        assert first_nav.t_s == lamp_on_tick.t_s + policy.warmup_s
        assert rig.progress.warmup_s_total == policy.warmup_s

        # -- each stop: navigate (no credit, robot moves), then dwell dt per tick, exactly
        spans = [s for s in _spans(h) if s[0] in ("Navigate", "Dwell")]
        for k in range(3):
            (nav, n0, n1), (dwell, d0, d1) = spans[2 * k], spans[2 * k + 1]
            assert (nav, dwell) == ("Navigate", "Dwell")
            # (a navigation span starts in the tick the previous dwell ended)
            before = h[n0 - 1].delivered_s
            assert all(h[i - 1].delivered_s == before for i in range(n0, n1 + 1)), "credit while driving"
            if k > 0:
                assert before[k - 1] == DWELL_S[k - 1] and h[n0 - 2].delivered_s[k - 1] < DWELL_S[k - 1]
            # the tick the robot arrives starts the dwell: credit from that tick on
            dwell_ticks = [h[i - 1] for i in range(d0, d1 + 1)]
            arrived = h[n1]  # first Dwell tick
            assert arrived.index == d0
            assert arrived.delivered_s[k] == 0.0
            for prev, cur in pairwise(dwell_ticks):
                assert cur.delivered_s[k] - prev.delivered_s[k] == DT_S
                assert cur.lamp_energised
            # the dwell ends in the tick the planned time is reached, and the tour moves on then
            end = h[d1]  # the tick after the last Dwell tip
            assert end.delivered_s[k] == DWELL_S[k]
            assert end.t_s - arrived.t_s == DWELL_S[k]
        delivered = [s.delivered_s for s in rig.progress.stops]
        assert delivered == list(DWELL_S)  # exact
        assert [s.status.value for s in rig.progress.stops] == ["done", "done", "done"]

        # -- lamp off in the very tick the last dwell ended; off ever after
        last_done = next(r for r in h if r.delivered_s[2] == DWELL_S[2])
        assert not last_done.lamp_energised and last_done.lamp_commanded is LampState.OFF
        assert last_done.tip == "Return"
        assert all(not r.lamp_energised and not r.beacon_on for r in h if r.index >= last_done.index)
        assert ons[0].t_s < last_done.t_s
        # lamp-on time accounted = the time it was on
        assert rig.progress.lamp_on_s == last_done.t_s - lamp_on_tick.t_s

        # -- return to the dock, report
        pose = rig.world.pose()
        assert math.hypot(pose.x_m - START_XY[0], pose.y_m - START_XY[1]) <= rig.ctx.arrival_tolerance_m
        assert h[-1].status is Status.SUCCESS and h[-1].tip == "Report"
        assert rig.progress.outcome == "complete" and finished == ["complete"]
        assert rig.progress.interruptions == []
        assert rig.world.commanded_wheels() == (0.0, 0.0)


def test_ticking_a_finished_mission_never_rearms() -> None:
    """After the outcome is set, more ticks keep the lamp off and the robot idle (the
    mission does not start over and light the lamp for another warm-up)."""
    with make_rig() as rig:
        rig.run_to_end()
        n_phases = len(rig.sink.of("phase"))
        after = rig.tick_n(200)
        assert all(r.tip == "Finished: idle" and not r.lamp_energised and not r.beacon_on for r in after)
        assert all(r.wheels == (0.0, 0.0) for r in after)
        assert len(rig.lamp_on_commands()) == 1
        assert len(rig.sink.of("phase")) == n_phases
        assert rig.progress.outcome == "complete"


def test_a_mission_aborted_for_safety_stays_aborted_when_the_hazard_clears() -> None:
    with make_rig(max_hold_s=1.0) as rig:
        rig.tick_until(lambda r: r.tip() == "Dwell")
        rig.world.set_input("door_closed", False)
        rig.run_to_end(max_ticks=100)
        rig.world.set_input("door_closed", True)
        after = rig.tick_n(200)
        assert all(r.tip == "Finished: idle" and not r.lamp_energised for r in after)
        outcome = rig.progress.outcome
        assert outcome is not None and outcome.startswith(
            "aborted for safety: hazard did not clear within 1 s: door open"
        )
        assert len(rig.lamp_on_commands()) == 1


def test_robot_is_at_each_stop_while_it_dwells() -> None:
    with make_rig() as rig:
        seen: dict[int, list[float]] = {0: [], 1: [], 2: []}
        while not rig.ticker.done():
            rig.tick()
            if rig.tip() == "Dwell" and rig.ctx.at_stop is not None:
                pose = rig.world.pose()
                x, y = STOPS_XY[rig.ctx.at_stop]
                seen[rig.ctx.at_stop].append(math.hypot(pose.x_m - x, pose.y_m - y))
        for k in range(3):
            assert len(seen[k]) == DWELL_S[k] / DT_S
            assert max(seen[k]) <= rig.ctx.arrival_tolerance_m


def test_nominal_mission_on_the_pure_pursuit_navigator_commands_the_motors() -> None:
    """With the diff-drive navigator the wheels are commanded while driving and stopped
    while dwelling; the dwell is still exact."""
    with make_rig(navigator="diff") as rig:
        rig.run_to_end(max_ticks=200000)
        h = rig.history
        driving = [r for r in h if r.tip == "Navigate"]
        dwelling = [r for r in h if r.tip == "Dwell"]
        assert sum(1 for r in driving if r.wheels != (0.0, 0.0)) > len(driving) // 2
        assert all(r.wheels == (0.0, 0.0) for r in dwelling)
        assert all(r.wheels == (0.0, 0.0) for r in h if r.tip in ("Clear time", "Countdown", "Warm-up"))
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        assert rig.progress.outcome == "complete"
        assert rig.world.collisions == 0
        assert rig.world.commanded_wheels() == (0.0, 0.0)


def test_console_confirmation_waits_for_the_operator() -> None:
    with make_rig(unattended=False) as rig:
        rig.tick_until_tip("Confirm")
        t_confirm = rig.clock.now()
        # 200 ticks of waiting: still at Confirm, lamp and beacon off
        waiting = rig.tick_n(200)
        assert all(r.tip == "Confirm" and not r.lamp_energised and not r.beacon_on for r in waiting)
        assert rig.ctx.operator.awaiting_confirmation
        assert rig.lamp_on_commands() == []
        rig.ctx.operator.send("arm")
        r = rig.tick()
        assert r.tip == "Countdown" and r.beacon_on and not r.lamp_energised
        assert not rig.ctx.operator.awaiting_confirmation
        assert [f["by"] for f in rig.sink.of("confirmed")] == ["operator"]
        assert r.t_s > t_confirm + 200 * DT_S - 1e-12
        lit = rig.tick_until(lambda rr: rr.lamp_on())
        assert rig.clock.now() == r.t_s + FAST_POLICY.countdown_s
        assert lit.tip == "Warm-up"


def test_an_arm_command_before_the_mission_asks_is_ignored() -> None:
    """A confirmation is an answer to this arming's question: one sent before the mission
    waits for it (here during the clear time) does not count."""
    with make_rig(unattended=False) as rig:
        first = rig.tick()
        assert first.tip == "Clear time"
        rig.ctx.operator.send("arm")
        rig.tick()
        confirm = rig.tick_until_tip("Confirm")
        assert confirm.t_s == first.t_s + FAST_POLICY.clear_time_s
        waiting = rig.tick_n(30)
        assert all(r.tip == "Confirm" and not r.beacon_on for r in waiting)
        rig.ctx.operator.send("arm")
        assert rig.tick().tip == "Countdown"


def test_operator_rejects_unknown_commands() -> None:
    op = Operator()
    with pytest.raises(ValueError, match="unknown operator command 'fire'"):
        op.send("fire")


def test_dry_run_loop_jumps_to_wakeups_and_keeps_the_dwell_exact() -> None:
    """run_until_done on the sim clock: the mission completes, the lamp goes off at the
    exact end of each dwell, in far fewer ticks than fixed-period ticking needs."""
    with make_rig() as rig:
        assert isinstance(rig.clock, SimClock)
        stats = run_until_done(
            rig.ticker, rig.clock, tick_period_s=DT_S, dry_run=True, max_step_s=5.0, advance=rig.world.step
        )
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        done_t = [f["t_s"] for f in rig.sink.of("stop_done")]
        lamp_off_t = [f["t_s"] for f in rig.sink.of("lamp_off")]
        assert lamp_off_t == [done_t[-1]]
        assert stats.sim_s == pytest.approx(rig.clock.now())
        assert stats.ticks < 700  # a fixed 1/16 s tick needs more than 750


@pytest.mark.parametrize("dt_s", [0.05, 0.1, 0.3])
def test_dwell_is_exact_with_tick_periods_not_exact_in_binary(dt_s: float) -> None:
    with make_rig(dt_s=dt_s) as rig:
        rig.run_to_end(max_ticks=int(200 / dt_s))
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        # each dwell took its planned time, rounded up to a whole tick
        done_t = [f["t_s"] for f in rig.sink.of("stop_done")]
        dwell_t = [f["t_s"] for f in rig.sink.of("phase") if f["phase"] == "dwell"]
        assert len(done_t) == len(dwell_t) == 3
        for planned, t0, t1 in zip(DWELL_S, dwell_t, done_t, strict=True):
            assert planned - 1e-9 <= t1 - t0 < planned + dt_s
