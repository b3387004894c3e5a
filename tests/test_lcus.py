"""LCUS relay codec (bytes), fake and lamp driver, bare and with a Numato ADC sensor."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from drivers.base import Health, LampState
from drivers.clock import SimClock
from drivers.errors import DriverConfigError, DriverProtocolError
from drivers.fakes import LcusModel
from drivers.protocols import lcus
from drivers.protocols.lcus import LcusLamp
from drivers.registry import DriverContext, create
from tests.rigs_serial import SENSOR_ADC, SerialLampRig, lcus_lamp_rig, lcus_sensed_lamp_rig, settled


# -- codec ---------------------------------------------------------------------------
def test_frames_match_the_documented_bytes() -> None:
    assert lcus.encode_frame(1, True) == bytes.fromhex("A0 01 01 A2")
    assert lcus.encode_frame(1, False) == bytes.fromhex("A0 01 00 A1")
    assert lcus.encode_frame(2, True) == bytes.fromhex("A0 02 01 A3")


@pytest.mark.parametrize("channel", [0, 9, True, "1"])
def test_bad_channels_are_rejected(channel: Any) -> None:
    with pytest.raises(ValueError, match="1..8"):
        lcus.encode_frame(channel, True)


@pytest.mark.parametrize("channel", range(1, 9))
@pytest.mark.parametrize("on", [True, False])
def test_frames_round_trip(channel: int, on: bool) -> None:
    assert lcus.decode_frame(lcus.encode_frame(channel, on)) == (channel, on)


@pytest.mark.parametrize(
    "frame, why",
    [
        (bytes.fromhex("A0 01 01"), "3 bytes"),
        (bytes.fromhex("A1 01 01 A3"), "0xA0"),
        (bytes.fromhex("A0 00 01 A1"), "channel 0"),
        (bytes.fromhex("A0 01 02 A3"), "state byte 0x02"),
        (bytes.fromhex("A0 01 01 A3"), "checksum 0xa3"),
    ],
)
def test_malformed_frames_are_protocol_errors(frame: bytes, why: str) -> None:
    with pytest.raises(DriverProtocolError) as err:
        lcus.decode_frame(frame)
    assert why in str(err.value) and repr(frame) in str(err.value)


def test_fake_resyncs_past_garbage_and_bad_checksums() -> None:
    model = LcusModel(channels=2)
    model.feed(b"\x00\xff" + bytes.fromhex("A0 01 01 A3") + bytes.fromhex("A0 02 01 A3"))
    assert model.relay(2) and not model.relay(1)
    assert model.bad_frames > 0
    assert model.feed(bytes.fromhex("A0 02 00 A2")) == []  # never answers
    assert not model.relay(2)


# -- driver ----------------------------------------------------------------------------
@pytest.fixture
def bare() -> Iterator[SerialLampRig]:
    with lcus_lamp_rig() as rig:
        yield rig


@pytest.fixture
def sensed() -> Iterator[SerialLampRig]:
    with lcus_sensed_lamp_rig() as rig:
        yield rig


def test_bare_lcus_lamp_switches_but_never_claims_a_state(bare: SerialLampRig) -> None:
    model = bare.model
    with bare.driver as lamp:
        assert isinstance(lamp, LcusLamp) and not lamp.has_sensor
        lamp.on()
        assert bare.energised()
        assert lamp.state() is LampState.UNKNOWN and lamp.sensor() is None
        assert model.frames[0] == bytes.fromhex("A0 01 00 A1")  # off at open
        assert bytes.fromhex("A0 01 01 A2") in model.frames
    assert not bare.energised()  # settles first
    assert model.frames[-1] == bytes.fromhex("A0 01 00 A1")  # off at close


def test_poll_resends_the_commanded_frame_as_a_liveness_check(bare: SerialLampRig) -> None:
    with bare.driver as lamp:
        lamp.on()
        assert bare.energised()  # settles: every frame so far was handled
        count = len(bare.model.frames)
        bare.pump()
        bare.pump()
        assert bare.model.frames[count:] == [bytes.fromhex("A0 01 01 A2")] * 2
        assert lamp.health().state is Health.OK


def test_reconnect_sends_off_first_and_forgets_on(bare: SerialLampRig) -> None:
    device, clock, model = bare.device, bare.clock, bare.model
    assert device is not None and clock is not None
    with bare.driver as lamp:
        lamp.on()
        device.unplug()
        bare.pump()
        assert lamp.health().state is Health.DISCONNECTED
        device.replug()
        frames = len(model.frames)  # the old pty is gone: nothing more arrives from it
        clock.advance(1.0)
        bare.pump()
        assert lamp.health().state is Health.OK
        assert model.frames[frames] == bytes.fromhex("A0 01 00 A1")
        assert lamp.commanded() is LampState.OFF and not bare.energised()


def test_sensor_confirms_the_lamp_with_hysteresis(sensed: SerialLampRig) -> None:
    sensor = sensed.sensor_model
    assert sensor is not None
    counts = {"value": 700}
    with sensed.driver as lamp:
        assert isinstance(lamp, LcusLamp) and lamp.has_sensor
        assert lamp.state() is LampState.OFF
        lamp.on()
        assert lamp.state() is LampState.ON
        assert lamp.sensor() == pytest.approx(7.0)  # 700 counts x 0.01 A
        sensor.adc[SENSOR_ADC] = lambda: counts["value"]
        counts["value"] = 250  # between off (100) and on (400): holds
        sensed.pump()
        assert lamp.state() is LampState.ON and lamp.sensor() == pytest.approx(2.5)
        counts["value"] = 90
        sensed.pump()
        assert lamp.state() is LampState.OFF  # the lamp failed although commanded on
        assert lamp.commanded() is LampState.ON
        counts["value"] = 250
        sensed.pump()
        assert lamp.state() is LampState.OFF


def test_sensor_garbage_is_a_fault_and_unknown(sensed: SerialLampRig) -> None:
    assert sensed.sensor_device is not None
    with sensed.driver as lamp:
        sensed.sensor_device.garble(b"adc read 4\n\r99999\n\r>")
        sensed.pump()
        assert lamp.health().state is Health.FAULT and "adc read 4" in lamp.health().reason
        assert lamp.state() is LampState.UNKNOWN and lamp.sensor() is None
        sensed.pump()
        assert lamp.health().state is Health.OK and lamp.state() is LampState.OFF


def test_silent_sensor_makes_the_state_unknown_after_three_periods(sensed: SerialLampRig) -> None:
    assert sensed.sensor_device is not None
    with sensed.driver as lamp:
        lamp.on()
        sensed.sensor_device.silent = True
        for _ in range(4):
            sensed.pump()
        assert lamp.state() is LampState.UNKNOWN
        assert sensed.device is not None
        settled(lamp, sensed.device)
        assert sensed.energised()


@pytest.mark.parametrize(
    "settings, field",
    [
        ({"channel": 9}, "drivers.lamp.channel = 9"),
        ({"sensor_url": "/dev/ttyACM0"}, "drivers.lamp.sensor_adc"),
        ({"sensor_adc": 1}, "drivers.lamp.sensor_url"),
        ({"sensor_url": "/dev/ttyACM0", "sensor_adc": 1}, "drivers.lamp.sensor_on_counts"),
        ({"sensor_url": "/dev/ttyACM0", "sensor_adc": 1, "sensor_on_counts": 100, "sensor_off_counts": 200},
         "drivers.lamp.sensor_off_counts = 200"),
        (
            {"sensor_url": "/dev/ttyACM0", "sensor_adc": 1, "sensor_on_counts": 2000},
            "drivers.lamp.sensor_on_counts = 2000"
        ),
        ({"relay": 1}, "drivers.lamp.relay = 1"),
    ],
)
def test_bad_settings_are_one_line_errors(settings: dict[str, Any], field: str) -> None:
    with pytest.raises(DriverConfigError) as err:
        create(
            "lamp", {"kind": "lcus", "url": "/dev/ttyUSB0"} | settings,
            DriverContext(clock=SimClock(), config_file="bench.toml")
        )
    assert str(err.value).startswith(f"bench.toml: {field}") and "\n" not in str(err.value)
