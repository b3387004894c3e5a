"""The shared serial transport: opening by URL, line I/O, timeouts, loss, backoff,
re-initialisation order, shared ports and serial settings."""

from __future__ import annotations

import os
import pty
import time
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial

from drivers.clock import SimClock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverError, DriverTimeout
from drivers.fakes import NumatoModel, PtyDevice
from drivers.protocols.serialport import (
    MAX_LINE_BYTES,
    PortClient,
    PortSettings,
    SerialPort,
    SerialSettings,
    read_serial_config,
    shared_port,
)
from drivers.registry import DriverContext, driver_settings


class RawPty:
    """A bare pty: the test writes the device side by hand."""

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.url = os.ttyname(self.slave)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


@pytest.fixture
def raw() -> Iterator[RawPty]:
    p = RawPty()
    yield p
    p.close()


@pytest.fixture
def port(raw: RawPty) -> Iterator[SerialPort]:
    sp = SerialPort(raw.url, SimClock())
    client = PortClient(sp)
    client.open()
    yield sp
    client.close()


def test_lines_split_on_any_terminator_and_skip_empty_ones(raw: RawPty, port: SerialPort) -> None:
    os.write(raw.master, b"first\n\rsecond\r\n\nthird\rtail")
    assert port.read_line(0.2) == b"first"
    assert port.read_line(0.2) == b"second"
    assert port.read_line(0.2) == b"third"
    with pytest.raises(DriverTimeout, match=r"no reply line within 30 ms \(got b'tail'\)"):
        port.read_line(0.03)


def test_read_timeout_is_short_and_bounded(port: SerialPort) -> None:
    start = time.monotonic()
    with pytest.raises(DriverTimeout):
        port.read_line(0.05)
    elapsed = time.monotonic() - start
    assert 0.04 <= elapsed < 0.5


def test_read_exact(raw: RawPty, port: SerialPort) -> None:
    os.write(raw.master, b"\xa0\x01\x01\xa2\xff")
    assert port.read_exact(4, 0.2) == b"\xa0\x01\x01\xa2"
    with pytest.raises(DriverTimeout, match="1 of 2 bytes"):
        port.read_exact(2, 0.03)


def test_a_babbling_device_cannot_grow_the_buffer(raw: RawPty, port: SerialPort) -> None:
    os.write(raw.master, b"x" * (MAX_LINE_BYTES + 100))
    with pytest.raises(DriverTimeout, match="no line end"):
        port.read_line(0.5)


def test_discard_input_drops_late_replies(raw: RawPty, port: SerialPort) -> None:
    os.write(raw.master, b"late\r")
    time.sleep(0.01)
    port.discard_input()
    os.write(raw.master, b"fresh\r")
    assert port.read_line(0.2) == b"fresh"


def test_writes_reach_the_device_and_are_counted(raw: RawPty, port: SerialPort) -> None:
    port.write(b"ver\r")
    assert os.read(raw.master, 16) == b"ver\r"
    assert port.bytes_written == 4


def test_loop_url_opens_through_serial_for_url() -> None:
    sp = SerialPort("loop://", SimClock())
    client = PortClient(sp)
    client.open()
    try:
        sp.write(b"hello\r")
        assert sp.read_line(0.2) == b"hello"
    finally:
        client.close()
    assert not sp.connected


def test_missing_device_and_bad_url_cannot_open() -> None:
    with pytest.raises(DriverDisconnected, match="cannot open") as err:
        PortClient(SerialPort("/nonexistent/ttyUSB7", SimClock())).open()
    assert isinstance(err.value.__cause__, serial.SerialException)
    # the path once (pyserial's own text repeats it: "[Errno 2] could not open port P: ... 'P'")
    assert str(err.value).count("/nonexistent/ttyUSB7") == 1, str(err.value)
    with pytest.raises(DriverDisconnected, match="nosuch://x: cannot open") as err:
        PortClient(SerialPort("nosuch://x", SimClock())).open()
    assert isinstance(err.value.__cause__, ValueError)


def test_unplug_raises_disconnected_from_the_serial_exception(raw: RawPty, port: SerialPort) -> None:
    raw.close()
    time.sleep(0.05)  # the kernel hangs the pty up asynchronously
    with pytest.raises(DriverDisconnected) as err:
        port.read_line(0.2)
    assert isinstance(err.value.__cause__, (serial.SerialException, OSError))
    assert not port.connected
    with pytest.raises(DriverDisconnected, match="next reconnect attempt in 0.20 s"):
        port.write(b"x")


