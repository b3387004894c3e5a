"""Contract of every :class:`drivers.base.Lamp`, run over every rig in ``LAMP_RIGS``
(serial fakes on ptys, the sim, and real hardware with ``UVC_HARDWARE=1``)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import pytest

from drivers.base import SILENT_PERIODS, Health, LampState
from drivers.errors import DriverError
from tests.rigs import LAMP_RIGS, LampRig

#: An off() after an unplug must return (or raise) well within this.
NO_HANG_S = 1.0


@pytest.fixture(params=sorted(LAMP_RIGS))
def rig(request: pytest.FixtureRequest) -> Iterator[LampRig]:
    with LAMP_RIGS[request.param]() as r:
        yield r


def _expected(rig: LampRig, on: bool) -> LampState:
    if not rig.has_read_back:
        return LampState.UNKNOWN
    return LampState.ON if on else LampState.OFF


def test_open_and_close_are_idempotent(rig: LampRig) -> None:
    lamp = rig.driver
    assert not lamp.is_open and lamp.health().state is Health.CLOSED
    lamp.open()
    lamp.open()
    assert lamp.is_open
    rig.pump()
    assert lamp.health().state is Health.OK
    lamp.close()
    lamp.close()
    assert not lamp.is_open
    assert lamp.health().state is Health.CLOSED
    assert lamp.state() is LampState.UNKNOWN


def test_is_a_context_manager(rig: LampRig) -> None:
    with rig.driver as lamp:
        assert lamp is rig.driver and lamp.is_open
    assert not rig.driver.is_open
    assert not rig.energised()


def test_on_requires_an_open_driver(rig: LampRig) -> None:
    with pytest.raises(DriverError, match="not open"):
        rig.driver.on()
    assert not rig.energised()


def test_opens_de_energised(rig: LampRig) -> None:
    with rig.driver as lamp:
        rig.pump()
        assert not rig.energised()
        assert lamp.commanded() is LampState.OFF
        assert lamp.state() is _expected(rig, False)


def test_on_energises_and_reads_back(rig: LampRig) -> None:
    with rig.driver as lamp:
        lamp.on()
        rig.pump()
        assert rig.energised()
        assert lamp.commanded() is LampState.ON
        assert lamp.state() is _expected(rig, True)


def test_off_de_energises(rig: LampRig) -> None:
    with rig.driver as lamp:
        lamp.on()
        rig.pump()
        lamp.off()
        rig.pump()
        assert not rig.energised()
        assert lamp.commanded() is LampState.OFF
        assert lamp.state() is _expected(rig, False)


def test_lamp_hours_accumulate_only_while_on(rig: LampRig) -> None:
    with rig.driver as lamp:
        start = lamp.lamp_hours
        rig.pump()
        assert lamp.lamp_hours == start
        lamp.on()
        for _ in range(3):
            rig.pump()
        lamp.off()
        hours = lamp.lamp_hours
        assert hours > start
        rig.pump()
        assert lamp.lamp_hours == hours


def test_health_stays_ok_while_the_device_answers(rig: LampRig) -> None:
    with rig.driver as lamp:
        for _ in range(SILENT_PERIODS + 3):
            rig.pump()
            report = lamp.health()
            assert report.state is Health.OK, report


def test_after_unplug_state_unknown_disconnected_and_off_does_not_hang(rig: LampRig) -> None:
    with rig.driver as lamp:
        lamp.on()
        rig.pump()
        if rig.unplug is None:
            # A rig that cannot pull the plug (real hardware): closing is the driver's
            # view of a gone device, and it must leave the lamp de-energised.
            lamp.close()
            assert lamp.state() is LampState.UNKNOWN
            assert lamp.health().state is Health.CLOSED
            assert not rig.energised()
            return
        rig.unplug()
        rig.pump()
        assert lamp.state() is LampState.UNKNOWN
        assert lamp.health().state is Health.DISCONNECTED
        start = time.monotonic()
        with contextlib.suppress(DriverError):
            lamp.off()
        assert time.monotonic() - start < NO_HANG_S
        assert lamp.commanded() is LampState.OFF
        assert lamp.state() is LampState.UNKNOWN
