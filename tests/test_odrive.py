"""ODriveDrive / ODriveBattery on a python-can virtual bus against the ODrive fake.

The bus and the fake run in real time (short periods keep the suite fast); health
decisions read the injected clock, so the heartbeat-timeout tests use a SimClock and
move it by hand: the timeout is then exact, independent of the machine's load.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from drivers.base import SILENT_PERIODS, Health
from drivers.clock import MonotonicClock, SimClock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverError, DriverFault
from drivers.fakes.odrive_fake import ODriveFake
from drivers.protocols import cansimple as cs
from drivers.protocols.odrive import ODriveBattery, ODriveDrive, curve_fraction, valid_curve
from drivers.registry import DriverContext, create
from tests.rigs import DRIVE_RIGS
from tests.rigs_odrive import HEARTBEAT_PERIOD_S, ODriveRig, assert_released, new_channel, odrive_rig

DBC_PATH = Path(__file__).resolve().parents[1] / "sim_fixtures" / "protocols" / "odrive-cansimple.dbc"
HB = HEARTBEAT_PERIOD_S
WHEEL_CIRCUMFERENCE_M = math.pi * 0.165
GEAR = 2.0


@pytest.fixture(autouse=True)
def nothing_left_open() -> Iterator[None]:
    before = {t.ident for t in threading.enumerate()}
    yield
    deadline = time.monotonic() + 2.0
    while True:
        extra = [t.name for t in threading.enumerate() if t.ident not in before and t.is_alive()]
        if not extra:
            break
        assert time.monotonic() < deadline, f"threads left running: {extra}"
        time.sleep(0.01)
    leftover = [c for c in can.interfaces.virtual.channels if str(c).startswith("uvc-odrive-")]
    assert not leftover, f"virtual channels left open: {leftover}"


def wait_for(predicate: Callable[[], bool], timeout_s: float = 2.0, poll: Callable[[], None] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.005)
        if poll is not None:
            poll()


def started(rig: ODriveRig) -> ODriveFake:
    """Open the rig's driver and wait until both axes are in closed loop and heard."""
    rig.driver.open()
    fake: ODriveFake = rig.extra["fake"]
    wait_for(lambda: all(a.axis_state == cs.AxisState.CLOSED_LOOP_CONTROL for a in rig.driver.axes().values()))
    wait_for(lambda: all(a.pos_turns is not None for a in rig.driver.axes().values()))
    return fake


def heartbeats(rig: ODriveRig) -> int:
    return sum(a.heartbeats for a in rig.driver.axes().values())


def test_registered_as_drive_rig() -> None:
    assert "odrive-can" in DRIVE_RIGS
    with DRIVE_RIGS["odrive-can"]() as rig:
        started(rig)
        rig.driver.set_wheel_velocity(0.2, -0.1)
        wait_for(lambda: rig.wheel_speeds() != (0.0, 0.0), poll=rig.pump)
        left, right = rig.wheel_speeds()
        assert left == pytest.approx(0.2, abs=1e-6) and right == pytest.approx(-0.1, abs=1e-6)


