"""Localisation (amcl_pose, the covariance gate on dwell credit) and the nav2 navigator
(topic interface: goal_pose, the action's status topic and cancel service) on a real
ROS 2 graph against the test robot node."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from drivers.base import LampState, NavState
from drivers.clock import MonotonicClock
from drivers.registry import DriverContext, create
from drivers.ros2.localisation import Ros2Localisation
from drivers.ros2.nav2 import Nav2Navigator, Nav2Settings
from drivers.ros2.runtime import runtime_for
from drivers.ros2.testbot import TestBot, TestBotSettings
from tests.ros2_rig import wait_for
from trees.context import Drivers, MissionContext, Operator, SafetyPolicy
from trees.progress import MissionProgress, StopProgress, StopStatus
from trees.tour import Dwell


@pytest.fixture
def context() -> DriverContext:
    return DriverContext(clock=MonotonicClock(), config_file="robot.toml")


def _bot(**kw: object) -> TestBot:
    return TestBot(TestBotSettings(**kw))  # type: ignore[arg-type]


@contextmanager
def _nav(context: DriverContext, **kw: object) -> Iterator[tuple[Nav2Navigator, Ros2Localisation]]:
    drive = create("drive", {"kind": "ros2"}, context)
    runtime = runtime_for(context.shared)
    loc = Ros2Localisation(context.clock, runtime, max_std_m=0.1)
    nav = Nav2Navigator(runtime, context.clock, drive, loc.pose, Nav2Settings(**kw))  # type: ignore[arg-type]
    drive.open()
    loc.open()
    nav.open()
    try:
        wait_for("a localisation fix", lambda: loc.pose() is not None)
        wait_for("Nav2's goal subscriber", lambda: runtime.subscribers_of("goal_pose") >= 1)
        wait_for("Nav2's cancel service", lambda: nav._cancel.service_is_ready())
        yield nav, loc
    finally:
        nav.close()
        loc.close()
        drive.close()
    assert not runtime.running


def _drive_to_end(nav: Nav2Navigator, timeout_s: float = 10.0) -> NavState:
    deadline = time.monotonic() + timeout_s
    while nav.update().state is NavState.RUNNING:
        assert time.monotonic() < deadline, "the navigator never ended"
        time.sleep(0.02)
    return nav.update().state


def test_interface_is_the_topics_without_nav2_msgs() -> None:
    from drivers.ros2 import nav2

    assert nav2.HAVE_NAV2_MSGS is False  # the registry's wheels have no nav2_msgs


def test_nav2_goal_succeeds_at_the_goal(context: DriverContext) -> None:
    with _bot(nav_speed_mps=1.0) as bot:
        with _nav(context) as (nav, loc):
            assert nav.interface == "topics"
            nav.start([[1.0, 1.0], [2.0, 1.5]], goal_heading_rad=0.5)
            assert _drive_to_end(nav) is NavState.SUCCEEDED
            assert bot.goals[-1] == pytest.approx((2.0, 1.5, 0.5))
            p = bot.world.pose()
            assert (p.x_m, p.y_m, p.yaw_rad) == pytest.approx((2.0, 1.5, 0.5), abs=2e-3)
            wait_for("localisation at the goal", lambda: abs((loc.pose() or nav.pose()).x_m - 2.0) < 0.01)
            # a second leg: the previous goal's id is not taken for the new one
            nav.start([[2.0, 1.5], [1.5, 1.5]])
            assert nav.update().state is NavState.RUNNING
            assert _drive_to_end(nav) is NavState.SUCCEEDED
            assert bot.goals[-1][:2] == pytest.approx((1.5, 1.5))


def test_nav2_abort_fails_the_leg(context: DriverContext) -> None:
    with _bot(nav_mode="abort", abort_after_s=0.2) as bot:
        with _nav(context) as (nav, _):
            nav.start([[1.0, 1.0], [3.0, 1.0]])
            assert _drive_to_end(nav) is NavState.FAILED
            assert nav.update().reason == "Nav2 aborted the goal"
            assert bot.cancels == 0  # nothing left to cancel
            wait_for("motors stopped", lambda: bool(bot.cmd_vel) and bot.cmd_vel[-1][1:] == (0.0, 0.0))


def test_nav2_silence_times_out_cancels_and_fails(context: DriverContext) -> None:
    with _bot(nav_mode="silent") as bot:
        with _nav(context, min_timeout_s=0.5, timeout_factor=0.0) as (nav, _):
            nav.start([[1.0, 1.0], [3.0, 1.0]])
            assert _drive_to_end(nav) is NavState.FAILED
            assert "still running after" in nav.update().reason
            wait_for("the cancel at Nav2", lambda: bot.cancels == 1)
            box = nav._status_box
            assert box is not None
            wait_for("the goal cancelled", lambda: any(st.status == 5 for st in getattr(
                box.latest().msg, "status_list", [])))


def test_nav2_no_server_fails_on_accept_timeout(context: DriverContext) -> None:
    with _bot(nav_mode="silent") as bot:
        with _nav(context, accept_timeout_s=0.3, goal_topic="nobody_listens") as (nav, _):
            nav.start([[1.0, 1.0], [3.0, 1.0]])
            assert _drive_to_end(nav) is NavState.FAILED
            assert nav.update().reason == "Nav2 accepted no goal within 0.3 s"
            assert bot.goals == []


def test_nav2_cancel_cancels_the_goal(context: DriverContext) -> None:
    with _bot(nav_mode="silent") as bot:
        with _nav(context) as (nav, _):
            nav.start([[1.0, 1.0], [3.0, 1.0]])
            wait_for("the goal accepted", lambda: nav._goal_status()[0] is not None)
            nav.cancel()
            assert nav.update().state is NavState.IDLE
            wait_for("the cancel at Nav2", lambda: bot.cancels == 1)


def test_localisation_pose_and_gate(context: DriverContext) -> None:
    with _bot(amcl_std_m=0.02) as bot:
        runtime = runtime_for(context.shared)
        loc = Ros2Localisation(context.clock, runtime, max_std_m=0.05, stale_after_s=0.5)
        assert loc.gate() == "no localisation on amcl_pose"
        loc.open()
        try:
            wait_for("a fix", lambda: loc.gate() is None)
            pose = loc.pose()
            assert pose is not None and (pose.x_m, pose.y_m) == pytest.approx((1.0, 1.0), abs=1e-9)
            bot.jump_localisation(0.5, 0.0, std_m=0.3)
            wait_for("the jump", lambda: loc.gate() is not None)
            assert loc.gate() == ("localisation uncertain: position std dev 0.300 m exceeds"
                                  " robot.localisation_error_m 0.05 m")
            assert (loc.pose() or pose).x_m == pytest.approx(1.5)
            bot.silenced.add("amcl_pose")
            wait_for("staleness", lambda: "stale" in (loc.gate() or ""))
        finally:
            loc.close()


def test_localisation_jump_mid_dwell_stops_crediting(context: DriverContext) -> None:
    """A dwell with the lamp confirmed on credits while AMCL is confident; after a jump
    (covariance beyond robot.localisation_error_m) it credits nothing, and the journal says
    so; once relocalised it credits again."""
    with _bot(amcl_std_m=0.02) as bot:
        d: dict[str, Any] = {role: create(role, {"kind": "ros2"}, context) for role in ("drive", "lamp", "safety")}
        drivers = Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"])
        loc = Ros2Localisation(context.clock, runtime_for(context.shared), max_std_m=0.05)
        events: list[tuple[str, dict[str, object]]] = []

        class Sink:
            def record(self, event: str, fields: dict[str, object], *, durable: bool) -> None:
                events.append((event, fields))

        stop = StopProgress(index=0, x_m=1.0, y_m=1.0, planned_s=600.0, status=StopStatus.ACTIVE)
        progress = MissionProgress(run_id="t", plan_hash="h", stops=[stop], sink=Sink())
        ctx = MissionContext(clock=context.clock, drivers=drivers, policy=SafetyPolicy(), progress=progress,
                             operator=Operator(), pose_source=lambda: loc.pose() or drivers.drive.odometry(),
                             credit_gate=loc.gate)
        ctx.at_stop = 0
        for drv in drivers.all():
            drv.open()
        loc.open()
        try:
            wait_for("a confident fix", lambda: loc.gate() is None)
            drivers.lamp.on()
            wait_for("the lamp lit", lambda: drivers.lamp.state() is LampState.ON, poll=drivers.lamp.poll)
            dwell = Dwell(ctx)
            dwell.tick_once()
            time.sleep(0.2)
            dwell.tick_once()
            credited = stop.delivered_s
            assert credited >= 0.2
            bot.jump_localisation(0.4, 0.0, std_m=0.3)
            wait_for("the jump", lambda: loc.gate() is not None)
            dwell.tick_once()  # sees the gate: the interval up to now was the last credited
            at_jump = stop.delivered_s
            time.sleep(0.3)
            drivers.lamp.poll()
            dwell.tick_once()
            dwell.tick_once()
            assert stop.delivered_s == at_jump  # nothing credited while uncertain
            gates = [f for e, f in events if e == "credit_gate"]
            assert gates and gates[-1]["credited"] is False
            assert "exceeds robot.localisation_error_m" in str(gates[-1]["reason"])
            bot.relocalise(std_m=0.02)
            wait_for("relocalised", lambda: loc.gate() is None)
            dwell.tick_once()
            time.sleep(0.2)
            drivers.lamp.poll()
            dwell.tick_once()
            assert stop.delivered_s > at_jump + 0.15
            assert [f["credited"] for e, f in events if e == "credit_gate"][-1] is True
        finally:
            loc.close()
            for drv in drivers.all():
                drv.close()


def test_pursuit_over_cmd_vel_steers_in_the_localisation_frame(context: DriverContext) -> None:
    """[navigator] kind = "pursuit" on a ros2 drive: pure pursuit on odometry, its map
    transform re-declared from amcl_pose at every update. The localisation says the robot is
    0.2 m further in x than its odometry: the goal is reached in the localisation's frame."""
    from drivers.navigator import DiffDriveNavigator, PursuitSettings
    from drivers.ros2.localisation import LocalisedNavigator

    with _bot() as bot:
        drive = create("drive", {"kind": "ros2"}, context)
        loc = Ros2Localisation(context.clock, runtime_for(context.shared))
        inner = DiffDriveNavigator(drive, context.clock,  # type: ignore[arg-type]
                                   PursuitSettings(arrival_tolerance_m=0.03, max_speed_mps=0.3))
        nav = LocalisedNavigator(inner, loc)
        drive.open()
        loc.open()
        try:
            bot.jump_localisation(0.2, 0.0)
            wait_for("the offset fix", lambda: abs((loc.pose() or nav.pose()).x_m - 1.2) < 1e-6, poll=drive.poll)
            wait_for("the bot to subscribe cmd_vel", lambda: loc.runtime.subscribers_of("cmd_vel") >= 1)
            assert nav.pose().x_m == pytest.approx(1.2, abs=1e-3)
            nav.start([[1.2, 1.0], [1.7, 1.0]])
            deadline = time.monotonic() + 15.0
            while (status := nav.update()).state is NavState.RUNNING:
                assert time.monotonic() < deadline, f"still running: {status.reason}"
                time.sleep(0.05)
            assert status.state is NavState.SUCCEEDED, status.reason
            wait_for("the base to stop", lambda: bot.world.wheel_speeds() == (0.0, 0.0))
            true = bot.world.pose()
            assert true.x_m == pytest.approx(1.5, abs=0.04)  # the map goal minus the localisation's offset
            assert nav.pose().x_m == pytest.approx(1.7, abs=0.04)
        finally:
            loc.close()
            drive.close()
