"""Hazards, tick by tick: the lamp goes off in the tick a hazard is first seen, the
mission holds, and it resumes only through the whole arming order again, with the
remaining dwell exact.
"""

from __future__ import annotations

import pytest
from py_trees.common import Status

from drivers.base import LampState
from tests.tree_rig import DT_S, DWELL_S, FAST_POLICY, TickRecord, TreeRig, clean_blackboard, make_rig
from trees.context import SafetyPolicy

__all__ = ["clean_blackboard"]


def _dwell_until(rig: TreeRig, stop: int, delivered_s: float) -> TickRecord:
    return rig.tick_until(
        lambda r: r.tip() == "Dwell" and r.ctx.at_stop == stop and r.delivered()[stop] >= delivered_s,
        what=f"{delivered_s} s delivered at stop {stop}",
    )


def _assert_hazard_tick(rig: TreeRig, record: TickRecord, cause: str, *, delivered_before: tuple[float, ...]) -> None:
    """The tick in which the hazard was first seen: lamp off (by the sensors behaviour,
    before the guard ran), held, interruption recorded with its cause."""
    assert not record.lamp_energised
    assert record.lamp_commanded is LampState.OFF
    assert not record.beacon_on
    assert record.tip == "Hold safe"
    assert cause in record.hazards
    assert rig.node("Sensors").feedback_message.startswith(cause)
    assert rig.ctx.events[-2].endswith(f"hazard: {cause} - lamp OFF"), rig.ctx.events[-3:]
    assert record.delivered_s == delivered_before  # credited up to this tick, which had been lit
    interruption = rig.progress.interruptions[-1]
    assert interruption.cause == cause and interruption.end_s is None
    assert interruption.start_s == record.t_s


def _rearm(rig: TreeRig, *, unattended: bool) -> tuple[TickRecord, TickRecord, TickRecord]:
    """From the first hazard-free tick: clear time, confirmation, countdown, warm-up.
    Returns the first clear-time tick, the lamp-on tick and the tick the dwell resumes."""
    clear = rig.tick()
    assert clear.tip == "Clear time" and not clear.lamp_energised and clear.hazards == ()
    assert rig.progress.interruptions[-1].end_s == clear.t_s
    policy = rig.ctx.policy
    if unattended:
        countdown = rig.tick_until_tip("Countdown")
    else:
        confirm = rig.tick_until_tip("Confirm")
        assert confirm.t_s == clear.t_s + policy.clear_time_s
        waiting = rig.tick_n(20)
        assert all(r.tip == "Confirm" and not r.lamp_energised for r in waiting)
        rig.ctx.operator.send("arm")
        countdown = rig.tick()
        assert countdown.tip == "Countdown"
    if unattended:
        assert countdown.t_s == clear.t_s + policy.clear_time_s
    assert all(not r.lamp_energised for r in rig.history if r.index >= clear.index)
    lit = rig.tick_until(lambda r: r.lamp_on(), what="lamp on")
    assert lit.t_s == countdown.t_s + policy.countdown_s
    assert all(r.beacon_on for r in rig.history if countdown.index <= r.index < lit.index)
    assert lit.tip == "Warm-up"
    resumed = rig.tick_until_tip("Dwell")
    assert resumed.t_s == lit.t_s + policy.warmup_s
    # no credit while warming up
    assert all(r.delivered_s == clear.delivered_s for r in rig.history if clear.index <= r.index <= resumed.index)
    return clear, lit, resumed