# -- frames on the wire, checked with ODrive's DBC -------------------------------------
def test_every_frame_sent_decodes_with_the_dbc_to_the_intended_values() -> None:
    dbc = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(dbc, cantools.database.can.Database)
    with odrive_rig() as rig:
        fake = started(rig)
        drive = rig.driver
        drive.set_wheel_velocity(0.2, -0.1)
        rig.pump()
        drive.stop()
        drive.estop()
        drive.clear_errors()
        drive.close()
        frames = fake.received()

    left_vel = 0.2 / WHEEL_CIRCUMFERENCE_M * GEAR  # turns/s of the left motor
    right_vel = -(-0.1 / WHEEL_CIRCUMFERENCE_M * GEAR)  # mirrored right motor
    per_node: dict[int, list[tuple[str, Any]]] = {0: [], 1: []}
    for msg in frames:
        assert not msg.is_extended_id and not msg.is_error_frame
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        if cmd == cs.Cmd.ESTOP:  # not in the DBC: documented layout, no payload
            assert msg.dlc == 0
            per_node[node].append(("Estop", None))
            continue
        if cmd == cs.Cmd.CLEAR_ERRORS:  # not in the DBC: 0.6 Identify = 0
            assert bytes(msg.data) == bytes(8)
            per_node[node].append(("Clear_Errors", None))
            continue
        message = dbc.get_message_by_frame_id(cmd)
        assert msg.dlc == message.length == 8
        assert not msg.is_remote_frame
        values = message.decode(bytes(msg.data), decode_choices=False)
        per_node[node].append((message.name, values))

    def vel(v: float) -> tuple[str, dict[str, object]]:
        return ("Set_Input_Vel", {"Input_Vel": pytest.approx(v, rel=1e-6), "Input_Torque_FF": 0.0})

    arm = [
        ("Set_Controller_Mode", {"Control_Mode": 2, "Input_Mode": 1}),
        vel(0.0),
        ("Set_Axis_State", {"Axis_Requested_State": 8}),
    ]
    for node, target in ((0, left_vel), (1, right_vel)):
        seq = per_node[node]
        assert seq[:3] == arm, seq[:3]
        i_estop = seq.index(("Estop", None))
        # between arming and the e-stop: setpoints only, the target while moving, then zero (stop)
        moving = seq[3:i_estop]
        assert {name for name, _ in moving} == {"Set_Input_Vel"}
        setpoints = [values["Input_Vel"] for _, values in moving]
        assert setpoints[0] == pytest.approx(target, rel=1e-6) and setpoints[-1] == 0.0
        assert all(s == 0.0 or s == pytest.approx(target, rel=1e-6) for s in setpoints)
        assert seq[i_estop + 1] == ("Clear_Errors", None)
        assert seq[i_estop + 2 : i_estop + 5] == arm  # clear_errors re-arms with a zero setpoint first
        assert seq[-2:] == [vel(0.0), ("Set_Axis_State", {"Axis_Requested_State": 1})]  # close idles
    # the mirrored right motor turns the other way for the same direction of travel
    assert left_vel > 0 and right_vel > 0


def test_battery_request_is_an_rtr_frame_the_dbc_names() -> None:
    dbc = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(dbc, cantools.database.can.Database)
    channel = new_channel()
    with ODriveFake(channel, nodes=(3,), heartbeat_period_s=HB) as fake:
        battery = ODriveBattery(
            "battery", MonotonicClock(), interface="virtual", channel=channel, node=3, curve=[[40, 0.0], [50, 1.0]]
        )
        with battery:
            battery.poll()
            wait_for(lambda: bool(fake.received()))
        (msg,) = [m for m in fake.received()]
    assert msg.is_remote_frame and msg.arbitration_id == 3 << 5 | 0x17
    assert dbc.get_message_by_frame_id(msg.arbitration_id & 0x1F).name == "Get_Vbus_Voltage"
    assert_released(channel)


# -- motion and odometry ---------------------------------------------------------------
def test_wheel_speeds_reach_the_motors_with_sign_and_gear() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        rig.driver.set_wheel_velocity(0.25, 0.1)
        wait_for(lambda: fake.axis(1).vel_turns_s != 0.0, poll=rig.pump)
        assert fake.axis(0).vel_turns_s == pytest.approx(0.25 / WHEEL_CIRCUMFERENCE_M * GEAR, rel=1e-6)
        assert fake.axis(1).vel_turns_s == pytest.approx(-0.1 / WHEEL_CIRCUMFERENCE_M * GEAR, rel=1e-6)
        assert rig.driver.commanded_wheels() == (0.25, 0.1)


def test_setpoints_are_resent_every_poll_so_the_watchdog_stays_fed() -> None:
    watchdog_s = 0.25
    with odrive_rig(watchdog_timeout_s=watchdog_s) as rig:
        fake = started(rig)
        rig.driver.set_wheel_velocity(0.2, 0.2)
        t_end = time.monotonic() + 3 * watchdog_s
        while time.monotonic() < t_end:
            rig.pump()
        assert fake.axis(0).error == 0 and fake.axis(0).closed_loop
        assert not any("WATCHDOG" in f for f in rig.driver.faults())
        assert fake.axis(0).setpoints >= 10


def travelled(fake: ODriveFake) -> tuple[float, float]:
    """Wheel travel (m) from the fake's own motor positions (right motor mirrored)."""
    return (
        fake.axis(0).pos_turns / GEAR * WHEEL_CIRCUMFERENCE_M,
        -fake.axis(1).pos_turns / GEAR * WHEEL_CIRCUMFERENCE_M,
    )


