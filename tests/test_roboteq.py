"""RoboteQ codec (bytes), fake, drive and battery over a pty, including the fault tests."""

from __future__ import annotations

import math
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import serial

from drivers.base import Health
from drivers.clock import SimClock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverProtocolError
from drivers.fakes import PtyDevice, RoboteqModel
from drivers.protocols import roboteq
from drivers.protocols.roboteq import RoboteqBattery, RoboteqDrive
from drivers.registry import DriverContext, create
from tests.rigs_serial import COUNTS_PER_REV, GEAR_RATIO, SerialDriveRig, roboteq_drive_rig, roboteq_settings, wheel_mps


# -- codec ---------------------------------------------------------------------------
def test_commands_encode_to_the_documented_syntax() -> None:
    assert roboteq.encode(roboteq.speed_command(1, -120)) == b"!S 1 -120\r"
    assert roboteq.encode(roboteq.go_command(2, 1000)) == b"!G 2 1000\r"
    assert roboteq.encode(roboteq.watchdog_command(500)) == b"^RWD 500\r"


@pytest.mark.parametrize("make, args", [(roboteq.go_command, (1, 1001)), (roboteq.watchdog_command, (65001,)),
                                        (roboteq.speed_command, (0, 5)), (roboteq.speed_command, (True, 5))])
def test_out_of_range_commands_are_rejected(make: Any, args: tuple[int, ...]) -> None:
    with pytest.raises(ValueError):
        make(*args)


def test_acknowledgements() -> None:
    roboteq.parse_ack("!S 1 0", b"+")
    with pytest.raises(DriverProtocolError, match=r"rejected '!S 1 0' \(replied '-'\)"):
        roboteq.parse_ack("!S 1 0", b"-")
    with pytest.raises(DriverProtocolError, match=r"bad reply to '!S 1 0': b'OK'"):
        roboteq.parse_ack("!S 1 0", b"OK")


def test_value_replies() -> None:
    assert roboteq.parse_values("?C", b"C=12:-34", "C", 2) == [12, -34]
    assert roboteq.parse_values("?V 2", b"V=241", "V", 1) == [241]
    assert roboteq.parse_values("?FF", b" FF=16 ", "FF", 1) == [16]


@pytest.mark.parametrize(
    "line", [b"C=12", b"C=1:2:3", b"S=1:2", b"C=+-5:1", b"C=1: 2", b"C=1:2x", b"C:1:2", b"\xffC=1:2", b"C=1:2\x07", b""]
)
def test_value_replies_are_parsed_strictly(line: bytes) -> None:
    with pytest.raises(DriverProtocolError) as err:
        roboteq.parse_values("?C", line, "C", 2)
    assert "'?C'" in str(err.value) and repr(line) in str(err.value)


def test_echo_must_match() -> None:
    roboteq.check_echo("?C", b"?C")
    with pytest.raises(DriverProtocolError, match="expected its echo"):
        roboteq.check_echo("?C", b"?V")


def test_fault_flags_decode_by_bit() -> None:
    assert roboteq.decode_fault_flags(0) == []
    assert roboteq.decode_fault_flags(0b10001) == ["overheat", "emergency stop"]
    assert roboteq.decode_fault_flags(1 << 7) == ["default configuration loaded"]
    assert roboteq.decode_fault_flags(1 << 9 | 1 << 3) == ["short circuit", "fault bit 9"]
    assert len(roboteq.decode_fault_flags(0xFF)) == 8
    with pytest.raises(ValueError):
        roboteq.decode_fault_flags(-1)


def test_count_delta_crosses_the_32_bit_wrap() -> None:
    assert roboteq.count_delta(-(2**31) + 5, 2**31 - 5) == 10
    assert roboteq.count_delta(2**31 - 5, -(2**31) + 5) == -10
    assert roboteq.count_delta(100, 40) == 60


# -- the fake ------------------------------------------------------------------------
def test_fake_echoes_and_answers() -> None:
    model = RoboteqModel(SimClock(), counts_per_rev=100)
    assert model.feed(b"!S 1 60\r?S\r?V 2\r?FF\r?X\r") == [
        b"!S 1 60\r+\r", b"?S\rS=60:0\r", b"?V 2\rV=240\r", b"?FF\rFF=0\r", b"?X\r-\r"
    ]


