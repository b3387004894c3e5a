"""The sim world and the sim drivers: kinematics, collisions, odometry, devices,
battery, links going away, scripted events, configuration."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import Polygon, box

from drivers.base import SILENT_PERIODS, Health, LampState
from drivers.clock import MonotonicClock, SimClock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverTimeout
from drivers.registry import DriverContext, create
from drivers.sim.devices import SimBattery, SimBeacon, SimDrive, SimLamp, SimSafety, sim_drivers
from drivers.sim.scenario import Scenario, parse_scenario
from drivers.sim.world import BatterySpec, LinkState, RobotSpec, SimWorld
from tests.conftest import FIXTURES
from tests.shapes import as_polygon

#: A 6 x 4 m room with a 1 x 1 m pillar in the middle.
ROOM = Polygon([(0, 0), (6, 0), (6, 4), (0, 4)], holes=[[(2.5, 1.5), (3.5, 1.5), (3.5, 2.5), (2.5, 2.5)]])
INSTANT = RobotSpec(wheel_accel_mps2=None)


def _world(**kw: Any) -> SimWorld:
    kw.setdefault("robot", INSTANT)
    return SimWorld(SimClock(), ROOM, **kw)


def _run(world: SimWorld, seconds: float, dt_s: float = 0.05) -> None:
    for _ in range(round(seconds / dt_s)):
        world.step(dt_s)


# ----------------------------------------------------------------------------------
# kinematics and odometry
def test_straight_line_and_turn_in_place() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    world.command_wheels(0.2, 0.2)
    _run(world, 5.0)
    pose = world.pose()
    assert pose.x_m == pytest.approx(2.0, abs=1e-9)
    assert pose.y_m == pytest.approx(1.0, abs=1e-9)
    world.command_wheels(-0.1, 0.1)  # 0.2 m/s difference over 0.5 m -> 0.4 rad/s
    _run(world, 2.0)
    pose = world.pose()
    assert pose.yaw_rad == pytest.approx(0.8, abs=1e-9)
    assert (pose.x_m, pose.y_m) == pytest.approx((2.0, 1.0), abs=1e-9)
    assert world.distance_m == pytest.approx(1.0)
    odo = world.odometry()
    assert (odo.x_m, odo.y_m, odo.yaw_rad) == pytest.approx((2.0, 1.0, 0.8))
    assert odo.w_radps == pytest.approx(0.4)
    assert odo.t_s == pytest.approx(7.0)


def test_arc_matches_the_exact_circle() -> None:
    world = _world(start_pose=(3.0, 0.6, 0.0))
    world.command_wheels(0.15, 0.25)  # v = 0.2 m/s, w = 0.2 rad/s, radius 1 m
    _run(world, 2.5, dt_s=0.01)
    pose = world.pose()
    # exact: x = x0 + R sin(wt), y = y0 + R (1 - cos(wt))
    assert pose.x_m == pytest.approx(3.0 + math.sin(0.5), abs=1e-6)
    assert pose.y_m == pytest.approx(0.6 + 1 - math.cos(0.5), abs=1e-6)


def test_wheels_ramp_at_the_acceleration_limit() -> None:
    world = SimWorld(SimClock(), ROOM, start_pose=(1.0, 1.0, 0.0), robot=RobotSpec(wheel_accel_mps2=1.0))
    world.command_wheels(0.4, 0.4)
    world.step(0.2)
    assert world.wheel_speeds() == pytest.approx((0.2, 0.2))
    world.step(0.3)
    assert world.wheel_speeds() == pytest.approx((0.4, 0.4))
    world.command_wheels(0.0, 0.0)
    world.step(0.1)
    assert world.wheel_speeds() == pytest.approx((0.3, 0.3))
    world.step(1.0)
    assert world.wheel_speeds() == (0.0, 0.0)


def test_odometry_noise_is_seeded_and_drifts() -> None:
    poses = []
    for seed in (7, 7, 8):
        world = _world(start_pose=(0.6, 0.6, 0.0), wheel_noise_m_per_sqrt_m=0.01, seed=seed)
        world.command_wheels(0.3, 0.3)
        _run(world, 10.0)
        odo, true = world.odometry(), world.pose()
        assert (true.x_m, true.y_m) == pytest.approx((3.6, 0.6))  # noise is in the encoders, not the robot
        poses.append((odo.x_m, odo.y_m, odo.yaw_rad))
        assert math.hypot(odo.x_m - true.x_m, odo.y_m - true.y_m) > 1e-4
    assert poses[0] == poses[1]
    assert poses[0] != poses[2]


def test_encoder_counts_follow_the_wheels() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    drive = SimDrive("drive", world, counts_per_m=1000.0)
    with drive:
        drive.set_wheel_velocity(0.1, 0.2)
        _run(world, 1.0)
        drive.poll()
        assert drive.encoder_counts() == (100, 200)


# ----------------------------------------------------------------------------------
# collisions
def test_driving_into_a_wall_stops_at_the_footprint_and_counts_as_blocked() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    world.command_wheels(0.3, 0.3)
    _run(world, 20.0)
    pose = world.pose()
    assert pose.x_m == pytest.approx(6.0 - 0.4, abs=2e-3)  # stopped at the east wall
    assert pose.x_m <= 5.6 + 1e-9
    assert world.blocked and world.collisions == 1 and world.blocked_by == "wall"
    travel = world.encoder_travel_m()
    _run(world, 1.0)
    assert world.encoder_travel_m() == travel  # stalled wheels: encoders stand still
    assert world.wheel_speeds() == (0.0, 0.0)
    # turning in place against the wall works, and backing away clears the block
    world.command_wheels(-0.1, 0.1)
    _run(world, 1.0)
    assert world.pose().yaw_rad == pytest.approx(0.4, abs=1e-6)
    world.command_wheels(-0.2, -0.2)
    _run(world, 1.0)
    assert not world.blocked
    assert world.collisions == 1


def test_a_hole_is_an_obstacle() -> None:
    world = _world(start_pose=(1.0, 2.0, 0.0))
    world.command_wheels(0.3, 0.3)
    _run(world, 10.0)
    assert world.pose().x_m == pytest.approx(2.5 - 0.4, abs=2e-3)
    assert world.blocked_by == "wall"


def test_a_block_stops_the_robot_and_unblocking_frees_it() -> None:
    world = _world(start_pose=(1.0, 0.7, 0.0))
    world.add_block(3.0, 0.7, 0.2, "bin")
    world.command_wheels(0.3, 0.3)
    _run(world, 10.0)
    assert world.pose().x_m == pytest.approx(3.0 - 0.6, abs=2e-3)
    assert world.blocked_by == "block 'bin'"
    assert world.nearest_obstacle(2.4, 0.7) == "block 'bin'"
    world.remove_block("bin")
    _run(world, 2.0)
    assert world.pose().x_m > 2.9
    assert not world.blocked


def test_a_block_dropped_on_the_robot_lets_it_back_out_but_not_in() -> None:
    world = _world(start_pose=(2.0, 0.7, 0.0))
    world.add_block(2.3, 0.7, 0.2)  # overlaps the footprint
    world.command_wheels(0.1, 0.1)
    _run(world, 1.0)
    assert world.pose().x_m == pytest.approx(2.0)
    world.command_wheels(-0.1, -0.1)
    _run(world, 1.0)
    assert world.pose().x_m == pytest.approx(1.9)


def test_clearance_is_vectorised_and_exact_near_walls() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    world.add_block(5.0, 3.0, 0.25)
    got = world.clearance([[1.0, 0.3], [2.4, 2.0], [5.0, 3.5], [0.2, 3.9]])
    assert got == pytest.approx([0.3, 0.1, 0.25, 0.1])


def test_start_pose_must_fit() -> None:
    with pytest.raises(ValueError, match="outside the room"):
        SimWorld(SimClock(), ROOM, start_pose=(3.0, 2.0, 0.0))
    with pytest.raises(ValueError, match=r"0\.100 m from a wall, closer than the robot radius 0\.4 m"):
        SimWorld(SimClock(), ROOM, start_pose=(0.1, 2.0, 0.0))
    with pytest.raises(ValueError, match="start pose must be finite"):
        SimWorld(SimClock(), ROOM, start_pose=(math.nan, 2.0, 0.0))
    with pytest.raises(ValueError, match="no place for a robot"):
        SimWorld(SimClock(), box(0, 0, 0.5, 0.5))
    with pytest.raises(ValueError, match="valid, non-empty"):
        SimWorld(SimClock(), Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]))
    with pytest.raises(TypeError, match="SimClock"):
        SimWorld(MonotonicClock(), ROOM)  # type: ignore[arg-type]  # the error under test
    with pytest.raises(ValueError, match="battery_fraction"):
        SimWorld(SimClock(), battery_fraction=1.5)
    with pytest.raises(ValueError, match="wheel_noise"):
        SimWorld(SimClock(), wheel_noise_m_per_sqrt_m=-1.0)
    with pytest.raises(ValueError, match="radius_m"):
        RobotSpec(radius_m=0.0)
    with pytest.raises(ValueError, match="full_v"):
        BatterySpec(full_v=20.0, empty_v=21.0)
    with pytest.raises(ValueError, match="idle_w"):
        BatterySpec(idle_w=-1.0)


def test_default_start_is_inside_the_reachable_room() -> None:
    world = SimWorld(SimClock(), ROOM)
    p = world.pose()
    assert float(world.clearance([[p.x_m, p.y_m]])[0]) >= 0.4


# ----------------------------------------------------------------------------------
# time
def test_step_advances_the_clock_and_sync_catches_up() -> None:
    clock = SimClock(100.0)
    world = SimWorld(clock, ROOM, start_pose=(1.0, 1.0, 0.0), robot=INSTANT)
    assert world.step(0.5) == pytest.approx(100.5)
    world.command_wheels(0.2, 0.2)
    clock.sleep(2.0)  # someone else moved the clock
    assert world.pose().x_m == pytest.approx(1.0)
    world.sync()
    assert world.pose().x_m == pytest.approx(1.4)
    assert world.t_s == pytest.approx(102.5)
    with pytest.raises(ValueError, match="dt_s"):
        world.step(-1.0)


def test_an_event_inside_a_long_step_takes_effect_at_its_time() -> None:
    scenario = parse_scenario({"event": [{"kind": "estop_press", "at_s": 1.0}]})
    world = _world(start_pose=(1.0, 1.0, 0.0), scenario=scenario)
    world.command_wheels(0.2, 0.2)
    world.step(3.0)
    assert world.pose().x_m == pytest.approx(1.2)  # moved for 1 s, then motor power was cut
    assert world.estop_pressed
    world.command_wheels(0.2, 0.2)  # ignored while pressed
    world.step(1.0)
    assert world.pose().x_m == pytest.approx(1.2)
    assert [f.kind for f in world.fired] == ["estop_press"]
    assert world.fired[0].t_s == pytest.approx(1.0)


def test_world_is_safe_to_share_with_a_watchdog_thread() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    lamp = SimLamp("lamp", world)
    lamp.open()
    lamp.on()
    stop = threading.Event()

    def stepper() -> None:
        while not stop.is_set():
            world.step(0.01)

    t = threading.Thread(target=stepper)
    t.start()
    try:
        for _ in range(200):
            lamp.off()
            lamp.on()
        lamp.off()
    finally:
        stop.set()
        t.join()
    assert not world.lamp_energised
    # On-time never exceeds the time stepped (it may equal it: a starved stepper can
    # step only while the lamp is on), and the last "off" holds in the world.
    assert world.lamp_on_s <= world.t_s + 1e-9
    on_s, t_s = world.lamp_on_s, world.t_s
    world.step(0.01)
    assert world.lamp_on_s == on_s and world.t_s > t_s


# ----------------------------------------------------------------------------------
# devices
def test_lamp_switches_reads_back_and_counts_hours() -> None:
    world = _world()
    lamp = SimLamp("lamp", world, current_a=1.8, lamp_hours=10.0)
    assert lamp.state() is LampState.UNKNOWN
    with lamp:
        assert lamp.state() is LampState.OFF and lamp.sensor() == 0.0
        lamp.on()
        assert world.lamp_energised and lamp.state() is LampState.ON and lamp.sensor() == 1.8
        _run(world, 360.0, dt_s=1.0)
        lamp.off()
        assert not world.lamp_energised and lamp.state() is LampState.OFF
        assert lamp.lamp_hours == pytest.approx(10.1)
        assert world.lamp_on_s == pytest.approx(360.0)
        assert world.lamp_on_moving_s == 0.0
    assert lamp.sensor() is None


def test_silent_lamp_times_out_holds_its_relay_and_faults() -> None:
    world = _world()
    lamp = SimLamp("lamp", world, period_s=0.1)
    with lamp:
        lamp.on()
        world.silence("lamp", 2.0)
        with pytest.raises(DriverTimeout, match="no answer to 'lamp off'"):
            lamp.off()
        assert world.lamp_energised  # the relay holds
        assert lamp.health().state is Health.FAULT
        for _ in range(SILENT_PERIODS + 2):
            world.step(0.1)
            lamp.poll()
        assert lamp.health().state is Health.FAULT
        _run(world, 2.0, dt_s=0.1)
        lamp.poll()
        assert lamp.health().state is Health.OK
        lamp.off()
        assert not world.lamp_energised


def test_unplugged_lamp_drops_out_and_reads_unknown_until_replugged() -> None:
    world = _world()
    lamp = SimLamp("lamp", world)
    with lamp:
        lamp.on()
        world.unplug("lamp", 5.0)
        assert not world.lamp_energised  # the relay lost power
        lamp.poll()
        assert lamp.health().state is Health.DISCONNECTED
        assert lamp.state() is LampState.UNKNOWN
        with pytest.raises(DriverDisconnected, match="lamp: device unplugged for 5 s"):
            lamp.on()
        with pytest.raises(DriverDisconnected):
            lamp.off()
        _run(world, 5.0, dt_s=0.1)
        lamp.poll()
        assert lamp.health().state is Health.OK
        assert lamp.state() is LampState.OFF


def test_opening_a_gone_device_fails() -> None:
    world = _world()
    world.unplug("lamp")
    with pytest.raises(DriverDisconnected):
        SimLamp("lamp", world).open()
    world.silence("safety")
    with pytest.raises(DriverTimeout, match="no answer"):
        SimSafety("safety", world).open()
    world.restore("safety")
    with SimSafety("safety", world) as safety:
        assert safety.health().ok


def test_safety_inputs_are_read_with_their_times_and_go_stale_when_silent() -> None:
    world = _world()
    safety = SimSafety("safety", world, period_s=0.1)
    with safety:
        reading = safety.read()
        assert reading.all_read()
        assert (reading.door_closed, reading.motion, reading.estop_pressed) == (True, False, False)
        world.step(0.1)
        world.set_input("door_closed", False)
        world.set_input("motion", True)
        safety.poll()
        reading = safety.read()
        assert (reading.door_closed, reading.motion) == (False, True) and reading.door_read_s == pytest.approx(0.1)
        world.silence("safety")
        world.set_input("door_closed", True)
        _run(world, 1.0, dt_s=0.1)
        safety.poll()
        reading = safety.read()
        assert reading.door_closed is False and reading.door_read_s == pytest.approx(0.1)  # stale
        report = safety.health()
        assert report.state is Health.FAULT and "silent" in report.reason
    with pytest.raises(ValueError, match="unknown safety input"):
        world.set_input("window_open", True)


def test_drive_e_stop_cuts_motion_and_is_a_fault() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    with SimDrive("drive", world) as drive:
        drive.set_wheel_velocity(0.2, 0.2)
        world.step(0.5)
        world.set_input("estop_pressed", True)
        assert drive.faults() == ["e-stop pressed (motor power cut)"]
        assert drive.health().state is Health.FAULT
        drive.set_wheel_velocity(0.2, 0.2)
        world.step(0.5)
        assert world.pose().x_m == pytest.approx(1.1)
        world.set_input("estop_pressed", False)
        world.step(0.5)
        assert world.pose().x_m == pytest.approx(1.1)  # no motion until commanded again
        drive.poll()
        assert drive.health().ok


def test_silent_drive_stops_the_wheels_and_unplugged_drive_raises() -> None:
    world = _world(start_pose=(1.0, 1.0, 0.0))
    with SimDrive("drive", world, period_s=0.05) as drive:
        drive.set_wheel_velocity(0.2, 0.2)
        world.step(0.5)
        drive.poll()
        world.silence("drive")
        drive.set_wheel_velocity(0.2, 0.2)  # fire-and-forget: nobody listens
        world.step(0.5)
        assert world.pose().x_m == pytest.approx(1.1)
        drive.poll()
        assert drive.health().state is Health.FAULT
        assert drive.odometry().x_m == pytest.approx(1.1)
        world.restore("drive")
        world.unplug("drive")
        with pytest.raises(DriverDisconnected, match="drive: device unplugged"):
            drive.set_wheel_velocity(0.1, 0.1)
        assert drive.health().state is Health.DISCONNECTED
        drive.stop()  # safe at any time


def test_battery_drains_by_idle_drive_and_lamp_power() -> None:
    spec = BatterySpec(capacity_wh=100.0, idle_w=10.0, drive_w=40.0, lamp_w=50.0, full_v=25.0, empty_v=21.0)
    world = SimWorld(SimClock(), None, battery=spec, robot=INSTANT)
    battery = SimBattery("battery", world)
    with battery:
        _run(world, 3600.0, dt_s=10.0)  # idle: 10 Wh
        assert world.battery_fraction() == pytest.approx(0.9)
        world.set_lamp(True)
        _run(world, 1800.0, dt_s=10.0)  # +30 Wh
        world.set_lamp(False)
        world.command_wheels(0.1, 0.1)
        _run(world, 1800.0, dt_s=1.0)  # +25 Wh
        world.command_wheels(0.0, 0.0)
        battery.poll()
        reading = battery.read()
        assert reading.fraction == pytest.approx(0.35)
        assert reading.volts == pytest.approx(21.0 + 4.0 * 0.35)
        assert world.lamp_on_s == pytest.approx(1800.0)


def test_an_empty_battery_cuts_all_power_until_charged() -> None:
    spec = BatterySpec(capacity_wh=1.0, idle_w=36.0, lamp_w=0.0)
    world = SimWorld(SimClock(), None, battery=spec, robot=INSTANT)
    drivers = sim_drivers(world)
    for d in drivers.values():
        d.open()
    drivers["lamp"].on()
    drivers["beacon"].set(True)
    _run(world, 101.0, dt_s=1.0)  # 1 Wh at 36 W lasts 100 s
    assert world.power_lost and not world.lamp_energised and not world.beacon_on
    for d in drivers.values():
        d.poll()
        assert d.health().state is Health.DISCONNECTED, d.name
    assert world.link("lamp") is LinkState.UNPLUGGED
    assert "power lost" in world.link_reason("lamp")
    world.set_lamp(True)
    assert not world.lamp_energised
    world.set_battery_fraction(0.5)
    for d in drivers.values():
        d.poll()
        assert d.health().ok, d.name
    assert [f.kind for f in world.fired][-3:] == ["power_lost", "battery_set", "power_restored"]
    for d in drivers.values():
        d.close()


def test_beacon_lights_and_goes_dark_when_unplugged() -> None:
    world = _world()
    with SimBeacon("beacon", world) as beacon:
        beacon.set(True)
        assert world.beacon_on
        world.unplug("beacon")
        assert not world.beacon_on
        with pytest.raises(DriverDisconnected):
            beacon.set(True)


def test_link_api_rejects_unknown_roles_and_bad_durations() -> None:
    world = _world()
    with pytest.raises(ValueError, match="unknown role"):
        world.silence("wheels")
    with pytest.raises(ValueError, match="duration_s"):
        world.unplug("lamp", -1.0)
    with pytest.raises(ValueError, match="unknown role"):
        SimLamp("lamp", world, role="wheels")


# ----------------------------------------------------------------------------------
# scripted events
def _scenario(*events: dict[str, object]) -> Scenario:
    return parse_scenario({"name": "t", "event": list(events)})


def test_timed_events_fire_on_the_clock_and_undo_after_their_duration() -> None:
    scenario = _scenario(
        {"kind": "door_open", "at_s": 120.0, "duration_s": 30.0},
        {"kind": "motion", "at_s": 10.0},
        {"kind": "motion_clear", "at_s": 12.0},
        {"kind": "driver_unplug", "at_s": 5.0, "role": "beacon", "duration_s": 1.0},
        {"kind": "battery_set", "at_s": 0.0, "fraction": 0.4},
    )
    world = _world(scenario=scenario)
    assert world.battery_fraction() == pytest.approx(0.4)  # at_s = 0 applies at creation
    _run(world, 5.0, dt_s=0.5)
    assert world.link("beacon") is LinkState.UNPLUGGED
    _run(world, 1.0, dt_s=0.5)
    assert world.link("beacon") is LinkState.OK
    _run(world, 4.5, dt_s=0.5)
    assert world.motion
    _run(world, 2.0, dt_s=0.5)
    assert not world.motion
    _run(world, 119.95 - 12.5, dt_s=0.05)
    assert world.door_closed
    world.step(0.05)
    assert not world.door_closed
    _run(world, 30.0, dt_s=0.05)
    assert world.door_closed
    kinds = [(f.kind, round(f.t_s, 6)) for f in world.fired]
    assert ("door_open", 120.0) in kinds and ("door_close", 150.0) in kinds
    assert world.pending() == []


def test_scenario_origin_can_be_set() -> None:
    clock = SimClock(1000.0)
    scenario = _scenario({"kind": "door_open", "at_s": 10.0})
    world = SimWorld(clock, ROOM, scenario=scenario, scenario_t0_s=995.0)
    world.step(4.9)
    assert world.door_closed
    world.step(0.1)
    assert not world.door_closed


def test_stop_and_dwell_triggers() -> None:
    scenario = _scenario(
        {"kind": "door_open", "at_stop": 1, "after_dwell_s": 30.0},
        {"kind": "estop_press", "at_stop": 2, "after_s": 5.0},
        {"kind": "motion", "at_stop": 2},
    )
    world = _world(scenario=scenario)
    world.notify(stop_index=0, dwell_elapsed_s=100.0)
    assert world.door_closed
    world.notify(stop_index=1)
    world.notify(stop_index=1, dwell_elapsed_s=29.9)
    assert world.door_closed
    world.notify(stop_index=1, dwell_elapsed_s=30.0)
    assert not world.door_closed
    world.notify(stop_index=2)
    assert world.motion and not world.estop_pressed
    world.step(4.9)
    assert not world.estop_pressed
    world.step(0.1)
    assert world.estop_pressed
    assert world.pending() == []
    with pytest.raises(ValueError, match="stop_index"):
        world.notify(stop_index=-1)


def test_phase_triggers_are_cancelled_when_the_phase_ends_early_and_rearmed() -> None:
    scenario = _scenario({"kind": "motion", "at_phase": "countdown", "after_s": 3.0, "duration_s": 1.0})
    world = _world(scenario=scenario)
    world.notify(phase="preflight")
    world.step(5.0)
    world.notify(phase="countdown")
    world.step(2.0)
    world.notify(phase="hold")  # countdown aborted before 3 s
    world.step(5.0)
    assert not world.motion
    assert len(world.pending()) == 1
    world.notify(phase="countdown")
    world.step(2.9)
    assert not world.motion
    world.step(0.1)
    assert world.motion
    world.step(1.0)
    assert not world.motion
    assert world.pending() == []


def test_a_block_on_a_stop_waits_for_the_stops() -> None:
    scenario = _scenario(
        {"kind": "block", "at_s": 0.0, "stop": 1, "radius_m": 0.3, "name": "cart"},
        {"kind": "block", "at_s": 0.0, "stop": 9, "radius_m": 0.3, "name": "ghost"},
        {"kind": "unblock", "at_s": 10.0, "name": "cart"},
    )
    world = _world(scenario=scenario)
    assert world.blocks() == {}
    world.set_stops([[1.0, 1.0], [5.0, 3.0]])
    assert world.blocks() == {"cart": (5.0, 3.0, 0.3)}
    assert "block_skipped" in [f.kind for f in world.fired]
    world.step(10.0)
    assert world.blocks() == {}
    with pytest.raises(ValueError, match="stops_xy"):
        world.set_stops([1.0, 2.0])


def test_timed_block_and_silence_end_by_themselves() -> None:
    scenario = _scenario(
        {"kind": "block", "at_s": 1.0, "x_m": 1.0, "y_m": 3.0, "radius_m": 0.2, "duration_s": 2.0},
        {"kind": "driver_silent", "at_s": 1.0, "role": "safety", "duration_s": 2.0},
        {"kind": "estop_press", "at_s": 1.0, "duration_s": 2.0},
    )
    world = _world(scenario=scenario)
    world.step(1.5)
    assert "block0" in world.blocks() and world.link("safety") is LinkState.SILENT and world.estop_pressed
    world.step(1.5)
    assert world.blocks() == {} and world.link("safety") is LinkState.OK and not world.estop_pressed


def test_shipped_scenarios_run_in_the_hri_lab() -> None:
    import json

    from shapely.geometry import shape

    room = as_polygon(
        shape(json.loads((FIXTURES / "maps" / "hri_lab_polygon.geojson").read_text())["features"][0]["geometry"])
    )
    for path in sorted((FIXTURES / "scenarios").glob("*.toml")):
        world = SimWorld.from_settings(SimClock(), room, {"scenario": str(path)}, file=None)
        world.set_stops([[1.0, -2.1], [0.0, 0.0], [1.0, 0.0]])
        # the HRI Lab plan's first dwells (issue 13: its stops 1 and 2 dwell 3.9 s and 20.8 s)
        for k, planned_s in enumerate((79.0, 3.9, 20.8)):
            world.notify(stop_index=k, phase="countdown" if k == 0 else "dwell")
            for _ in range(40):
                world.step(5.0)
                world.notify(stop_index=k, dwell_elapsed_s=min(5.0 * _, planned_s), dwell_planned_s=planned_s)
        assert world.pending() == [], path.name


# ----------------------------------------------------------------------------------
# configuration
def _ctx(world: SimWorld | None, clock: SimClock | None = None) -> DriverContext:
    shared = {} if world is None else {"sim_world": world}
    return DriverContext(clock=clock or (world.clock if world else SimClock()), config_file="m.toml", shared=shared)


@pytest.mark.parametrize(
    ("role", "cls"), [
        ("drive", SimDrive), ("lamp", SimLamp), ("safety", SimSafety), ("battery", SimBattery), ("beacon", SimBeacon)
    ]
)
def test_registry_builds_every_sim_driver(role: str, cls: type) -> None:
    world = _world()
    driver = create(role, {"kind": "sim", "period_s": 0.2}, _ctx(world))
    assert isinstance(driver, cls) and driver.period_s == 0.2 and driver.name == role
    with driver:
        assert driver.health().ok


def test_registry_reads_lamp_and_drive_settings() -> None:
    world = _world()
    lamp = create("lamp", {"kind": "sim", "lamp_hours": 12, "current_a": 1.5}, _ctx(world))
    assert isinstance(lamp, SimLamp) and lamp.lamp_hours == 12.0 and lamp.current_a == 1.5
    drive = create("drive", {"kind": "sim", "counts_per_m": 2048}, _ctx(world))
    assert isinstance(drive, SimDrive) and drive.counts_per_m == 2048.0
    assert drive.wheel_base_m == world.robot.wheel_base_m


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        ({"kind": "sim", "period": 0.1}, "m.toml: drivers.lamp.period = 0.1: unknown setting (did you mean period_s?)"),
        (
            {"kind": "sim", "period_s": True},
            "m.toml: drivers.lamp.period_s = True: must be a positive number of seconds"
        ),
        ({"kind": "sim", "current_a": 0}, "m.toml: drivers.lamp.current_a = 0.0: must be a positive number"),
        (
            {"kind": "sim", "period_s": -1.0},
            "m.toml: drivers.lamp.period_s = -1.0: must be a positive number of seconds"
        ),
        ({"kind": "sim", "lamp_hours": -1}, "m.toml: drivers.lamp.lamp_hours = -1.0: must be a number >= 0"),
        ({"kind": "sim", "current_a": "lots"}, "m.toml: drivers.lamp.current_a = 'lots': must be a positive number"),
    ],
)
def test_bad_sim_driver_settings_are_one_line(settings: dict[str, object], expected: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        create("lamp", settings, _ctx(_world()))
    assert str(info.value) == expected


def test_sim_drivers_need_the_world_on_the_same_clock() -> None:
    with pytest.raises(DriverConfigError) as info:
        create("drive", {"kind": "sim"}, _ctx(None))
    assert str(info.value) == (
        "m.toml: drivers.drive.kind = 'sim': the sim driver runs only in a dry run (uvc run --dry-run,"
        " uvc console --dry-run); to run on the robot, configure its real driver for this role"
    )
    with pytest.raises(DriverConfigError, match="another clock"):
        create("safety", {"kind": "sim"}, _ctx(_world(), clock=SimClock()))


def test_world_from_settings(tmp_path: Path) -> None:
    (tmp_path / "s.toml").write_text('[[event]]\nat_s = 2.0\nkind = "door_open"\n')
    settings = {
        "start_x_m": 1.0,
        "start_y_m": 1.0,
        "start_yaw_rad": 0.5,
        "robot_radius_m": 0.3,
        "wheel_base_m": 0.4,
        "max_wheel_speed_mps": 0.6,
        "wheel_accel_mps2": 1.5,
        "wheel_noise_m_per_sqrt_m": 0.001,
        "seed": 3,
        "battery_capacity_wh": 500,
        "battery_idle_w": 15,
        "battery_drive_w": 50,
        "battery_lamp_w": 60,
        "battery_full_v": 25.0,
        "battery_empty_v": 22.0,
        "battery_fraction": 0.8,
        "arrival_error_m": 0.07,
        "scenario": "s.toml",
    }
    world = SimWorld.from_settings(SimClock(), ROOM, settings, file=str(tmp_path / "mission.toml"))
    assert world.pose().yaw_rad == pytest.approx(0.5)
    assert world.robot == RobotSpec(0.3, 0.4, 0.6, 1.5)
    assert world.battery.capacity_wh == 500.0 and world.battery_fraction() == pytest.approx(0.8)
    assert world.arrival_error_m == 0.07 and world.seed == 3
    world.step(2.0)
    assert not world.door_closed


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        ({"robot_radius": 0.3}, "m.toml: sim.robot_radius = 0.3: unknown setting (did you mean robot_radius_m?)"),
        ({"robot_radius_m": 0}, "m.toml: sim.robot_radius_m = 0.0: must be a positive number"),
        ({"battery_fraction": 2}, "m.toml: sim.battery_fraction = 2.0: must be a number within [0, 1]"),
        ({"battery_idle_w": -2}, "m.toml: sim.battery_idle_w = -2.0: must be a non-negative number"),
        ({"seed": 1.5}, "m.toml: sim.seed = 1.5: must be an integer"),
        ({"seed": True}, "m.toml: sim.seed = True: must be an integer"),
        ({"wheel_base_m": "wide"}, "m.toml: sim.wheel_base_m = 'wide': must be a positive number"),
        ({"wheel_base_m": True}, "m.toml: sim.wheel_base_m = True: must be a positive number"),
        ({"battery_lamp_w": float("nan")}, "m.toml: sim.battery_lamp_w = nan: must be a finite number"),
        ({"battery_full_v": 20.0}, "m.toml: sim.battery_full_v = 20.0: must be above battery_empty_v"),
        ({"start_x_m": 1.0}, "m.toml: sim.start_y_m: missing"),
        ({"start_yaw_rad": 1.0}, "m.toml: sim.start_x_m: missing"),
        ({"start_x_m": False, "start_y_m": 2.0}, "m.toml: sim.start_x_m = False: must be a number"),
        ({"start_x_m": 0.1, "start_y_m": 2.0}, "m.toml: sim.start_x_m: start pose (0.1, 2) is 0.100 m from a wall"),
        ({"scenario": ""}, "m.toml: sim.scenario = '': must be a non-empty string"),
        ({"arrival_error_m": -0.1}, "m.toml: sim.arrival_error_m = -0.1: must be a non-negative number"),
        ({"arrival_error_m": "some"}, "m.toml: sim.arrival_error_m = 'some': must be a non-negative number"),
    ],
)
def test_bad_world_settings_are_one_line(settings: dict[str, object], expected: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        SimWorld.from_settings(SimClock(), ROOM, settings, file="m.toml")
    assert str(info.value).startswith(expected), str(info.value)