def test_odometry_follows_encoder_positions_even_across_lost_frames() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        drive = rig.driver
        start = drive.odometry()
        drive.set_wheel_velocity(0.3, 0.3)
        for _ in range(5):
            rig.pump()
        fake.go_silent()  # encoder frames are lost for a while ...
        for _ in range(3):
            rig.pump()
        fake.go_silent(silent=False)  # ... and come back
        for _ in range(5):
            rig.pump()
        drive.stop()
        wait_for(lambda: fake.axis(0).vel_turns_s == 0.0 and fake.axis(1).vel_turns_s == 0.0, poll=rig.pump)
        time.sleep(0.05)
        left_m, right_m = travelled(fake)
        travelled_m = 0.5 * (left_m + right_m)
        wait_for(lambda: abs(drive.odometry().x_m - start.x_m - travelled_m) < 1e-4)
        odo = drive.odometry()
        assert travelled_m > 0.05
        # heading is exact from the positions; the wheels start and stop a few ms apart, so
        # the path is only nearly straight
        assert odo.yaw_rad == pytest.approx((right_m - left_m) / drive.wheel_base_m, abs=1e-6)
        assert abs(odo.y_m) < 0.01 * travelled_m


def test_odometry_turn_in_place() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        drive = rig.driver
        drive.set_body_velocity(0.0, 1.0)
        for _ in range(10):
            rig.pump()
        odo_moving = drive.odometry()
        assert odo_moving.w_radps == pytest.approx(1.0, rel=1e-5)
        drive.stop()
        wait_for(lambda: fake.axis(0).vel_turns_s == 0.0 and fake.axis(1).vel_turns_s == 0.0, poll=rig.pump)
        time.sleep(0.05)
        left_m, right_m = travelled(fake)
        expected_yaw = (right_m - left_m) / drive.wheel_base_m
        wait_for(lambda: abs(drive.odometry().yaw_rad - expected_yaw) < 1e-5)
        assert expected_yaw > 0.1
        odo = drive.odometry()
        assert math.hypot(odo.x_m, odo.y_m) < 1e-4


# -- supervision -----------------------------------------------------------------------
def test_heartbeat_stop_faults_after_three_periods_on_the_injected_clock() -> None:
    clock = SimClock(100.0)
    with odrive_rig(clock=clock) as rig:
        fake = started(rig)
        rig.driver.poll()
        assert rig.driver.health().state is Health.OK
        fake.go_silent()
        time.sleep(3 * HB)  # let frames in flight arrive; every one is stamped at sim time 100.0
        last_heard = max(a.heartbeat_s for a in rig.driver.axes().values())  # type: ignore[type-var]  # every axis was heard by now
        assert last_heard == 100.0
        clock.advance(SILENT_PERIODS * HB - 1e-6)
        rig.driver.poll()
        assert rig.driver.health().state is Health.OK  # not faulted early
        clock.advance(2e-6)
        report = rig.driver.health()
        assert report.state is Health.FAULT
        assert "left axis (node 0): heartbeat silent for 0.060 s (> 3 x 0.02 s)" in report.reason
        assert "right axis (node 1): heartbeat silent" in report.reason
        fake.go_silent(silent=False)
        wait_for(lambda: heartbeats(rig) > 0 and rig.driver.health().state is Health.FAULT)
        clock.advance(HB)  # newer heartbeats arrive stamped at the new sim time
        wait_for(lambda: min(a.heartbeat_s for a in rig.driver.axes().values()) == clock.now())  # type: ignore[type-var]  # every axis heard
        rig.driver.poll()
        assert rig.driver.health().state is Health.OK


def test_one_silent_axis_is_named_on_the_injected_clock() -> None:
    clock = SimClock(5.0)
    with odrive_rig(clock=clock) as rig:
        fake = started(rig)
        fake.go_silent(node=1)
        time.sleep(3 * HB)
        clock.advance(SILENT_PERIODS * HB + 1e-6)
        wait_for(lambda: rig.driver.axes()["left"].heartbeat_s == clock.now())  # the left axis still talks
        assert rig.driver.faults() == ["right axis (node 1): heartbeat silent for 0.060 s (> 3 x 0.02 s)"]


def test_heartbeat_stop_faults_within_three_periods_in_real_time() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        fake.go_silent()

        def right_silent() -> bool:
            return any(f.startswith("right axis (node 1): heartbeat silent") for f in rig.driver.faults())

        # detected after 3 periods of silence (exactly: the SimClock tests), here end to end,
        # no later than 3 periods plus one poll period and a margin for a loaded machine
        wait_for(right_silent, timeout_s=1.0, poll=rig.pump)
        detected = time.monotonic()
        right = rig.driver.axes()["right"]
        assert right.heartbeat_s is not None
        silent_for = detected - right.heartbeat_s
        assert SILENT_PERIODS * HB < silent_for < SILENT_PERIODS * HB + rig.driver.period_s + 0.25
        assert rig.driver.health().state is Health.FAULT