def test_fake_encoder_integrates_speed_over_the_clock() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, counts_per_rev=100, watchdog_ms=0)
    model.feed(b"!S 1 60\r!S 2 -120\r")
    clock.advance(2.0)
    assert model.counts() == (200, -400)
    assert model.feed(b"?C 2\r") == [b"?C 2\rC=-400\r"]


def test_fake_watchdog_stops_then_resumes_previous_speeds() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, counts_per_rev=100, watchdog_ms=500)
    model.feed(b"!S 1 100\r!S 2 200\r")
    clock.advance(0.4)
    assert model.output_rpm() == (100, 200)
    clock.advance(0.2)
    assert model.output_rpm() == (0, 0) and model.tripped
    counts = model.counts()
    clock.advance(1.0)
    assert model.counts() == counts  # stopped
    model.feed(b"!S 1 50\r")  # the next valid ! command: channel 2 resumes its old speed
    assert model.output_rpm() == (50, 200)


def test_fake_go_commands_scale_by_max_rpm() -> None:
    model = RoboteqModel(SimClock(), max_rpm=2000)
    assert model.feed(b"!G 1 500\r!G 2 1500\r") == [b"!G 1 500\r+\r", b"!G 2 1500\r-\r"]
    assert model.output_rpm() == (1000, 0)


# -- drive over the pty ----------------------------------------------------------------
@pytest.fixture
def rig() -> Iterator[SerialDriveRig]:
    with roboteq_drive_rig() as r:
        yield r


def test_connect_sends_zero_speed_first_then_the_watchdog(rig: SerialDriveRig) -> None:
    assert rig.model is not None
    with rig.driver:
        assert rig.model.commands[:3] == ["!S 1 0", "!S 2 0", "^RWD 1000"]
        assert rig.model.watchdog_ms == 1000


def test_speed_commands_in_motor_rpm_with_sign(rig: SerialDriveRig) -> None:
    model = rig.model
    assert model is not None
    with rig.driver as drive:
        drive.set_wheel_velocity(0.2, 0.2)
        rpm = round(0.2 / (math.pi * 0.2) * 60 * GEAR_RATIO)
        assert model.commands[-2:] == [f"!S 1 {rpm}", f"!S 2 {-rpm}"]  # right motor mirrored


def test_go_mode_scales_by_max_rpm() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, counts_per_rev=COUNTS_PER_REV, max_rpm=800)
    with PtyDevice(model) as device:
        drive = create("drive", roboteq_settings(device.url, command="go", max_rpm=800.0), DriverContext(clock=clock))
        assert isinstance(drive, RoboteqDrive)
        with drive:
            drive.set_wheel_velocity(0.1, -0.05)
            rpm = 0.1 / (math.pi * 0.2) * 60 * GEAR_RATIO
            assert model.commands[-2:] == [f"!G 1 {round(rpm / 800 * 1000)}", f"!G 2 {round(rpm / 2 / 800 * 1000)}"]
            left, right = model.output_rpm()
            assert wheel_mps(left, 1) == pytest.approx(0.1, abs=0.005)
            assert wheel_mps(right, -1) == pytest.approx(-0.05, abs=0.005)


def test_encoder_counts_and_odometry(rig: SerialDriveRig) -> None:
    assert rig.clock is not None
    with rig.driver as drive:
        assert isinstance(drive, RoboteqDrive)
        drive.set_wheel_velocity(0.2, 0.2)
        for _ in range(10):
            rig.pump()
        left, right = drive.encoder_counts() or (0, 0)
        metres = left / (COUNTS_PER_REV * GEAR_RATIO) * math.pi * 0.2
        assert metres == pytest.approx(0.1, rel=0.02)
        assert right == pytest.approx(left, abs=2)  # mirrored channel, sign undone
        odo = drive.odometry()
        assert odo.x_m == pytest.approx(0.1, rel=0.02) and odo.y_m == pytest.approx(0.0, abs=1e-6)
        assert odo.v_mps == pytest.approx(0.2, rel=0.02) and odo.t_s == rig.clock.now()


