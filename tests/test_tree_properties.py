"""Properties of the mission tree over random hazard sequences (hypothesis), and the
cost of a tick.

Over any sequence of door / motion / e-stop toggles at random ticks:

* the lamp is never commanded on while a hazard is present;
* in every tick that starts with a hazard present (in particular the tick it is first
  seen) the lamp ends switched off and commanded off;
* every lamp-on comes after the room was hazard-free for the clear time and the
  countdown;
* each stop's delivered dwell never decreases and never exceeds its planned dwell,
  and grows only while the lamp is on at that stop.
"""

from __future__ import annotations

import statistics
import time

import py_trees
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import LampState
from tests.tree_rig import DT_S, clean_blackboard, make_rig
from trees.context import SafetyPolicy

__all__ = ["clean_blackboard"]

INPUTS = ("door_closed", "motion", "estop_pressed")
SAFE = {"door_closed": True, "motion": False, "estop_pressed": False}
N_TICKS = 600
POLICY = SafetyPolicy(clear_time_s=0.5, countdown_s=0.5, warmup_s=0.25, cooldown_s=1.0, unattended=True)
DWELL_S = (2.0, 1.5, 1.0)


def _hazardous(inputs: dict[str, bool]) -> bool:
    return any(inputs[k] != v for k, v in SAFE.items())


#: Hazard pulses: (first tick, length in ticks, input); short ones, so the lamp comes
#: on between them and many hazards arrive while it is on.
pulses = st.lists(
    st.tuples(
        st.integers(min_value=0, max_value=N_TICKS - 1),
        st.integers(min_value=1, max_value=60),
        st.sampled_from(INPUTS),
    ),
    max_size=8,
)


def _inputs_at(tick: int, pulses: list[tuple[int, int, str]]) -> dict[str, bool]:
    inputs = dict(SAFE)
    for start, length, name in pulses:
        if start <= tick < start + length:
            inputs[name] = not SAFE[name]
    return inputs


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(pulses=pulses)
def test_random_hazard_sequences_keep_the_lamp_safe_and_the_dwell_monotone(pulses: list[tuple[int, int, str]]) -> None:
    py_trees.blackboard.Blackboard.clear()
    with make_rig(policy=POLICY, dwell_s=DWELL_S) as rig:
        planned = [s.planned_s for s in rig.progress.stops]
        prev_delivered = [0.0] * len(planned)
        last_hazard_t = rig.clock.now()  # the arming clock starts at the first tick
        for i in range(N_TICKS):
            for name, value in _inputs_at(i, pulses).items():
                if rig.world.inputs()[name] != value:
                    rig.world.set_input(name, value)
            inputs = rig.world.inputs()
            hazard = _hazardous(inputs)
            n_cmds = len(rig.lamp.commands)
            rig.world.step(rig.dt_s)
            if hazard:
                last_hazard_t = rig.clock.now()
            lit_before = rig.world.lamp_energised
            at_stop = rig.ctx.at_stop
            record = rig.tick(step=False)
            # no lamp-on command while a hazard is present
            for cmd in rig.lamp.commands[n_cmds:]:
                if cmd.on:
                    assert not _hazardous(cmd.inputs), cmd
                    assert cmd.t_s - last_hazard_t >= POLICY.clear_time_s + POLICY.countdown_s - 1e-9, (
                        "lamp on sooner than clear time + countdown after a hazard"
                    )
            if hazard:
                # switched off in this very tick (the tick the hazard is first seen, and every one after)
                assert not record.lamp_energised
                assert record.lamp_commanded is LampState.OFF
                assert record.tip in ("Hold safe", "Finished: idle")
            # dwell: monotone, bounded, credited only at the stop with the lamp on
            delivered = list(record.delivered_s)
            for k, (d, p, before) in enumerate(zip(delivered, planned, prev_delivered, strict=True)):
                assert before <= d <= p
                if d > before:
                    assert lit_before and at_stop == k, f"credit at stop {k} without the lamp on there"
                    assert d - before <= rig.dt_s + 1e-12
            prev_delivered = delivered
            if record.outcome is not None:
                break
        assert sum(prev_delivered) <= sum(planned)
        if record.outcome is not None:
            assert record.outcome == "complete" and prev_delivered == planned


def test_tick_cost_on_sim_drivers_median_under_1_ms() -> None:
    """The full tree's tick on sim drivers, timed around ``ticker.tick()`` over a dwell."""
    with make_rig(dwell_s=(600.0, 6.0, 5.0)) as rig:
        rig.tick_until(lambda r: r.tip() == "Dwell")
        costs_s: list[float] = []
        for _ in range(2000):
            rig.world.step(DT_S)
            t0 = time.perf_counter()
            rig.ticker.tick()
            costs_s.append(time.perf_counter() - t0)
        assert rig.tip() == "Dwell" and rig.lamp_on()
        median_s = statistics.median(costs_s)
        p90_s = sorted(costs_s)[int(0.9 * len(costs_s))]
        print(f"\ntick cost over a dwell (sim drivers): median {median_s * 1e3:.3f} ms, p90 {p90_s * 1e3:.3f} ms")
        assert median_s < 1e-3