def test_no_heartbeat_after_open_is_a_fault() -> None:
    clock = SimClock()
    with odrive_rig(clock=clock, start_fake=False) as rig:
        rig.driver.open()
        assert rig.driver.health().state is Health.OK  # "starting"
        clock.advance(SILENT_PERIODS * HB + 1e-6)
        report = rig.driver.health()
        assert report.state is Health.FAULT and "no heartbeat since open" in report.reason


@pytest.mark.parametrize("firmware", [cs.Firmware.V0_6, cs.Firmware.V0_5])
def test_axis_watchdog_error_bits_are_reported(firmware: cs.Firmware) -> None:
    bit = {cs.Firmware.V0_6: 0x01000000, cs.Firmware.V0_5: 0x800}[firmware]
    with odrive_rig(firmware=firmware, watchdog_timeout_s=0.25) as rig:
        fake = started(rig)
        rig.driver.set_wheel_velocity(0.2, 0.2)
        # the controller stops polling: no setpoints, the fake's watchdog disarms both axes
        wait_for(lambda: bool(fake.axis(0).error & bit and fake.axis(1).error & bit), timeout_s=2.0)
        wait_for(lambda: sum("WATCHDOG_TIMER_EXPIRED" in f for f in rig.driver.faults()) == 2)
        assert rig.driver.health().state is Health.FAULT
        faults = rig.driver.faults()
        assert f"left axis (node 0): axis error 0x{bit:08X} (WATCHDOG_TIMER_EXPIRED)" in faults
        assert f"right axis (node 1): axis error 0x{bit:08X} (WATCHDOG_TIMER_EXPIRED)" in faults
        rig.pump()
        assert rig.driver.commanded_wheels() == (0.0, 0.0)  # a fault zeroes the setpoints
        with pytest.raises(DriverFault, match="motion refused: left axis .*WATCHDOG_TIMER_EXPIRED"):
            rig.driver.set_wheel_velocity(0.1, 0.1)
        rig.driver.stop()  # zero is always allowed
        wait_for(lambda: fake.axis(0).input_vel_turns_s == 0.0 and fake.axis(1).input_vel_turns_s == 0.0)
        rig.driver.clear_errors()
        wait_for(lambda: fake.axis(0).closed_loop and fake.axis(1).closed_loop and fake.axis(0).error == 0)
        wait_for(lambda: rig.driver.health().state is Health.OK, poll=rig.pump)
        assert fake.axis(0).vel_turns_s == 0.0  # re-armed at zero, not at the old speed
        rig.driver.set_wheel_velocity(0.1, 0.1)
        wait_for(lambda: fake.axis(0).vel_turns_s > 0, poll=rig.pump)


def test_estop_disarms_both_axes_until_clear_errors() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        rig.driver.set_wheel_velocity(0.2, 0.2)
        rig.pump()
        rig.driver.estop()
        wait_for(lambda: all(fake.axis(n).error == 0x02000000 and not fake.axis(n).closed_loop for n in (0, 1)))
        wait_for(lambda: all(a.axis_error for a in rig.driver.axes().values()))
        faults = rig.driver.faults()
        assert "left axis (node 0): axis error 0x02000000 (ESTOP_REQUESTED)" in faults
        assert "e-stop sent by the driver (clear_errors() re-arms)" in faults
        with pytest.raises(DriverFault, match="motion refused"):
            rig.driver.set_wheel_velocity(0.2, 0.2)
        rig.pump()
        assert not fake.axis(0).closed_loop  # no automatic re-arm while e-stopped
        rig.driver.clear_errors()
        wait_for(lambda: rig.driver.health().state is Health.OK, poll=rig.pump)
        assert fake.axis(0).closed_loop and fake.axis(1).closed_loop


def test_axis_error_raised_by_the_device_is_a_named_fault() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        fake.raise_axis_error(1, 0x200 | 0x80000000)
        expected = "right axis (node 1): axis error 0x80000200 (DC_BUS_UNDER_VOLTAGE, 0x80000000)"
        wait_for(lambda: expected in rig.driver.faults(), poll=rig.pump)
        assert rig.driver.health().state is Health.FAULT and not any(f.startswith("left") for f in rig.driver.faults())