@pytest.mark.parametrize("unattended", [True, False], ids=["unattended", "console"])
def test_door_opens_mid_dwell_twice_and_the_dwell_stays_exact(unattended: bool) -> None:
    with make_rig(unattended=unattended) as rig:
        if not unattended:
            rig.tick_until_tip("Confirm")
            rig.ctx.operator.send("arm")
        before = _dwell_until(rig, 1, 2.0)
        assert before.lamp_energised and before.delivered_s[1] == 2.0
        # -- first interruption
        rig.world.set_input("door_closed", False)
        hit = rig.tick()
        _assert_hazard_tick(rig, hit, "door open", delivered_before=(4.0, 2.0 + DT_S, 0.0))
        assert rig.progress.interruptions[-1].stop == 1
        held = rig.tick_n(40)
        assert all(r.tip == "Hold safe" and not r.lamp_energised for r in held)
        assert all(r.delivered_s == hit.delivered_s for r in held)  # dwell paused
        rig.world.set_input("door_closed", True)
        _, _, resumed = _rearm(rig, unattended=unattended)
        assert resumed.delivered_s[1] == 2.0 + DT_S
        # -- second interruption, later in the same dwell
        _dwell_until(rig, 1, 4.5)
        rig.world.set_input("door_closed", False)
        hit2 = rig.tick()
        _assert_hazard_tick(rig, hit2, "door open", delivered_before=(4.0, 4.5 + DT_S, 0.0))
        rig.tick_n(10)
        rig.world.set_input("door_closed", True)
        _, _, resumed2 = _rearm(rig, unattended=unattended)
        # -- the remaining dwell only, then on to the next stop
        done = rig.tick_until(lambda r: r.progress.stops[1].status.value == "done")
        assert done.t_s - resumed2.t_s == DWELL_S[1] - (4.5 + DT_S)
        assert done.delivered_s[1] == DWELL_S[1]  # exact across two interruptions
        assert done.tip == "Navigate"
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        causes = [(i.cause, i.stop) for i in rig.progress.interruptions]
        assert causes == [("door open", 1), ("door open", 1)]
        assert all(i.end_s is not None and i.end_s > i.start_s for i in rig.progress.interruptions)
        # every lamp-on happened with the door shut, and only after a full countdown
        assert all(c.inputs["door_closed"] for c in rig.lamp_on_commands())
        assert len(rig.lamp_on_commands()) == 3
        assert [f["cause"] for f in rig.sink.of("interrupted")] == ["door open", "door open"]


def test_motion_during_the_countdown_restarts_it() -> None:
    with make_rig() as rig:
        start = rig.tick_until_tip("Countdown")
        rig.tick_n(int(0.5 / DT_S))  # half of the 1 s countdown
        rig.world.set_input("motion", True)
        hit = rig.tick()
        assert hit.tip == "Hold safe" and "motion detected" in hit.hazards
        assert not hit.beacon_on and not hit.lamp_energised
        rig.tick_n(5)
        rig.world.set_input("motion", False)
        clear = rig.tick()
        assert clear.tip == "Clear time"
        restart = rig.tick_until_tip("Countdown")
        assert restart.t_s == clear.t_s + FAST_POLICY.clear_time_s
        lit = rig.tick_until(lambda r: r.lamp_on())
        # the countdown ran in full from its restart; the lamp never came on before
        assert lit.t_s == restart.t_s + FAST_POLICY.countdown_s
        assert [c.t_s for c in rig.lamp_on_commands()] == [lit.t_s]
        assert all(not r.lamp_energised for r in rig.history if r.index < lit.index)
        assert start.t_s + FAST_POLICY.countdown_s < lit.t_s
        assert rig.progress.interruptions[0].cause == "motion detected"


def test_motion_for_a_single_tick_during_the_countdown_restarts_it() -> None:
    with make_rig() as rig:
        rig.tick_until_tip("Countdown")
        rig.tick_n(int(0.75 / DT_S))
        rig.world.set_input("motion", True)
        assert rig.tick().tip == "Hold safe"
        rig.world.set_input("motion", False)
        assert rig.tick().tip == "Clear time"
        restart = rig.tick_until_tip("Countdown")
        lit = rig.tick_until(lambda r: r.lamp_on())
        assert lit.t_s == restart.t_s + FAST_POLICY.countdown_s


def test_estop_while_driving_stops_the_motors_and_lamp_then_resumes_by_rearming() -> None:
    with make_rig(navigator="diff") as rig:
        moving = rig.tick_until(
            lambda r: r.tip() == "Navigate" and r.world.commanded_wheels() != (0.0, 0.0) and r.lamp_on(),
            max_ticks=100000,
        )
        assert moving.wheels != (0.0, 0.0)
        rig.world.set_input("estop_pressed", True)
        hit = rig.tick()
        assert hit.tip == "Hold safe"
        assert hit.wheels == (0.0, 0.0) and rig.drivers.drive.commanded_wheels() == (0.0, 0.0)
        assert not hit.lamp_energised and hit.lamp_commanded is LampState.OFF
        assert "e-stop pressed" in hit.hazards
        assert any(h.startswith("driver drive fault: e-stop pressed") for h in hit.hazards)
        held = rig.tick_n(50)
        assert all(r.wheels == (0.0, 0.0) and not r.lamp_energised and r.tip == "Hold safe" for r in held)
        pose_held = rig.world.pose()
        rig.world.set_input("estop_pressed", False)
        clear = rig.tick()
        assert clear.tip == "Clear time" and clear.wheels == (0.0, 0.0)
        rig.tick_until_tip("Countdown")
        lit = rig.tick_until(lambda r: r.lamp_on())
        assert all(r.wheels == (0.0, 0.0) for r in rig.history if clear.index <= r.index <= lit.index)
        # robot did not move while held or arming
        assert rig.world.pose() == pose_held
        rig.run_to_end(max_ticks=200000)
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        assert rig.progress.interruptions[0].cause.startswith("e-stop pressed")
        assert rig.progress.interruptions[0].stop is None  # it was driving, not dwelling


