"""Numato codec (bytes), fake and drivers over a pty, including the fault tests."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest
import serial

from drivers.base import Health, LampState
from drivers.clock import SimClock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverError, DriverFault, DriverProtocolError
from drivers.fakes import NumatoModel, PtyDevice
from drivers.protocols import numato
from drivers.protocols.numato import NumatoBeacon, NumatoLamp, NumatoSafety
from drivers.registry import DriverContext, create
from tests.rigs_serial import (
    LAMP_RELAY,
    REPLY_TIMEOUT_S,
    SerialLampRig,
    SerialSafetyRig,
    numato_lamp_rig,
    numato_safety_rig,
)


# -- codec ---------------------------------------------------------------------------
@pytest.mark.parametrize("index, token", [(0, "0"), (9, "9"), (10, "A"), (12, "C"), (15, "F"), (31, "V")])
def test_index_tokens_use_letters_from_ten(index: int, token: str) -> None:
    assert numato.index_token(index) == token
    assert numato.token_index(token) == index


def test_every_index_round_trips() -> None:
    assert [numato.token_index(numato.index_token(i)) for i in range(32)] == list(range(32))


@pytest.mark.parametrize("bad", [-1, 32, True, "3", 2.0])
def test_index_out_of_range_is_rejected(bad: Any) -> None:
    with pytest.raises(ValueError, match="0..31"):
        numato.index_token(bad)


@pytest.mark.parametrize("bad", ["12", "W", "", "-"])
def test_bad_index_tokens_are_rejected(bad: str) -> None:
    with pytest.raises(ValueError, match="index token"):
        numato.token_index(bad)


def test_relay_twelve_is_encoded_as_c_not_twelve() -> None:
    assert numato.encode(numato.relay_command("on", 12)) == b"relay on C\r"
    assert numato.encode(numato.gpio_command("read", 11)) == b"gpio read B\r"
    assert numato.encode(numato.adc_command(3)) == b"adc read 3\r"


@pytest.mark.parametrize("make, action", [(numato.relay_command, "toggle"), (numato.gpio_command, "on")])
def test_unknown_actions_are_rejected(make: Any, action: str) -> None:
    with pytest.raises(ValueError, match="action"):
        make(action, 1)


@pytest.mark.parametrize("line", [b"relay on C", b">relay on C", b" relay on C ", b"> relay on C"])
def test_echo_tolerates_prompt_and_blanks(line: bytes) -> None:
    numato.check_echo("relay on C", line)


@pytest.mark.parametrize("line", [b"relay on 1", b"relay on C2", b"", b"\xffrelay on C", b"relay\x00on C"])
def test_wrong_echo_is_a_protocol_error_naming_command_and_bytes(line: bytes) -> None:
    with pytest.raises(DriverProtocolError) as err:
        numato.check_echo("relay on C", line)
    message = str(err.value)
    assert "'relay on C'" in message and repr(line) in message and "\n" not in message


def test_relay_state_values() -> None:
    assert numato.parse_relay_state("relay read 3", b"on") is True
    assert numato.parse_relay_state("relay read 3", b">off") is False


@pytest.mark.parametrize("line", [b"ON", b"of", b"1", b"on off", b"\xfe\xff"])
def test_relay_state_is_parsed_strictly(line: bytes) -> None:
    with pytest.raises(DriverProtocolError, match="relay read 3.*expected 'on' or 'off'"):
        numato.parse_relay_state("relay read 3", line)


def test_gpio_and_adc_values() -> None:
    assert numato.parse_gpio_level("gpio read 0", b"1") == 1
    assert numato.parse_gpio_level("gpio read 0", b"0") == 0
    assert numato.parse_adc("adc read 1", b"0") == 0
    assert numato.parse_adc("adc read 1", b"1023") == 1023
    assert numato.parse_version("ver", b"00000008") == "00000008"


@pytest.mark.parametrize("line", [b"2", b"high", b"01", b""])
def test_gpio_level_is_parsed_strictly(line: bytes) -> None:
    with pytest.raises(DriverProtocolError, match="gpio read 0"):
        numato.parse_gpio_level("gpio read 0", line)


@pytest.mark.parametrize("line", [b"1024", b"-1", b"12a", b"", b"3.5"])
def test_adc_is_parsed_strictly(line: bytes) -> None:
    with pytest.raises(DriverProtocolError, match="adc read 1"):
        numato.parse_adc("adc read 1", line)


@pytest.mark.parametrize("line", [b"", b"v 1.0", b"\x01"])
def test_version_is_parsed_strictly(line: bytes) -> None:
    with pytest.raises(DriverProtocolError, match="'ver'"):
        numato.parse_version("ver", line)


# -- the fake ------------------------------------------------------------------------
def test_fake_reads_one_index_character_like_the_module() -> None:
    model = NumatoModel()
    replies = model.feed(b"relay on 12\r")
    assert model.relays[1] and not model.relays[12]  # the hazard the codec avoids
    assert replies == [b"relay on 12\n\r>"]
    model.feed(b"relay on C\r")
    assert model.relays[12]


def test_fake_answers_reads_with_echo_value_and_prompt() -> None:
    model = NumatoModel()
    model.set_input(4, 1)
    model.adc[2] = 512
    assert model.feed(b"gpio read 4\rrelay read 0\r") == [b"gpio read 4\n\r1\n\r>", b"relay read 0\n\roff\n\r>"]
    assert model.feed(b"adc read 2\rver\r") == [b"adc read 2\n\r512\n\r>", b"ver\n\r00000008\n\r>"]


# -- drivers over the pty -------------------------------------------------------------
@pytest.fixture
def lamp_rig() -> Iterator[SerialLampRig]:
    with numato_lamp_rig() as rig:
        yield rig


@pytest.fixture
def safety_rig() -> Iterator[SerialSafetyRig]:
    with numato_safety_rig() as rig:
        yield rig


def _lamp(device: PtyDevice, clock: SimClock, **settings: Any) -> NumatoLamp:
    base = {"kind": "numato", "url": device.url, "relay": LAMP_RELAY, "timeout_s": REPLY_TIMEOUT_S, "period_s": 0.1}
    driver = create("lamp", base | settings, DriverContext(clock=clock))
    assert isinstance(driver, NumatoLamp)
    return driver


def test_lamp_on_relay_twelve_switches_relay_twelve_only() -> None:
    model = NumatoModel()
    clock = SimClock()
    with PtyDevice(model) as device, _lamp(device, clock, relay=12) as lamp:
        lamp.on()
        assert model.relays[12] and not model.relays[1]
        assert lamp.state() is LampState.ON
        assert "relay on C" in model.commands and "relay on 12" not in model.commands
        lamp.off()
        assert not model.relays[12]


def test_lamp_opens_with_the_relay_switched_off() -> None:
    model = NumatoModel()
    model.relays[LAMP_RELAY] = True  # left on by someone else
    with PtyDevice(model) as device, _lamp(device, SimClock()) as lamp:
        assert not model.relays[LAMP_RELAY]
        assert lamp.state() is LampState.OFF
        assert model.commands[:2] == [f"relay off {LAMP_RELAY}", f"relay read {LAMP_RELAY}"]


def test_lamp_close_switches_the_relay_off() -> None:
    model = NumatoModel()
    with PtyDevice(model) as device:
        lamp = _lamp(device, SimClock())
        lamp.open()
        lamp.on()
        lamp.close()
        assert not model.relays[LAMP_RELAY]


def test_a_welded_relay_is_a_fault_not_a_lamp_on() -> None:
    model = NumatoModel()
    with PtyDevice(model) as device, _lamp(device, SimClock()) as lamp:
        model.stuck.add(LAMP_RELAY)
        with pytest.raises(DriverFault, match="reads back off after 'relay on'"):
            lamp.on()
        assert lamp.state() is LampState.OFF
        assert lamp.health().state is Health.FAULT


def test_garbage_reply_is_a_clear_fault_and_the_driver_recovers(lamp_rig: SerialLampRig) -> None:
    lamp, device = lamp_rig.driver, lamp_rig.device
    assert device is not None
    with lamp:
        device.garble(b"\x00\xffrel@y\n\r", count=1)
        lamp_rig.pump()
        report = lamp.health()
        assert report.state is Health.FAULT
        assert f"relay read {LAMP_RELAY}" in report.reason and "rel@y" in report.reason
        assert lamp.state() is LampState.UNKNOWN
        lamp_rig.pump()
        assert lamp.health().state is Health.OK
        assert lamp.state() is LampState.OFF


def test_garbage_reply_to_on_raises_and_recovers(lamp_rig: SerialLampRig) -> None:
    lamp, device = lamp_rig.driver, lamp_rig.device
    assert device is not None
    with lamp:
        device.garble(b"relay on 7\n\r>", count=1)
        with pytest.raises(DriverProtocolError, match="expected its echo"):
            lamp.on()
        assert lamp.commanded() is LampState.OFF
        assert lamp.health().state is Health.FAULT
        lamp.on()
        assert lamp.state() is LampState.ON and lamp.health().state is Health.OK


def test_silent_device_faults_after_three_periods(lamp_rig: SerialLampRig) -> None:
    lamp, device = lamp_rig.driver, lamp_rig.device
    assert device is not None
    with lamp:
        lamp_rig.pump()
        device.silent = True
        lamp_rig.pump()
        lamp_rig.pump()  # 2 periods silent
        assert lamp.health().state is Health.OK
        lamp_rig.pump()
        lamp_rig.pump()  # 4 periods silent
        report = lamp.health()
        assert report.state is Health.FAULT and "silent" in report.reason
        assert lamp.state() is LampState.UNKNOWN
        device.silent = False
        lamp_rig.pump()
        assert lamp.health().state is Health.OK and lamp.state() is LampState.OFF


def test_pty_closed_mid_command_disconnects_then_reconnects_and_reinitialises() -> None:
    model = NumatoModel()
    clock = SimClock()
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as folder, PtyDevice(model, link_path=Path(folder) / "by-id-numato") as device:
        lamp = _lamp(device, clock, timeout_s=1.0, reconnect_min_s=0.2)
        with lamp:
            device.delay_s = 0.3
            timer = threading.Timer(0.05, device.unplug)
            timer.start()
            with pytest.raises(DriverDisconnected) as err:
                lamp.on()
            timer.join()
            assert isinstance(err.value.__cause__, (serial.SerialException, OSError))
            assert lamp.state() is LampState.UNKNOWN
            assert lamp.commanded() is LampState.OFF
            assert lamp.health().state is Health.DISCONNECTED
            device.delay_s = 0.0

            lamp.poll()  # backoff not elapsed: no attempt yet
            assert "next reconnect attempt" in lamp.health().reason
            clock.advance(0.25)
            lamp.poll()  # device still gone: the attempt fails, backoff doubles
            report = lamp.health()
            assert report.state is Health.DISCONNECTED and "next attempt in 0.40 s" in report.reason

            model.relays[LAMP_RELAY] = True  # a module that kept its relay through the glitch
            device.replug()
            model.commands.clear()
            clock.advance(0.5)
            lamp.poll()
            assert lamp.health().state is Health.OK
            assert model.commands[0] == f"relay off {LAMP_RELAY}"  # re-initialised to the safe state first
            assert not model.relays[LAMP_RELAY]
            assert lamp.state() is LampState.OFF
            assert lamp.port.reconnects == 1 and lamp.port.generation == 2
            lamp.on()
            assert model.relays[LAMP_RELAY]


def test_a_reconnect_never_re_energises_a_lamp_commanded_on(lamp_rig: SerialLampRig) -> None:
    lamp, device, clock, model = lamp_rig.driver, lamp_rig.device, lamp_rig.clock, lamp_rig.model
    assert device is not None and clock is not None
    with lamp:
        lamp.on()
        clock.advance(3600.0)
        device.unplug()
        lamp_rig.pump()
        assert lamp.health().state is Health.DISCONNECTED
        device.replug()
        clock.advance(1.0)
        lamp.poll()
        assert lamp.health().state is Health.OK
        assert not model.relay(LAMP_RELAY)
        assert lamp.commanded() is LampState.OFF and lamp.state() is LampState.OFF
        assert lamp.lamp_hours == pytest.approx(1.0, abs=0.01)  # the hour on was counted


def test_lamp_and_safety_share_one_port_on_one_module() -> None:
    model = NumatoModel()
    clock = SimClock()
    context = DriverContext(clock=clock)
    with PtyDevice(model) as device:
        lamp = create("lamp", {"kind": "numato", "url": device.url, "relay": 7}, context)
        safety = create(
            "safety",
            {"kind": "numato", "url": device.url, "door_closed_gpio": 0, "motion_gpio": 1, "estop_gpio": 2},
            context,
        )
        assert isinstance(lamp, NumatoLamp) and isinstance(safety, NumatoSafety)
        assert lamp.port is safety.port
        with lamp, safety:
            assert lamp.port.users == 2
            model.set_input(0, 1)
            lamp.on()
            clock.advance(0.1)
            safety.poll()
            lamp.poll()
            assert safety.read().door_closed is True and lamp.state() is LampState.ON
        assert lamp.port.users == 0 and not lamp.port.connected


def test_safety_polarity_is_per_input() -> None:
    model = NumatoModel()
    clock = SimClock()
    settings = {
        "kind": "numato",
        "door_closed_gpio": 5,
        "motion_gpio": 6,
        "estop_gpio": 13,
        "door_closed_level": 0,
        "motion_level": 1,
        "estop_pressed_level": 0,
    }
    with PtyDevice(model) as device:
        safety = create("safety", settings | {"url": device.url}, DriverContext(clock=clock))
        assert isinstance(safety, NumatoSafety)
        model.set_input(5, 0)
        model.set_input(6, 0)
        model.set_input(13, 1)
        with safety:
            reading = safety.read()  # read once at open
            assert (reading.door_closed, reading.motion, reading.estop_pressed) == (True, False, False)
            assert reading.door_read_s == 0.0
        assert "gpio read D" in model.commands


def test_safety_forgets_values_after_unplug(safety_rig: SerialSafetyRig) -> None:
    safety, device = safety_rig.driver, safety_rig.device
    assert device is not None
    with safety:
        safety_rig.pump()
        assert safety.read().all_read()
        device.unplug()
        safety_rig.pump()
        reading = safety.read()
        assert (reading.door_closed, reading.motion, reading.estop_pressed) == (None, None, None)
        assert safety.health().state is Health.DISCONNECTED


def test_safety_garbage_is_a_fault_then_recovers(safety_rig: SerialSafetyRig) -> None:
    safety, device = safety_rig.driver, safety_rig.device
    assert device is not None
    with safety:
        device.garble(b"gpio read 0\n\r7\n\r>", count=1)
        safety_rig.pump()
        report = safety.health()
        assert report.state is Health.FAULT and "'gpio read 0'" in report.reason and "b'7'" in report.reason
        safety_rig.pump()
        assert safety.health().state is Health.OK


def test_beacon_on_a_relay_and_on_a_gpio() -> None:
    model = NumatoModel()
    clock = SimClock()
    context = DriverContext(clock=clock)
    with PtyDevice(model) as device:
        relay_beacon = create("beacon", {"kind": "numato", "url": device.url, "relay": 14}, context)
        gpio_beacon = create("beacon", {"kind": "numato", "url": device.url, "gpio": 9}, context)
        assert isinstance(relay_beacon, NumatoBeacon) and isinstance(gpio_beacon, NumatoBeacon)
        with relay_beacon, gpio_beacon:
            relay_beacon.set(True)
            gpio_beacon.set(True)
            assert model.relays[14] and model.outputs[9] == 1
            clock.advance(0.1)
            relay_beacon.poll()
            gpio_beacon.poll()
            assert relay_beacon.health().state is Health.OK and gpio_beacon.health().state is Health.OK
            assert model.outputs[9] == 1  # the heartbeat is 'ver': the pin stays an output
            gpio_beacon.set(False)
            assert model.outputs[9] == 0
        assert not model.relays[14]


def test_beacon_is_re_set_after_a_reconnect() -> None:
    import tempfile
    from pathlib import Path

    model = NumatoModel()
    clock = SimClock()
    with tempfile.TemporaryDirectory() as folder, PtyDevice(model, link_path=Path(folder) / "numato") as device:
        beacon = create("beacon", {"kind": "numato", "url": device.url, "relay": 2}, DriverContext(clock=clock))
        assert isinstance(beacon, NumatoBeacon)
        with beacon:
            beacon.set(True)
            device.unplug()
            model.relays[2] = False  # the module lost power
            with pytest.raises(DriverDisconnected):
                beacon.set(True)
            device.replug()
            clock.advance(1.0)
            beacon.poll()
            assert beacon.health().state is Health.OK
            assert model.relays[2]


# -- configuration ------------------------------------------------------------------
@pytest.mark.parametrize(
    "role, settings, field",
    [
        ("lamp", {"relay": 1}, "drivers.lamp.url"),
        ("lamp", {"url": "/dev/null"}, "drivers.lamp.relay"),
        ("lamp", {"url": "/dev/null", "relay": 32}, "drivers.lamp.relay = 32"),
        ("lamp", {"url": "/dev/null", "relay": "3"}, "drivers.lamp.relay = '3'"),
        ("lamp", {"url": "/dev/null", "relay": 1, "rely": 2}, "drivers.lamp.rely = 2"),
        ("lamp", {"url": "/dev/null", "relay": 1, "timeout_s": 0}, "drivers.lamp.timeout_s = 0"),
        ("lamp", {"url": "", "relay": 1}, "drivers.lamp.url = ''"),
        (
            "safety", {"url": "/dev/null", "door_closed_gpio": 1, "motion_gpio": 1, "estop_gpio": 2},
            "drivers.safety.motion_gpio = 1"
        ),
        (
            "safety", {"url": "/dev/null", "door_closed_gpio": 0, "motion_gpio": 1, "estop_gpio": 2, "motion_level": 2},
            "drivers.safety.motion_level = 2"
        ),
        ("safety", {"url": "/dev/null", "door_closed_gpio": 0, "motion_gpio": 1}, "drivers.safety.estop_gpio"),
        ("beacon", {"url": "/dev/null", "relay": 1, "gpio": 2}, "drivers.beacon.relay = 1"),
        ("beacon", {"url": "/dev/null"}, "drivers.beacon.gpio = None"),
    ],
)
def test_bad_settings_are_one_line_errors_naming_file_field_value(
    role: str, settings: dict[str, Any], field: str
) -> None:
    context = DriverContext(clock=SimClock(), config_file="bench.toml")
    with pytest.raises(DriverConfigError) as err:
        create(role, {"kind": "numato"} | settings, context)
    message = str(err.value)
    assert message.startswith(f"bench.toml: {field}") and "\n" not in message


def test_two_drivers_on_one_url_must_agree_on_port_settings() -> None:
    context = DriverContext(clock=SimClock(), config_file="bench.toml")
    create("lamp", {"kind": "numato", "url": "/dev/ttyACM0", "relay": 0}, context)
    with pytest.raises(DriverConfigError, match="drivers.safety.url = '/dev/ttyACM0': another driver"):
        create(
            "safety",
            {
                "kind": "numato", "url": "/dev/ttyACM0", "baudrate": 9600, "door_closed_gpio": 0, "motion_gpio": 1,
                "estop_gpio": 2
            },
            context,
        )


def test_open_of_a_missing_device_raises_disconnected() -> None:
    lamp = create(
        "lamp", {"kind": "numato", "url": "/nonexistent/ttyACM9", "relay": 0}, DriverContext(clock=SimClock())
    )
    assert isinstance(lamp, NumatoLamp)
    with pytest.raises(DriverDisconnected, match="cannot open") as err:
        lamp.open()
    assert isinstance(err.value.__cause__, serial.SerialException)
    assert not lamp.is_open
    with pytest.raises(DriverError):
        lamp.on()


# -- the hardware rigs, run against fakes standing in for the hardware ------------------
def test_hardware_rigs_register_from_env_and_work(monkeypatch: pytest.MonkeyPatch) -> None:
    import tests.rigs_hardware as hw

    model = NumatoModel()
    lamps: dict[str, Any] = {}
    safeties: dict[str, Any] = {}
    monkeypatch.setattr(hw, "LAMP_RIGS", lamps)
    monkeypatch.setattr(hw, "SAFETY_RIGS", safeties)
    with PtyDevice(model) as device:
        monkeypatch.setenv("UVC_HW_NUMATO_URL", device.url)
        monkeypatch.setenv("UVC_HW_NUMATO_LAMP_RELAY", "11")
        monkeypatch.setenv("UVC_HW_NUMATO_SAFETY_GPIOS", "0,1,2")
        monkeypatch.setenv("UVC_HW_NUMATO_SAFETY_DRIVE_GPIOS", "3,4,5")
        hw._register_all()
        assert set(lamps) == {"hw-numato"} and set(safeties) == {"hw-numato"}
        with lamps["hw-numato"]() as rig, rig.driver as lamp:
            lamp.on()
            assert rig.energised() and model.relays[11]
            lamp.off()
            assert not rig.energised()
        with safeties["hw-numato"]() as rig, rig.driver:
            rig.set_input("motion", True)
            assert model.outputs[4] == 1  # the loopback output the suite drives