def test_a_missed_closed_loop_request_is_repeated() -> None:
    clock = SimClock()
    with odrive_rig(clock=clock, start_fake=False) as rig:
        drive = rig.driver
        drive.open()  # the ODrive is not up yet: the arming frames are lost
        fake: ODriveFake = rig.extra["fake"]
        fake.start()

        def heard_now() -> bool:
            return all(a.heartbeat_s == clock.now() for a in drive.axes().values())

        wait_for(heard_now)
        assert drive.faults() == []  # a heartbeat from the moment of the request proves nothing yet
        clock.advance(1.5 * HB)
        wait_for(heard_now)
        assert drive.faults() == [
            "left axis (node 0): IDLE while closed-loop control is requested",
            "right axis (node 1): IDLE while closed-loop control is requested",
        ]
        drive.poll()  # not yet re-requested (rate-limited to once per 3 heartbeat periods)
        time.sleep(3 * HB)
        assert not fake.axis(0).closed_loop
        clock.advance(2 * HB)
        drive.poll()
        wait_for(lambda: fake.axis(0).closed_loop and fake.axis(1).closed_loop, poll=drive.poll)
        assert fake.axis(0).control_mode == cs.ControlMode.VELOCITY_CONTROL and fake.axis(0).input_vel_turns_s == 0.0
        clock.advance(1.5 * HB)
        wait_for(heard_now)
        drive.poll()
        assert drive.health().state is Health.OK


def test_frames_of_other_nodes_are_ignored() -> None:
    with odrive_rig(nodes=(0, 1, 5)) as rig:
        fake = started(rig)
        fake.raise_axis_error(5, 0x1)
        time.sleep(3 * HB)
        rig.pump()
        assert rig.driver.health().state is Health.OK
        assert set(rig.driver.axes()) == {"left", "right"}


# -- error frames, listener errors, bus failures ---------------------------------------------
def test_error_frames_are_dropped_before_decoding() -> None:
    with odrive_rig(left_node=2, right_node=3) as rig:
        fake = started(rig)
        drive = rig.driver
        before = drive.axes()["left"].heartbeats
        # 0x041 is node 2's Heartbeat id; as an error frame it is bus-off | tx-timeout
        fake.inject_error_frame(0x041, cs.encode_heartbeat(2, cs.Heartbeat(0x01000000, 1), cs.Firmware.V0_6).data)
        fake.inject_error_frame(0x040)  # bus-off: would be node 2, command 0
        wait_for(lambda: drive.link.error_frames == 2)
        left = drive.axes()["left"]
        assert left.axis_error == 0 and left.axis_state == cs.AxisState.CLOSED_LOOP_CONTROL
        assert drive.link.listener_errors == 0
        time.sleep(2 * HB)
        assert drive.axes()["left"].heartbeats > before  # the bus still delivers
        report = drive.health()
        assert report.state is Health.FAULT and "CAN bus-off (error frame 0x040)" in report.reason
        fake.inject_error_frame(0x100)  # controller restarted
        wait_for(lambda: drive.health().state is Health.OK, poll=rig.pump)


def test_clear_errors_clears_a_latched_bus_off() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        fake.inject_error_frame(0x040)
        wait_for(lambda: "CAN bus-off (error frame 0x040)" in rig.driver.faults())
        assert rig.driver.health().state is Health.FAULT
        rig.driver.clear_errors()
        wait_for(lambda: rig.driver.health().state is Health.OK, poll=rig.pump)


def test_a_listener_exception_is_a_fault_and_does_not_silence_the_bus() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        drive = rig.driver
        notifier_threads = [t for t in threading.enumerate() if "Notifier" in t.name and rig.extra["channel"] in t.name]
        # a truncated heartbeat from node 0 makes the frame handler raise
        fake.send_raw(can.Message(arbitration_id=0x001, data=b"\x00\x00\x00", is_extended_id=False))
        wait_for(lambda: drive.link.listener_errors == 1)
        count = heartbeats(rig)
        pos = drive.axes()["left"].estimate_s
        wait_for(lambda: heartbeats(rig) >= count + 4 and drive.axes()["left"].estimate_s != pos)
        assert all(t.is_alive() for t in notifier_threads) and notifier_threads
        reason = drive.health().reason
        assert drive.health().state is Health.FAULT
        expected = "listener error: DriverProtocolError: CANSimple Heartbeat (0.6): 3 data bytes, expected at least 7"
        assert expected in reason
        drive.clear_errors()
        wait_for(lambda: drive.health().state is Health.OK, poll=rig.pump)