def test_estop_while_dwelling_keeps_the_dwell_exact() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        rig.world.set_input("estop_pressed", True)
        hit = rig.tick()
        assert hit.tip == "Hold safe" and not hit.lamp_energised and hit.delivered_s[0] == 1.0 + DT_S
        rig.tick_n(30)
        rig.world.set_input("estop_pressed", False)
        _rearm(rig, unattended=True)
        rig.run_to_end()
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        assert rig.progress.outcome == "complete"


def test_silent_safety_inputs_fault_after_three_periods_and_the_mission_recovers() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        last_seen_s = rig.clock.now()
        rig.world.silence("safety", 5.0)
        limit_s = 3 * rig.drivers.safety.period_s
        lit = rig.tick_until(lambda r: not r.lamp_on() or r.clock.now() - last_seen_s > limit_s + 1e-9)
        # the lamp stayed on while the inputs were younger than 3 periods, and went off in
        # the first tick in which they were older
        assert lit.t_s - last_seen_s > limit_s
        assert lit.t_s - DT_S - last_seen_s <= limit_s
        assert all(r.lamp_energised for r in rig.history if last_seen_s < r.t_s < lit.t_s)
        assert not lit.lamp_energised and lit.tip == "Hold safe"
        assert any("input stale" in h for h in lit.hazards)
        assert any(h.startswith("driver safety fault: silent") for h in lit.hazards)
        held = rig.tick_until(lambda r: r.hazards() == [], max_ticks=200)
        assert held.t_s >= last_seen_s + 5.0
        assert all(not r.lamp_energised for r in rig.history if r.index >= lit.index)
        assert held.tip == "Clear time"
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)


def test_silent_lamp_relay_is_held_and_switched_off_once_it_answers() -> None:
    """A lamp that stops answering cannot be switched off (the relay holds); the tree
    holds the mission without crashing and switches the lamp off as soon as it answers."""
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        rig.world.silence("lamp", 2.0)
        fault = rig.tick_until(lambda r: r.tip() == "Hold safe", max_ticks=20)
        assert any(h.startswith("driver lamp fault") for h in fault.hazards)
        assert fault.lamp_commanded is LampState.OFF  # the intent is recorded
        answered = rig.tick_until(lambda r: not r.lamp_on(), max_ticks=100)
        assert answered.t_s >= fault.t_s
        assert answered.tip == "Hold safe"
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)


def test_unplugged_beacon_while_lit_holds_without_an_exception() -> None:
    with make_rig() as rig:
        _dwell_until(rig, 0, 1.0)
        rig.world.unplug("beacon", 1.0)
        hit = rig.tick()
        assert hit.tip == "Hold safe" and not hit.lamp_energised
        assert any(h.startswith("driver beacon disconnected") for h in hit.hazards)
        rig.run_to_end()
        assert rig.progress.outcome == "complete"


def test_battery_low_switches_the_lamp_off_and_docks() -> None:
    with make_rig() as rig:
        before = _dwell_until(rig, 1, 1.0)
        rig.world.set_battery_fraction(0.05)
        hit = rig.tick()
        assert not hit.lamp_energised and hit.lamp_commanded is LampState.OFF
        assert hit.tip == "Battery low: lamp off, dock"
        assert hit.delivered_s == tuple(v + (DT_S if i == 1 else 0.0) for i, v in enumerate(before.delivered_s))
        end = rig.run_to_end()
        assert end.status is Status.SUCCESS
        assert rig.progress.outcome == "partial: battery low, returned to dock"
        assert all(not r.lamp_energised for r in rig.history if r.index >= hit.index)
        pose = rig.world.pose()
        assert pose.x_m == pytest.approx(1.0, abs=0.1) and pose.y_m == pytest.approx(1.0, abs=0.1)
        assert rig.progress.stops[1].delivered_s == 1.0 + DT_S and rig.progress.stops[2].delivered_s == 0.0


