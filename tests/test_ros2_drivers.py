"""The ros2 drivers on a real ROS 2 graph (Fast DDS on loopback, this session's own domain):
the mission side's runtime and drivers against the test robot node (drivers.ros2.testbot)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import py_trees
import pytest

from drivers.base import Health, LampState
from drivers.clock import Clock, MonotonicClock
from drivers.errors import DriverConfigError
from drivers.registry import DriverContext, create
from drivers.ros2.drive import Ros2Drive
from drivers.ros2.lamp import Ros2Lamp
from drivers.ros2.runtime import SHARED_KEY, Ros2Runtime
from drivers.ros2.safety import Ros2Safety
from drivers.ros2.testbot import TestBot, TestBotSettings
from tests.ros2_rig import wait_for
from trees.context import Drivers, MissionContext, Operator, SafetyPolicy
from trees.progress import MissionProgress
from trees.sensors import ReadSensors


@pytest.fixture
def bot() -> Iterator[TestBot]:
    with TestBot(TestBotSettings()) as b:
        yield b


@pytest.fixture
def context() -> Iterator[DriverContext]:
    ctx = DriverContext(clock=MonotonicClock(), config_file="robot.toml")
    yield ctx
    runtime = ctx.shared.get(SHARED_KEY)
    assert runtime is None or not runtime.running, "a driver left the ROS 2 runtime running"


def _fresh(driver: Any) -> bool:
    report = driver.health()
    return bool(report.ok and report.last_seen_s is not None)


def _drivers(context: DriverContext, **tables: dict[str, Any]) -> dict[str, Any]:
    return {role: create(role, {"kind": "ros2", **table}, context) for role, table in tables.items()}


def test_missing_rclpy_is_one_line_naming_the_install(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in [m for m in sys.modules if m == "rclpy" or m.startswith(("rclpy.", "drivers.ros2."))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "rclpy", None)  # import rclpy raises ImportError
    ctx = DriverContext(clock=MonotonicClock(), config_file="robot.toml")
    with pytest.raises(DriverConfigError) as err:
        create("drive", {"kind": "ros2"}, ctx)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith("robot.toml: drivers.drive.kind = 'ros2': ")
    assert "pip install 'uvc-mission[ros2]'" in text


def test_sigint_leaves_the_ros_context_up_for_the_mission_handler() -> None:
    """SIGINT / SIGTERM are the mission's (its handler switches the lamp off over ROS): rclpy
    must not take them and shut the context down first."""
    import os
    import signal
    import time

    seen: list[int] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    runtime = Ros2Runtime("uvc_signals")
    runtime.acquire()
    try:
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.monotonic() + 2.0
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == [signal.SIGINT]
        time.sleep(0.3)  # rclpy's own handler, were it installed, shuts contexts down from a thread
        assert runtime._context.ok()  # still up: lamp-off and zero-twist messages can go out
    finally:
        signal.signal(signal.SIGINT, old)
        runtime.release()
    assert not runtime.running


def test_bad_topic_is_a_one_line_config_error(context: DriverContext) -> None:
    with pytest.raises(DriverConfigError, match=r"drivers.drive.cmd_vel_topic = 'cmd vel': must be a ROS 2 topic"):
        create("drive", {"kind": "ros2", "cmd_vel_topic": "cmd vel"}, context)


def test_drive_twist_odometry_stop_close_and_one_shared_runtime(bot: TestBot, context: DriverContext) -> None:
    d = _drivers(context, drive={"wheel_base_m": 0.5}, safety={})
    drive, safety = d["drive"], d["safety"]
    assert isinstance(drive, Ros2Drive) and isinstance(safety, Ros2Safety)
    assert drive.runtime is safety.runtime is context.shared[SHARED_KEY]
    drive.open()
    safety.open()
    runtime: Ros2Runtime = drive.runtime
    assert runtime.running
    wait_for("odometry", lambda: _fresh(drive), poll=drive.poll)
    wait_for("the bot to subscribe cmd_vel", lambda: runtime.subscribers_of("cmd_vel") >= 1)
    drive.set_wheel_velocity(0.2, 0.3)
    wait_for("the twist", lambda: bool(bot.cmd_vel) and bot.cmd_vel[-1][1:] == pytest.approx((0.25, 0.2)))
    wait_for("odometry to move", lambda: drive.odometry().x_m > 1.0 + 0.01, poll=drive.poll)
    assert drive.odometry().v_mps > 0
    drive.stop()
    wait_for("a zero twist on stop", lambda: bot.cmd_vel[-1][1:] == (0.0, 0.0))
    drive.set_body_velocity(0.1, 0.0)
    wait_for("motion again", lambda: bot.cmd_vel[-1][1:] == pytest.approx((0.1, 0.0)))
    safety.close()
    assert runtime.running  # the drive still uses it
    drive.close()
    wait_for("a zero twist on close", lambda: bot.cmd_vel[-1][1:] == (0.0, 0.0))
    assert not runtime.running


def test_silent_odometry_faults_the_drive(bot: TestBot, context: DriverContext) -> None:
    drive = _drivers(context, drive={"odom_timeout_s": 0.3})["drive"]
    with drive:
        wait_for("odometry", lambda: _fresh(drive), poll=drive.poll)
        bot.silenced.add("odom")
        wait_for("the drive to fault", lambda: not drive.health().ok, poll=drive.poll)
        report = drive.health()
        assert report.state is Health.FAULT
        assert "odometry on odom stale" in report.reason
        bot.silenced.discard("odom")
        wait_for("odometry back", lambda: _fresh(drive), poll=drive.poll)


def test_safety_inputs_polarity_and_staleness(bot: TestBot, context: DriverContext) -> None:
    # the door topic read inverted: `true` means open
    safety = _drivers(context, safety={"door_closed_when": False, "stale_after_s": 0.4})["safety"]
    with safety:
        wait_for("every input", lambda: safety.read().all_read() and _fresh(safety), poll=safety.poll)
        r = safety.read()
        assert (r.door_closed, r.motion, r.estop_pressed) == (False, False, False)  # the bot's door reads true
        bot.set_input("estop_pressed", True)
        wait_for("the e-stop", lambda: safety.read().estop_pressed is True, poll=safety.poll)
        bot.set_input("door_closed", False)
        wait_for("the door (inverted)", lambda: safety.read().door_closed is True, poll=safety.poll)
        bot.silenced.add("motion")
        wait_for("the motion input to go stale", lambda: not safety.health().ok, poll=safety.poll)
        assert "motion (safety/motion)" in safety.health().reason


def test_lamp_command_and_state(bot: TestBot, context: DriverContext) -> None:
    lamp = _drivers(context, lamp={})["lamp"]
    assert isinstance(lamp, Ros2Lamp)
    with lamp:
        wait_for("the lamp state", lambda: _fresh(lamp) and lamp.state() is LampState.OFF, poll=lamp.poll)
        wait_for("the bot to subscribe", lambda: lamp.runtime.subscribers_of("lamp/command") >= 1)
        lamp.on()
        wait_for("the lamp lit", lambda: lamp.state() is LampState.ON, poll=lamp.poll)
        assert bot.world.lamp_energised
        lamp.off()
        wait_for("the lamp dark", lambda: lamp.state() is LampState.OFF, poll=lamp.poll)
        bot.silenced.add("lamp/state")
        wait_for("the state to go stale", lambda: lamp.state() is LampState.UNKNOWN, poll=lamp.poll)
        assert not lamp.health().ok
    assert bot.lamp_commands[-1][1] is False  # close says off


def _tick(sensors: ReadSensors) -> list[str]:
    """One tick of the sensors behaviour; its hazards."""
    sensors.tick_once()
    return list(sensors.bb.hazards)


def _sensors_ctx(drivers: Drivers, clock: Clock) -> MissionContext:
    progress = MissionProgress(run_id="t", plan_hash="h", stops=[])
    return MissionContext(clock=clock, drivers=drivers, policy=SafetyPolicy(), progress=progress,
                          operator=Operator())


def test_estop_message_turns_the_lamp_off_in_the_same_tick(bot: TestBot, context: DriverContext) -> None:
    d = _drivers(context, drive={}, lamp={}, safety={})
    drivers = Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"])
    py_trees.blackboard.Blackboard.clear()
    sensors = ReadSensors(_sensors_ctx(drivers, context.clock))
    sensors.initialise()
    for drv in drivers.all():
        drv.open()
    try:
        wait_for("no hazard", lambda: not _tick(sensors))
        drivers.lamp.on()
        wait_for("the lamp lit", lambda: drivers.lamp.state() is LampState.ON, poll=drivers.lamp.poll)
        sensors.tick_once()
        assert sensors.bb.hazards == [] and drivers.lamp.commanded() is LampState.ON
        bot.set_input("estop_pressed", True)
        assert isinstance(drivers.safety, Ros2Safety)
        box = drivers.safety.topics()["safety/estop"]
        assert box is not None
        count = box.latest().count
        wait_for("the e-stop message", lambda: box.latest().count > count)
        sensors.tick_once()  # the first tick after the message: lamp off in it
        assert "e-stop pressed" in sensors.bb.hazards
        assert drivers.lamp.commanded() is LampState.OFF
        wait_for("lamp off at the lamp node", lambda: bot.lamp_commands[-1][1] is False)
        wait_for("zero twist at the base", lambda: bool(bot.cmd_vel) and bot.cmd_vel[-1][1:] == (0.0, 0.0))
    finally:
        for drv in drivers.all():
            drv.close()


def test_silent_odometry_turns_the_lamp_off(bot: TestBot, context: DriverContext) -> None:
    d = _drivers(context, drive={"odom_timeout_s": 0.3}, lamp={}, safety={})
    drivers = Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"])
    py_trees.blackboard.Blackboard.clear()
    sensors = ReadSensors(_sensors_ctx(drivers, context.clock))
    sensors.initialise()
    for drv in drivers.all():
        drv.open()
    try:
        wait_for("no hazard", lambda: not _tick(sensors))
        drivers.lamp.on()
        wait_for("the lamp lit", lambda: drivers.lamp.state() is LampState.ON, poll=drivers.lamp.poll)
        bot.silenced.add("odom")
        # waited for by name: on a loaded machine another input may go stale first
        wait_for("the odometry hazard", lambda: any("odometry on odom stale" in h for h in _tick(sensors)))
        assert drivers.lamp.commanded() is LampState.OFF
        wait_for("lamp off at the lamp node", lambda: bot.lamp_commands[-1][1] is False)
    finally:
        for drv in drivers.all():
            drv.close()