def test_a_non_finite_encoder_estimate_is_a_listener_fault() -> None:
    with odrive_rig() as rig:
        fake = started(rig)
        estimate = cs.encode_encoder_estimates(1, math.nan, 0.0)
        fake.send_raw(can.Message(arbitration_id=0x029, data=estimate.data, is_extended_id=False))
        wait_for(lambda: rig.driver.link.listener_errors == 1)
        assert "non-finite encoder estimate" in rig.driver.health().reason


def test_unplugged_bus_raises_disconnected() -> None:
    with odrive_rig() as rig:
        started(rig)
        rig.driver.set_wheel_velocity(0.1, 0.1)
        assert rig.unplug is not None
        rig.unplug()
        with pytest.raises(DriverDisconnected, match="CAN send of 0x00D failed: Cannot operate on a closed bus"):
            rig.driver.set_wheel_velocity(0.2, 0.2)
        rig.pump()
        report = rig.driver.health()
        assert report.state is Health.DISCONNECTED and "closed bus" in report.reason
        rig.driver.stop()  # never raises
        with pytest.raises(DriverDisconnected):
            rig.driver.estop()
        with pytest.raises(DriverDisconnected):
            rig.driver.clear_errors()
        rig.driver.close()
        assert rig.driver.health().state is Health.CLOSED


