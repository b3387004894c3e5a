"""Contract of every :class:`drivers.base.SafetyInputs`, run over every rig in
``SAFETY_RIGS``."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from drivers.base import SILENT_PERIODS, Driver, Health, SafetyReading
from tests.rigs import SAFETY_RIGS, SafetyRig

INPUTS = ("door_closed", "motion", "estop_pressed")
TIME_FIELD = {"door_closed": "door_read_s", "motion": "motion_read_s", "estop_pressed": "estop_read_s"}


@pytest.fixture(params=sorted(SAFETY_RIGS))
def rig(request: pytest.FixtureRequest) -> Iterator[SafetyRig]:
    with SAFETY_RIGS[request.param]() as r:
        yield r


def _value(reading: SafetyReading, name: str) -> tuple[bool | None, float | None]:
    return getattr(reading, name), getattr(reading, TIME_FIELD[name])


def test_open_and_close_are_idempotent(rig: SafetyRig) -> None:
    inputs = rig.driver
    inputs.open()
    inputs.open()
    assert inputs.is_open
    inputs.close()
    inputs.close()
    assert not inputs.is_open
    assert inputs.health().state is Health.CLOSED


def test_is_a_context_manager(rig: SafetyRig) -> None:
    with rig.driver as inputs:
        assert inputs is rig.driver and inputs.is_open
    assert not rig.driver.is_open


def test_every_input_is_read_with_its_time(rig: SafetyRig) -> None:
    for name in INPUTS:
        rig.set_input(name, False)
    with rig.driver as inputs:
        rig.pump()
        reading = inputs.read()
        assert reading.all_read()
        for name in INPUTS:
            value, read_s = _value(reading, name)
            assert value is False, (name, reading)
            assert read_s is not None


@pytest.mark.parametrize("name", INPUTS)
def test_each_input_reflects_its_physical_input(rig: SafetyRig, name: str) -> None:
    for other in INPUTS:
        rig.set_input(other, False)
    with rig.driver as inputs:
        rig.pump()
        _, first_s = _value(inputs.read(), name)
        rig.set_input(name, True)
        rig.pump()
        reading = inputs.read()
        value, second_s = _value(reading, name)
        assert value is True, reading
        assert first_s is not None and second_s is not None and second_s > first_s
        assert all(getattr(reading, other) is False for other in INPUTS if other != name), reading
        rig.set_input(name, False)
        rig.pump()
        value, third_s = _value(inputs.read(), name)
        assert value is False
        assert third_s is not None and third_s > second_s


def test_health_stays_ok_while_the_device_answers(rig: SafetyRig) -> None:
    with rig.driver as inputs:
        for _ in range(SILENT_PERIODS + 3):
            rig.pump()
            report = inputs.health()
            assert report.state is Health.OK, report


def test_after_unplug_disconnected_and_no_stale_true_values(rig: SafetyRig) -> None:
    for name in INPUTS:
        rig.set_input(name, True)
    with rig.driver as inputs:
        rig.pump()
        if rig.unplug is None:
            inputs.close()
            assert inputs.health().state is Health.CLOSED
            return
        rig.unplug()
        start = time.monotonic()
        rig.pump()
        reading = inputs.read()
        assert time.monotonic() - start < 1.0
        assert inputs.health().state is Health.DISCONNECTED
        # Values from before the unplug must not pass for current ones.
        for name in INPUTS:
            value, read_s = _value(reading, name)
            assert value is None or (read_s is not None and read_s < rig_time(inputs)), (name, reading)


def rig_time(inputs: Driver) -> float:
    return inputs.clock.now()