def test_preflight_refuses_a_battery_too_low_for_the_plan() -> None:
    with make_rig(battery_fraction=0.12) as rig:
        end = rig.run_to_end(max_ticks=20)
        assert end.tip == "Idle" and not end.lamp_energised
        outcome = rig.progress.outcome
        assert outcome is not None and outcome.startswith("aborted: preflight: battery 12% is less than the")
        assert rig.lamp_on_commands() == []


def test_preflight_refuses_a_lamp_over_its_hours() -> None:
    policy = SafetyPolicy(**{**FAST_POLICY.__dict__, "hours_limit": 0.0})
    with make_rig(policy=policy) as rig:
        rig.run_to_end(max_ticks=20)
        assert rig.progress.outcome == "aborted: preflight: lamp hours 0.0 at or over the limit 0"
        assert rig.lamp_on_commands() == []


def test_a_hazard_that_never_clears_aborts_for_safety_after_max_hold() -> None:
    with make_rig(max_hold_s=3.0) as rig:
        hit_at = _dwell_until(rig, 0, 1.0)
        rig.world.set_input("door_closed", False)
        rig.run_to_end(max_ticks=200)
        assert rig.progress.outcome == "aborted for safety: hazard did not clear within 3 s: door open"
        assert rig.clock.now() - hit_at.t_s == pytest.approx(3.0 + DT_S, abs=DT_S)
        assert not rig.lamp_on()


def test_a_lamp_that_fails_to_switch_on_holds_and_rearms_instead_of_aborting() -> None:
    with make_rig() as rig:
        countdown = rig.tick_until_tip("Countdown")
        # the lamp stops answering just before the countdown ends (not yet faulted by silence)
        rig.tick_until(lambda r: r.clock.now() >= countdown.t_s + FAST_POLICY.countdown_s - 2 * DT_S)
        silent_at = rig.clock.now()
        rig.world.silence("lamp", 1.0)
        failed = rig.tick_until(lambda r: bool(r.sink.of("lamp_refused")), max_ticks=5)
        assert failed.tip == "Lamp on" and not failed.lamp_energised and failed.outcome is None
        assert rig.sink.of("lamp_refused")[0]["reason"].startswith("lamp on failed: lamp: no answer to 'lamp on'")
        held = rig.tick()
        assert held.tip == "Hold safe"
        assert any(h.startswith("lamp not switched on: lamp on failed") for h in held.hazards)
        clear = rig.tick_until_tip("Clear time", max_ticks=100)
        assert clear.t_s >= silent_at + 1.0  # held until the lamp answers again
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        assert [s.delivered_s for s in rig.progress.stops] == list(DWELL_S)
        assert all(c.inputs["door_closed"] for c in rig.lamp_on_commands())


def test_an_arm_sent_while_lit_does_not_confirm_the_next_arming() -> None:
    """A stale confirmation (sent during the dwell) is not used after an interruption:
    the operator is asked again."""
    with make_rig(unattended=False) as rig:
        rig.tick_until_tip("Confirm")
        rig.ctx.operator.send("arm")
        _dwell_until(rig, 0, 1.0)
        rig.ctx.operator.send("arm")
        rig.tick()
        rig.world.set_input("door_closed", False)
        assert rig.tick().tip == "Hold safe"
        rig.world.set_input("door_closed", True)
        confirm = rig.tick_until_tip("Confirm")
        waiting = rig.tick_n(30)
        assert all(r.tip == "Confirm" and not r.lamp_energised for r in waiting)
        assert [f["by"] for f in rig.sink.of("confirmed")] == ["operator"]
        assert confirm.t_s < waiting[-1].t_s


def test_a_confirmation_pre_empted_by_a_hazard_is_dropped() -> None:
    with make_rig(unattended=False) as rig:
        rig.tick_until_tip("Confirm")
        rig.ctx.operator.send("arm")
        rig.world.set_input("motion", True)  # seen in the same tick as the confirmation
        assert rig.tick().tip == "Hold safe"
        assert not rig.ctx.operator.confirmed and not rig.ctx.operator.awaiting_confirmation
        rig.world.set_input("motion", False)
        rig.tick_until_tip("Confirm")
        assert all(r.tip == "Confirm" for r in rig.tick_n(30))