def test_send_failure_from_the_interface_is_disconnected(monkeypatch: pytest.MonkeyPatch) -> None:
    # a bus-off adapter refuses to send with CanOperationError (SocketCAN: ENOBUFS / network down)
    with odrive_rig() as rig:
        started(rig)
        bus = rig.driver.link.bus
        assert bus is not None

        def refuse(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full", error_code=105)

        monkeypatch.setattr(bus, "send", refuse)
        rig.pump()
        assert rig.driver.health().state is Health.DISCONNECTED
        with pytest.raises(DriverDisconnected, match="Transmit buffer full"):
            rig.driver.set_wheel_velocity(0.1, 0.0)
        monkeypatch.undo()
        wait_for(lambda: rig.driver.health().state is Health.OK, poll=rig.pump)


def test_a_receive_failure_is_disconnected_without_spinning_and_recovers(monkeypatch: pytest.MonkeyPatch) -> None:
    with odrive_rig() as rig:
        started(rig)
        bus = rig.driver.link.bus
        assert bus is not None
        calls: list[float] = []

        def broken(timeout: float | None = None) -> can.Message | None:
            calls.append(time.monotonic())
            raise can.CanOperationError("Network is down", error_code=100)

        monkeypatch.setattr(bus, "recv", broken)
        wait_for(lambda: len(calls) >= 1)
        time.sleep(0.3)
        assert len(calls) <= 6  # the Notifier's thread backs off instead of spinning
        rig.pump()
        report = rig.driver.health()
        assert report.state is Health.DISCONNECTED
        assert "CAN receive failed: CanOperationError: Network is down" in report.reason
        monkeypatch.undo()  # the bus delivers again
        wait_for(lambda: rig.driver.health().state is Health.OK, poll=rig.pump)


def test_motion_needs_an_open_driver() -> None:
    with odrive_rig() as rig:
        with pytest.raises(DriverError, match="not open"):
            rig.driver.set_wheel_velocity(0.1, 0.1)
        with pytest.raises(DriverError, match="clear_errors requested while the driver is not open"):
            rig.driver.clear_errors()
        assert rig.driver.faults() == []


def test_an_interface_python_can_lacks_is_a_config_error() -> None:
    drive = ODriveDrive("drive", MonotonicClock(), interface="no-such-can", channel="x", wheel_diameter_m=0.2)
    with pytest.raises(DriverConfigError, match="interface = 'no-such-can': python-can cannot use this interface"):
        drive.open()
    drive.close()


# -- configuration ----------------------------------------------------------------------------
def settings(**over: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"kind": "odrive-can", "interface": "virtual", "channel": "can0", "wheel_diameter_m": 0.165}
    base.update(over)
    return {k: v for k, v in base.items() if v is not None}


def test_from_config_reads_every_setting() -> None:
    ctx = DriverContext(clock=SimClock(), config_file="robot.toml")
    drive = create(
        "drive",
        settings(left_node=4, right_node=5, invert_right=True, gear_ratio=10, wheel_base_m=0.45,
                 max_wheel_speed_mps=0.4, period_s=0.05, heartbeat_period_s=0.1, watchdog_timeout_s=0.2,
                 firmware="0.5", input_mode="vel_ramp", bitrate=500000),
        ctx,
    )
    assert isinstance(drive, ODriveDrive)
    assert (drive.left_node, drive.right_node, drive.left_sign, drive.right_sign) == (4, 5, 1, -1)
    assert (drive.gear_ratio, drive.wheel_base_m, drive.max_wheel_speed_mps) == (10.0, 0.45, 0.4)
    assert drive.firmware is cs.Firmware.V0_5 and drive.input_mode is cs.InputMode.VEL_RAMP
    assert drive.link.bitrate == 500000 and drive.link.interface == "virtual"
    assert drive.motor_turns_s(5, 1.0) == pytest.approx(-10 / (math.pi * 0.165))
    assert drive.name == "drive" and not drive.is_open


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"wheel_diameter_m": None}, "robot.toml: drivers.drive.wheel_diameter_m: missing"),
        ({"wheel_diameter_m": -1.0}, "robot.toml: drivers.drive.wheel_diameter_m = -1.0: must be a positive number"),
        ({"channel": None}, "robot.toml: drivers.drive.channel: missing"),
        ({"interface": "cannot"}, "robot.toml: drivers.drive.interface = 'cannot': must be a python-can interface ("),
        ({"left_node": 64}, "robot.toml: drivers.drive.left_node = 64: must be a node id 0..63"),
        ({"left_node": 1}, "robot.toml: drivers.drive.right_node = 1: must differ from left_node"),
        ({"right_sign": 2}, "robot.toml: drivers.drive.right_sign = 2: must be 1 or -1"),
        (
            {"right_sign": -1, "invert_right": True},
            "robot.toml: drivers.drive.invert_right = True: give either right_sign or invert_right, not both"
        ),
        ({"invert_right": "yes"}, "robot.toml: drivers.drive.invert_right = 'yes': must be true or false"),
        (
            {"watchdog_timeout_s": 0.1},
            "robot.toml: drivers.drive.watchdog_timeout_s = 0.1: must be 0 (disabled) or at least 3 x period_s (0.15 s)"
        ),
        ({"firmware": "0.7"}, "robot.toml: drivers.drive.firmware = '0.7': must be \"0.5\" or \"0.6\""),
        (
            {"input_mode": "trap_traj"},
            "robot.toml: drivers.drive.input_mode = 'trap_traj': must be \"passthrough\" or \"vel_ramp\""
        ),
        ({"bitrate": 0}, "robot.toml: drivers.drive.bitrate = 0: must be a positive integer"),
        ({"node": 3}, "robot.toml: drivers.drive.node = 3: unknown setting"),
    ],
)
def test_from_config_errors_are_one_line(over: dict[str, Any], message: str) -> None:
    ctx = DriverContext(clock=SimClock(), config_file="robot.toml")
    with pytest.raises(DriverConfigError) as info:
        create("drive", settings(**over), ctx)
    assert str(info.value).startswith(message)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"left_node": 3, "right_node": 3}, "left_node and right_node must differ, both are 3"),
        ({"left_node": 70}, "left_node must be 0..63, got 70"),
        ({"left_sign": 0}, "left_sign must be 1 or -1, got 0"),
        ({"gear_ratio": math.nan}, "gear_ratio must be positive"),
        ({"watchdog_timeout_s": -1.0}, "watchdog_timeout_s must be >= 0"),
        ({"watchdog_timeout_s": 0.1, "period_s": 0.05}, "period_s = 0.05 is not well inside watchdog_timeout_s = 0.1"),
    ],
)
def test_constructor_rejects_bad_values(over: dict[str, Any], message: str) -> None:
    kwargs: dict[str, Any] = {"interface": "virtual", "channel": "c", "wheel_diameter_m": 0.2}
    kwargs.update(over)
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        ODriveDrive("drive", SimClock(), **kwargs)


def test_a_disabled_watchdog_is_allowed_but_logged(caplog: pytest.LogCaptureFixture) -> None:
    ODriveDrive("drive", SimClock(), interface="virtual", channel="c", wheel_diameter_m=0.2, watchdog_timeout_s=0.0)
    assert "watchdog is declared disabled" in caplog.text


# -- battery ------------------------------------------------------------------------------------
CURVE = [[42.0, 0.0], [46.0, 0.5], [50.4, 1.0]]