def test_fault_flags_show_in_health_and_faults(rig: SerialDriveRig) -> None:
    assert rig.model is not None
    with rig.driver as drive:
        rig.model.fault_flags = 0b10100
        rig.pump()
        assert drive.faults() == ["undervoltage", "emergency stop"]
        report = drive.health()
        assert report.state is Health.FAULT and report.reason == "undervoltage; emergency stop"
        rig.model.fault_flags = 0
        rig.pump()
        assert drive.faults() == [] and drive.health().state is Health.OK


def test_garbage_reply_is_a_clear_fault_and_the_driver_recovers(rig: SerialDriveRig) -> None:
    assert rig.device is not None
    with rig.driver as drive:
        rig.device.garble(b"?C\rC=12;34\r")
        rig.pump()
        report = drive.health()
        assert report.state is Health.FAULT and "'?C'" in report.reason and "C=12;34" in report.reason
        rig.pump()
        assert drive.health().state is Health.OK


def test_rejected_command_raises_a_protocol_error(rig: SerialDriveRig) -> None:
    assert rig.device is not None
    with rig.driver as drive:
        rig.device.garble(b"!S 1 0\r-\r")
        with pytest.raises(DriverProtocolError, match="rejected"):
            drive.stop()
        assert drive.health().state is Health.FAULT


def test_pty_closed_mid_command_then_zero_speed_first_after_reconnect() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, counts_per_rev=COUNTS_PER_REV)
    with tempfile.TemporaryDirectory() as folder, PtyDevice(model, link_path=Path(folder) / "roboteq") as device:
        drive = create("drive", roboteq_settings(device.url, timeout_s=1.0), DriverContext(clock=clock))
        assert isinstance(drive, RoboteqDrive)
        with drive:
            drive.set_wheel_velocity(0.3, 0.3)
            clock.advance(0.5)
            drive.poll()
            before = drive.odometry()
            device.delay_s = 0.3
            timer = threading.Timer(0.05, device.unplug)
            timer.start()
            with pytest.raises(DriverDisconnected) as err:
                drive.set_wheel_velocity(0.3, 0.3)
            timer.join()
            assert isinstance(err.value.__cause__, (serial.SerialException, OSError))
            assert drive.health().state is Health.DISCONNECTED
            device.delay_s = 0.0

            # The controller kept its speed registers; its counts were reset by a power cycle.
            assert model.registers != [0.0, 0.0]
            model.set_counts(123456, -654321)
            device.replug()
            model.commands.clear()
            clock.advance(0.5)
            drive.poll()
            assert drive.health().state is Health.OK
            assert model.commands[:3] == ["!S 1 0", "!S 2 0", "^RWD 1000"]
            assert model.output_rpm() == (0.0, 0.0)
            assert drive.commanded_wheels() == (0.0, 0.0)
            after = drive.odometry()
            assert after.x_m == pytest.approx(before.x_m, abs=0.02)  # no jump across the reconnect
            drive.set_wheel_velocity(0.1, 0.1)
            assert model.output_rpm()[0] > 0


def test_silent_controller_faults_after_three_periods(rig: SerialDriveRig) -> None:
    assert rig.device is not None
    with rig.driver as drive:
        rig.pump()
        rig.device.silent = True
        rig.pump()
        rig.pump()
        assert drive.health().state is Health.OK
        rig.pump()
        rig.pump()
        assert drive.health().state is Health.FAULT
        rig.device.silent = False
        rig.pump()
        assert drive.health().state is Health.OK


def test_echo_off_controllers_are_supported() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, echo=False)
    with PtyDevice(model) as device:
        drive = create("drive", roboteq_settings(device.url, echo=False), DriverContext(clock=clock))
        assert isinstance(drive, RoboteqDrive)
        with drive:
            drive.set_wheel_velocity(0.1, 0.1)
            assert drive.health().state is Health.OK


