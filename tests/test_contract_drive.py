"""Contract of every :class:`drivers.base.DriveBase`, run over every rig in
``DRIVE_RIGS``.

Rig convention (``DriveRig.extra``): ``extra["silence"]`` is a callable that makes the
device stop answering (no replies, no heartbeats) while its port or bus stays up; a
rig that truly cannot (real hardware) sets it to ``None`` explicitly.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator

import pytest

from drivers.base import SILENT_PERIODS, Health
from drivers.errors import DriverError
from tests.rigs import DRIVE_RIGS, DriveRig

#: Wheel speeds reach the device to this (RPM rounding, encoder resolution).
SPEED_TOL_MPS = 0.01


@pytest.fixture(params=sorted(DRIVE_RIGS))
def rig(request: pytest.FixtureRequest) -> Iterator[DriveRig]:
    with DRIVE_RIGS[request.param]() as r:
        yield r


def _close(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return all(abs(x - y) <= SPEED_TOL_MPS for x, y in zip(a, b, strict=True))


def test_open_and_close_are_idempotent(rig: DriveRig) -> None:
    drive = rig.driver
    drive.open()
    drive.open()
    assert drive.is_open
    drive.close()
    drive.close()
    assert not drive.is_open
    assert drive.health().state is Health.CLOSED
    drive.stop()  # safe when closed


def test_is_a_context_manager(rig: DriveRig) -> None:
    with rig.driver as drive:
        assert drive is rig.driver and drive.is_open
    assert not rig.driver.is_open


def test_motion_requires_an_open_driver(rig: DriveRig) -> None:
    with pytest.raises(DriverError, match="not open"):
        rig.driver.set_wheel_velocity(0.1, 0.1)


def test_opens_stopped(rig: DriveRig) -> None:
    with rig.driver as drive:
        rig.pump()
        assert _close(rig.wheel_speeds(), (0.0, 0.0)), rig.wheel_speeds()
        assert drive.commanded_wheels() == (0.0, 0.0)


@pytest.mark.parametrize("left, right", [(0.2, 0.2), (0.2, -0.1), (-0.15, 0.05), (-0.3, -0.3)])
def test_wheel_commands_reach_the_device_with_speed_and_sign(rig: DriveRig, left: float, right: float) -> None:
    with rig.driver as drive:
        drive.set_wheel_velocity(left, right)
        rig.pump()
        assert _close(rig.wheel_speeds(), (left, right)), rig.wheel_speeds()
        assert drive.commanded_wheels() == (left, right)


def test_wheel_speeds_are_clamped_to_the_limit(rig: DriveRig) -> None:
    with rig.driver as drive:
        limit = drive.max_wheel_speed_mps
        drive.set_wheel_velocity(10 * limit, -10 * limit)
        rig.pump()
        assert _close(rig.wheel_speeds(), (limit, -limit)), rig.wheel_speeds()


def test_body_velocity_turns_left_with_positive_rate(rig: DriveRig) -> None:
    with rig.driver as drive:
        drive.set_body_velocity(0.1, 0.0)
        rig.pump()
        left, right = rig.wheel_speeds()
        assert _close((left, right), (0.1, 0.1))
        drive.set_body_velocity(0.0, 0.5)
        rig.pump()
        left, right = rig.wheel_speeds()
        half = 0.5 * drive.wheel_base_m * 0.5
        assert _close((left, right), (-half, half)), (left, right)


def test_stop_zeros_the_wheels(rig: DriveRig) -> None:
    with rig.driver as drive:
        drive.set_wheel_velocity(0.2, -0.2)
        rig.pump()
        drive.stop()
        rig.pump()
        assert _close(rig.wheel_speeds(), (0.0, 0.0)), rig.wheel_speeds()
        assert drive.commanded_wheels() == (0.0, 0.0)


def _drive_for(rig: DriveRig, left: float, right: float, pumps: int = 8) -> None:
    rig.driver.set_wheel_velocity(left, right)
    for _ in range(pumps):
        rig.pump()
        rig.driver.set_wheel_velocity(left, right)  # keep any command watchdog fed


def test_odometry_moves_forward_and_back(rig: DriveRig) -> None:
    with rig.driver as drive:
        rig.pump()
        start = drive.odometry()
        _drive_for(rig, 0.2, 0.2)
        ahead = drive.odometry()
        assert ahead.x_m - start.x_m > 0.02, ahead
        assert abs(ahead.y_m - start.y_m) < 0.01 and abs(ahead.yaw_rad - start.yaw_rad) < 0.05, ahead
        assert ahead.v_mps > 0.1
        _drive_for(rig, -0.2, -0.2)
        back = drive.odometry()
        assert back.x_m < ahead.x_m - 0.02, back
        drive.stop()


def test_odometry_turns_counter_clockwise_when_the_right_wheel_leads(rig: DriveRig) -> None:
    with rig.driver as drive:
        rig.pump()
        start = drive.odometry()
        _drive_for(rig, -0.1, 0.1)
        turned = drive.odometry()
        assert turned.yaw_rad - start.yaw_rad > 0.05, turned
        assert math.hypot(turned.x_m - start.x_m, turned.y_m - start.y_m) < 0.02
        drive.stop()


def test_health_ok_while_answering_and_fault_when_silent(rig: DriveRig) -> None:
    extra = rig.extra or {}
    if "silence" not in extra:
        pytest.fail("drive rig must set extra['silence'] (a callable, or None when the rig cannot silence the device)")
    with rig.driver as drive:
        for _ in range(SILENT_PERIODS + 2):
            rig.pump()
            assert drive.health().state is Health.OK, drive.health()
        silence = extra["silence"]
        if silence is None:
            return
        silence()
        for _ in range(SILENT_PERIODS + 2):
            rig.pump()
        report = drive.health()
        assert report.state is Health.FAULT, report
        assert report.reason


def test_after_unplug_disconnected_and_stop_does_not_hang(rig: DriveRig) -> None:
    with rig.driver as drive:
        drive.set_wheel_velocity(0.1, 0.1)
        rig.pump()
        if rig.unplug is None:
            drive.close()
            assert drive.health().state is Health.CLOSED
            return
        rig.unplug()
        rig.pump()
        assert drive.health().state is Health.DISCONNECTED
        start = time.monotonic()
        with contextlib.suppress(DriverError):
            drive.stop()
        assert time.monotonic() - start < 1.0
        assert drive.commanded_wheels() == (0.0, 0.0)