@pytest.mark.parametrize("firmware", [cs.Firmware.V0_6, cs.Firmware.V0_5])
def test_battery_reads_vbus_and_maps_it_through_the_curve(firmware: cs.Firmware) -> None:
    channel = new_channel()
    with ODriveFake(channel, nodes=(0,), firmware=firmware, heartbeat_period_s=HB, vbus_v=44.0) as fake:
        battery = ODriveBattery(
            "battery", MonotonicClock(), interface="virtual", channel=channel, curve=CURVE, period_s=0.02,
            firmware=firmware
        )
        with battery:
            assert battery.read().volts is None
            wait_for(lambda: battery.read().volts is not None, poll=battery.poll)
            reading = battery.read()
            assert reading.volts == pytest.approx(44.0) and reading.fraction == pytest.approx(0.25)
            assert battery.health().state is Health.OK
            fake.set_vbus(52.0)
            wait_for(lambda: battery.read().volts == pytest.approx(52.0), poll=battery.poll)
            assert battery.read().fraction == 1.0
    assert_released(channel)


def test_battery_silence_is_a_fault() -> None:
    channel = new_channel()
    clock = SimClock()
    with ODriveFake(channel, nodes=(0,), heartbeat_period_s=HB) as fake:
        battery = ODriveBattery("battery", clock, interface="virtual", channel=channel, curve=CURVE, period_s=1.0)
        with battery:
            battery.poll()
            wait_for(lambda: battery.read().volts is not None)
            battery.poll()
            assert battery.health().state is Health.OK
            fake.go_silent()
            for _ in range(4):
                clock.advance(1.0)
                battery.poll()
            report = battery.health()
            assert report.state is Health.FAULT and "silent for" in report.reason


def test_battery_listener_errors_are_latched_faults() -> None:
    channel = new_channel()
    with ODriveFake(channel, nodes=(0,), heartbeat_period_s=HB) as fake:
        battery = ODriveBattery(
            "battery", MonotonicClock(), interface="virtual", channel=channel, curve=CURVE, period_s=0.02
        )
        with battery:
            fake.send_raw(can.Message(arbitration_id=0x017, data=b"\x00\x00", is_extended_id=False))
            wait_for(lambda: battery.link.listener_errors == 1)
            wait_for(lambda: battery.read().volts is not None, poll=battery.poll)  # still delivering
            assert "listener error" in battery.health().reason
            battery.clear_errors()
            battery.poll()
            assert battery.health().state is Health.OK


def test_battery_from_config() -> None:
    ctx = DriverContext(clock=SimClock(), config_file="robot.toml")
    battery = create(
        "battery", {"kind": "odrive-can", "interface": "virtual", "channel": "can0", "node": 2, "curve": CURVE}, ctx
    )
    assert isinstance(battery, ODriveBattery) and battery.node == 2 and battery.curve[1] == (46.0, 0.5)
    with pytest.raises(
        DriverConfigError,
        match=r"robot.toml: drivers.battery.curve = \[\[42, 1.0\], \[40, 0.0\]\]: "
        r"must be a list of \[volts, fraction\] pairs",
    ):
        create("battery", {"kind": "odrive-can", "channel": "can0", "curve": [[42, 1.0], [40, 0.0]]}, ctx)
    with pytest.raises(DriverConfigError, match="drivers.battery.curve: missing"):
        create("battery", {"kind": "odrive-can", "channel": "can0"}, ctx)


@pytest.mark.parametrize(
    "curve",
    [
        [], [[42, 0.0]], [[42, 0.0], [42, 1.0]], [[42, 0.5], [44, 0.4]], [[42, 0.0], [44, 1.5]], [[42, 0.0], [44]],
        [[42, 0.0], [44, True]], [[42, 0.0], [math.inf, 1.0]], "42:0"
    ],
)
def test_invalid_curves(curve: Any) -> None:
    assert not valid_curve(curve)
    with pytest.raises(ValueError, match="curve must be"):
        ODriveBattery("battery", SimClock(), interface="virtual", channel="c", curve=curve)


def test_curve_fraction_is_piecewise_linear_and_held_at_the_ends() -> None:
    curve = [(42.0, 0.0), (46.0, 0.5), (50.4, 1.0)]
    assert curve_fraction(curve, 30.0) == 0.0
    assert curve_fraction(curve, 44.0) == pytest.approx(0.25)
    assert curve_fraction(curve, 48.2) == pytest.approx(0.75)
    assert curve_fraction(curve, 60.0) == 1.0