# -- battery ---------------------------------------------------------------------------
def test_battery_shares_the_port_and_reads_volts() -> None:
    clock = SimClock()
    model = RoboteqModel(clock, battery_volts=24.0)
    context = DriverContext(clock=clock)
    with PtyDevice(model) as device:
        drive = create("drive", roboteq_settings(device.url), context)
        battery = create("battery", {"kind": "roboteq", "url": device.url, "baudrate": 115200, "empty_volts": 21.0,
                                     "full_volts": 25.2}, context)
        assert isinstance(battery, RoboteqBattery) and isinstance(drive, RoboteqDrive)
        assert battery.port is drive.port
        with drive, battery:
            reading = battery.read()
            assert reading.volts == pytest.approx(24.0)
            assert reading.fraction == pytest.approx(3.0 / 4.2)
            model.battery_volts = 30.0
            clock.advance(1.0)
            battery.poll()
            assert battery.read().fraction == 1.0
            device.garble(b"?V 2\rV=abc\r")
            clock.advance(1.0)
            battery.poll()
            assert battery.health().state is Health.FAULT and battery.read().volts is None
            clock.advance(1.0)
            battery.poll()
            assert battery.read().volts == pytest.approx(30.0)


# -- configuration ------------------------------------------------------------------
@pytest.mark.parametrize(
    "change, field",
    [
        ({"wheel_diameter_m": None}, "drivers.drive.wheel_diameter_m"),
        ({"wheel_diameter_m": -0.2}, "drivers.drive.wheel_diameter_m = -0.2"),
        ({"counts_per_rev": 0}, "drivers.drive.counts_per_rev = 0"),
        ({"command": "torque"}, "drivers.drive.command = 'torque'"),
        ({"command": "go"}, "drivers.drive.max_rpm"),
        ({"right_channel": 1}, "drivers.drive.right_channel = 1"),
        ({"watchdog_ms": 0}, "drivers.drive.watchdog_ms = 0"),
        ({"left_invert": "yes"}, "drivers.drive.left_invert = 'yes'"),
        ({"wheel_base": 0.4}, "drivers.drive.wheel_base = 0.4"),
    ],
)
def test_bad_drive_settings_are_one_line_errors(change: dict[str, Any], field: str) -> None:
    settings = roboteq_settings("/dev/ttyUSB0")
    for key, value in change.items():
        if value is None:
            settings.pop(key)
        else:
            settings[key] = value
    with pytest.raises(DriverConfigError) as err:
        create("drive", settings, DriverContext(clock=SimClock(), config_file="bench.toml"))
    assert str(err.value).startswith(f"bench.toml: {field}") and "\n" not in str(err.value)


def test_battery_full_must_exceed_empty() -> None:
    with pytest.raises(DriverConfigError, match=r"drivers.battery.full_volts = 20.0: must be volts above empty_volts"):
        create("battery", {"kind": "roboteq", "url": "/dev/ttyUSB0", "empty_volts": 21.0, "full_volts": 20.0},
               DriverContext(clock=SimClock()))


# -- the hardware rig, run against the fake standing in for the controller ---------------
def test_hardware_rig_registers_from_env_and_reads_speeds_back(monkeypatch: pytest.MonkeyPatch) -> None:
    import tests.rigs_hardware as hw

    model = RoboteqModel(SimClock(), counts_per_rev=1024)
    drives: dict[str, Any] = {}
    monkeypatch.setattr(hw, "DRIVE_RIGS", drives)
    for name in ("UVC_HW_NUMATO_URL", "UVC_HW_LCUS_URL"):
        monkeypatch.delenv(name, raising=False)
    with PtyDevice(model) as device:
        monkeypatch.setenv("UVC_HW_ROBOTEQ_URL", device.url)
        monkeypatch.setenv("UVC_HW_ROBOTEQ_WHEEL_BASE_M", "0.4")
        monkeypatch.setenv("UVC_HW_ROBOTEQ_WHEEL_DIAMETER_M", "0.2")
        monkeypatch.setenv("UVC_HW_ROBOTEQ_COUNTS_PER_REV", "1024")
        monkeypatch.setenv("UVC_HW_ROBOTEQ_GEAR_RATIO", "20")
        monkeypatch.setenv("UVC_HW_ROBOTEQ_RIGHT_INVERT", "1")
        hw._register_all()
        with drives["hw-roboteq"]() as rig, rig.driver as drive:
            drive.set_wheel_velocity(0.2, -0.1)
            left, right = rig.wheel_speeds()
            assert left == pytest.approx(0.2, abs=0.005) and right == pytest.approx(-0.1, abs=0.005)
            assert model.registers[1] > 0  # mirrored: backwards is positive RPM on channel 2
            assert rig.extra == {"silence": None}