def test_reconnect_backs_off_on_the_clock_then_re_initialises_in_priority_order(tmp_path: Path) -> None:
    clock = SimClock()
    model = NumatoModel()
    order: list[str] = []
    with PtyDevice(model, link_path=tmp_path / "dev") as device:
        sp = SerialPort(device.url, clock, PortSettings(reconnect_min_s=0.1, reconnect_max_s=0.5))
        late = PortClient(sp, lambda: order.append("late"), priority=20)
        first = PortClient(sp, lambda: order.append("first"), priority=0)
        late.open()
        first.open()
        assert order == ["late", "first"] and sp.users == 2
        order.clear()
        device.unplug()
        with pytest.raises(DriverDisconnected):
            with late.session() as p:
                p.write(b"ver\r")
        waits = []
        for _ in range(5):
            clock.advance(1.0)
            with pytest.raises(DriverDisconnected) as err:
                with late.session():
                    pass
            waits.append(str(err.value).rsplit("next attempt in ", 1)[1])
        assert waits == ["0.20 s", "0.40 s", "0.50 s", "0.50 s", "0.50 s"]
        device.replug()
        with pytest.raises(DriverDisconnected, match="next reconnect attempt"):
            with late.session():  # the last failure scheduled the next attempt 0.5 s out
                pass
        clock.advance(0.5)
        with late.session() as p:
            p.write(b"ver\r")
            assert p.read_line(0.2) == b"ver"
        assert order == ["first", "late"]  # the lowest priority number re-initialises first
        assert sp.reconnects == 1 and sp.generation == 2
        late.close()
        first.close()
        assert not sp.connected and sp.users == 0


def test_a_failing_init_releases_the_port_and_is_retried(tmp_path: Path) -> None:
    calls = {"n": 0}

    def init() -> None:
        calls["n"] += 1
        if calls["n"] == 1:
            raise DriverTimeout("no answer")

    with PtyDevice(NumatoModel()) as device:
        sp = SerialPort(device.url, SimClock())
        client = PortClient(sp, init)
        with pytest.raises(DriverTimeout):
            client.open()
        assert sp.users == 0 and not sp.connected and not client.is_open
        client.open()
        assert calls["n"] == 2 and client.is_open
        client.close()


def test_session_on_a_closed_client_is_an_error() -> None:
    client = PortClient(SerialPort("loop://", SimClock()))
    with pytest.raises(DriverError, match="not open"):
        with client.session():
            pass


def test_shared_ports_are_one_object_per_url() -> None:
    shared: dict[str, object] = {}
    clock = SimClock()
    a = shared_port(shared, "/dev/ttyACM0", clock, PortSettings(19200), config_file="m.toml", field="drivers.lamp.url")
    b = shared_port(
        shared, "/dev/ttyACM0", clock, PortSettings(19200), config_file="m.toml", field="drivers.safety.url"
    )
    c = shared_port(shared, "/dev/ttyACM1", clock, PortSettings(19200), config_file="m.toml", field="drivers.drive.url")
    assert a is b and a is not c
    with pytest.raises(DriverConfigError, match=r"^m.toml: drivers.safety.url = '/dev/ttyACM0': another driver"):
        shared_port(shared, "/dev/ttyACM0", clock, PortSettings(9600), config_file="m.toml", field="drivers.safety.url")


@pytest.mark.parametrize(
    "settings, field",
    [
        ({}, "drivers.lamp.url"),
        ({"url": ""}, "drivers.lamp.url = ''"),
        ({"url": "x", "timeout_s": -1}, "drivers.lamp.timeout_s = -1"),
        ({"url": "x", "period_s": float("nan")}, "drivers.lamp.period_s = nan"),
        ({"url": "x", "baudrate": 0}, "drivers.lamp.baudrate = 0"),
        ({"url": "x", "baudrate": 9600.0}, "drivers.lamp.baudrate = 9600.0"),
        ({"url": "x", "reconnect_min_s": 2.0, "reconnect_max_s": 1.0}, "drivers.lamp.reconnect_max_s = 1.0"),
    ],
)
def test_serial_settings_are_validated(settings: dict[str, object], field: str) -> None:
    context = DriverContext(clock=SimClock(), config_file="m.toml")
    with pytest.raises(DriverConfigError) as err:
        read_serial_config(driver_settings(SerialSettings, "lamp", settings, context), baudrate=9600)
    assert str(err.value).startswith(f"m.toml: {field}")


def test_port_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="baudrate"):
        PortSettings(0)
    with pytest.raises(ValueError, match="reconnect"):
        PortSettings(9600, reconnect_min_s=1.0, reconnect_max_s=0.5)
