"""Numato Lab USB relay / GPIO modules: lamp relay, safety inputs, beacon.

Protocol (ASCII over USB CDC, commands end with ``\\r``): ``relay on N``, ``relay off N``,
``relay read N``, ``gpio set N``, ``gpio clear N``, ``gpio read N``, ``adc read N``,
``ver``, ``id get``. The module echoes every command; a read is followed by its value
line (``on`` / ``off``, ``0`` / ``1``, ``0``..``1023``). Lines end with ``\\n\\r`` and the
module prints a ``>`` prompt; both are tolerated, nothing else is. Indices 10 and up are
letters (``A`` = 10 ... ``V`` = 31): ``relay on 12`` would silently switch relay 1, so
:func:`index_token` encodes them.

The codec functions are pure (text or bytes in, typed values out) and raise
:class:`DriverProtocolError` with one line naming the command and the bytes. The
drivers share one :class:`drivers.protocols.serialport.SerialPort` per URL, so the lamp relay
and the safety inputs of one module may sit on the same port.

Safe state: at open, at close and after every reconnect the lamp relay is switched off
(a reconnect never re-energises the lamp by itself: the caller must ask again) and the
beacon is re-set to its last state.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal, overload

from pydantic import Field, model_validator

from drivers.base import SILENT_PERIODS, Beacon, Lamp, LampState, SafetyInputs, SafetyReading
from drivers.clock import Clock
from drivers.errors import DriverDisconnected, DriverError, DriverFault, DriverProtocolError, DriverTimeout
from drivers.protocols.serialport import (
    PortClient,
    SerialPort,
    SerialSettings,
    note_failure,
    read_serial_config,
    shared_port,
)
from drivers.registry import DriverContext, driver_settings
from drivers.settings import Expect, refuse

log = logging.getLogger(__name__)

#: Highest relay / GPIO / ADC index the letter encoding reaches (``V``).
MAX_INDEX = 31
ADC_MAX = 1023
DEFAULT_BAUDRATE = 19200


# ----------------------------------------------------------------------------------
# codec (pure)
def index_token(index: int) -> str:
    """``0``-``9`` as digits, ``10``-``31`` as ``A``-``V`` (the module reads one character)."""
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= MAX_INDEX:
        raise ValueError(f"Numato index must be an integer 0..{MAX_INDEX}, got {index!r}")
    return str(index) if index < 10 else chr(ord("A") + index - 10)


def token_index(token: str) -> int:
    """Inverse of :func:`index_token`."""
    if len(token) == 1 and token.isdigit():
        return int(token)
    if len(token) == 1 and "A" <= token.upper() <= chr(ord("A") + MAX_INDEX - 10):
        return ord(token.upper()) - ord("A") + 10
    raise ValueError(f"not a Numato index token: {token!r}")


def relay_command(action: str, index: int) -> str:
    if action not in ("on", "off", "read"):
        raise ValueError(f"relay action must be on, off or read, got {action!r}")
    return f"relay {action} {index_token(index)}"


def gpio_command(action: str, index: int) -> str:
    if action not in ("set", "clear", "read"):
        raise ValueError(f"gpio action must be set, clear or read, got {action!r}")
    return f"gpio {action} {index_token(index)}"


def adc_command(index: int) -> str:
    return f"adc read {index_token(index)}"


def encode(command: str) -> bytes:
    """The bytes sent for ``command``."""
    return command.encode("ascii") + b"\r"


def _bad(command: str, line: bytes, expected: str) -> DriverProtocolError:
    return DriverProtocolError(f"numato: bad reply to {command!r}: {line!r} (expected {expected})")


def _text(command: str, line: bytes, expected: str) -> str:
    """A reply line as text, without the ``>`` prompt and surrounding blanks."""
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise _bad(command, line, expected) from None
    text = text.strip()
    while text.startswith(">"):
        text = text[1:].lstrip()
    if not text.isprintable():
        raise _bad(command, line, expected)
    return text


def check_echo(command: str, line: bytes) -> None:
    """The module's echo of ``command``; anything else is a protocol error."""
    if _text(command, line, "its echo") != command:
        raise _bad(command, line, "its echo")


def parse_relay_state(command: str, line: bytes) -> bool:
    text = _text(command, line, "'on' or 'off'")
    if text == "on":
        return True
    if text == "off":
        return False
    raise _bad(command, line, "'on' or 'off'")


def parse_gpio_level(command: str, line: bytes) -> int:
    text = _text(command, line, "'0' or '1'")
    if text not in ("0", "1"):
        raise _bad(command, line, "'0' or '1'")
    return int(text)


def parse_adc(command: str, line: bytes) -> int:
    text = _text(command, line, f"an integer 0..{ADC_MAX}")
    if not text.isdigit() or not 0 <= int(text) <= ADC_MAX:
        raise _bad(command, line, f"an integer 0..{ADC_MAX}")
    return int(text)


def parse_version(command: str, line: bytes) -> str:
    text = _text(command, line, "a version string")
    if not text or not text.isalnum():
        raise _bad(command, line, "a version string")
    return text


# ----------------------------------------------------------------------------------
class NumatoLink:
    """Command-and-reply exchanges with one Numato module over a :class:`PortClient`."""

    def __init__(self, client: PortClient, timeout_s: float) -> None:
        self.client = client
        self.timeout_s = timeout_s

    @overload
    def _exchange(self, command: str, *, value: Literal[True]) -> bytes: ...
    @overload
    def _exchange(self, command: str, *, value: Literal[False]) -> None: ...
    def _exchange(self, command: str, *, value: bool) -> bytes | None:
        with self.client.session() as port:
            port.discard_input()
            port.write(encode(command))
            check_echo(command, port.read_line(self.timeout_s))
            return port.read_line(self.timeout_s) if value else None

    def send(self, command: str) -> None:
        self._exchange(command, value=False)

    def query(self, command: str) -> bytes:
        return self._exchange(command, value=True)

    def relay(self, index: int, on: bool) -> None:
        self.send(relay_command("on" if on else "off", index))

    def relay_read(self, index: int) -> bool:
        command = relay_command("read", index)
        return parse_relay_state(command, self.query(command))

    def gpio(self, index: int, high: bool) -> None:
        self.send(gpio_command("set" if high else "clear", index))

    def gpio_read(self, index: int) -> int:
        command = gpio_command("read", index)
        return parse_gpio_level(command, self.query(command))

    def adc_read(self, index: int) -> int:
        command = adc_command(index)
        return parse_adc(command, self.query(command))

    def version(self) -> str:
        return parse_version("ver", self.query("ver"))


Index = Annotated[int, Expect(f"an integer 0..{MAX_INDEX}", lambda v: 0 <= v <= MAX_INDEX)]
Level = Annotated[int, Expect("0 or 1", lambda v: v in (0, 1))]


class NumatoLampSettings(SerialSettings):
    """``[drivers.lamp]`` of ``kind = "numato"``."""

    relay: Index = Field(description="the lamp contactor's relay")


class NumatoSafetySettings(SerialSettings):
    """``[drivers.safety]`` of ``kind = "numato"``: a GPIO per input, and the level that
    means true."""

    door_closed_gpio: Index = Field(description="the door switch's GPIO")
    motion_gpio: Index = Field(description="the motion sensor's GPIO")
    estop_gpio: Index = Field(description="the e-stop loop's GPIO")
    door_closed_level: Level = Field(default=1, description="the level that means the door is closed")
    motion_level: Level = Field(default=1, description="the level that means motion")
    estop_pressed_level: Level = Field(default=1, description="the level that means the e-stop is pressed")

    @model_validator(mode="after")
    def _distinct(self) -> NumatoSafetySettings:
        seen: dict[int, str] = {}
        for key in ("door_closed_gpio", "motion_gpio", "estop_gpio"):
            index = getattr(self, key)
            if index in seen:
                raise refuse(key, f"same GPIO as {seen[index]}", index)
            seen[index] = key
        return self


class NumatoBeaconSettings(SerialSettings):
    """``[drivers.beacon]`` of ``kind = "numato"``: exactly one of ``relay`` and ``gpio``."""

    relay: Index | None = Field(default=None, description="the beacon's relay")
    gpio: Index | None = Field(default=None, description="the beacon's GPIO (output)")

    @model_validator(mode="after")
    def _one_output(self) -> NumatoBeaconSettings:
        if (self.relay is None) == (self.gpio is None):
            key, value = ("relay", self.relay) if self.relay is not None else ("gpio", self.gpio)
            raise refuse(key, "set exactly one of relay or gpio", value)
        return self


def _port_for(settings: SerialSettings, role: str, context: DriverContext) -> tuple[SerialPort, float, float]:
    cfg = read_serial_config(settings, baudrate=DEFAULT_BAUDRATE)
    port = shared_port(
        context.shared, cfg.url, context.clock, cfg.port, config_file=context.config_file, field=f"drivers.{role}.url"
    )
    return port, cfg.timeout_s, cfg.period_s


# ----------------------------------------------------------------------------------
class NumatoLamp(Lamp):
    """The lamp on one Numato relay, read back with ``relay read`` at every poll.

    Settings: ``url``, ``relay`` (0..31), and the serial settings of
    :func:`drivers.protocols.serialport.read_serial_config`.
    """

    kind: ClassVar[str] = "numato"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        relay: int,
        timeout_s: float = 0.05,
        period_s: float = 0.1,
        lamp_hours: float = 0.0,
    ) -> None:
        super().__init__(name, clock, period_s=period_s, lamp_hours=lamp_hours)
        index_token(relay)
        self.relay = relay
        self._client = PortClient(port, self._init_device, priority=0)
        self._link = NumatoLink(self._client, timeout_s)
        self._read: bool | None = None
        self._read_s: float | None = None

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> NumatoLamp:
        s = driver_settings(NumatoLampSettings, role, settings, context)
        port, timeout_s, period_s = _port_for(s, role, context)
        return cls(role, context.clock, port=port, relay=s.relay, timeout_s=timeout_s, period_s=period_s)

    @property
    def port(self) -> SerialPort:
        return self._client.port

    # -- device -------------------------------------------------------------------
    def _init_device(self) -> None:
        """Safe state: relay off. After a reconnect an ON command is forgotten."""
        if self._commanded is LampState.ON:
            log.warning("%s: reconnected with the lamp commanded on: switched off, ask again", self.name)
            self._forget_on()
        self._read = None
        self._switch(False)

    def _switch(self, on: bool) -> None:
        self._link.relay(self.relay, on)
        state = self._link.relay_read(self.relay)
        self._store(state)
        if state != on:
            raise DriverFault(
                f"{self.name}: relay {self.relay} reads back {'on' if state else 'off'}"
                f" after 'relay {'on' if on else 'off'}'"
            )

    def _store(self, state: bool) -> None:
        self._read = state
        self._read_s = self.clock.now()
        self._seen()

    def _guard(self, action: Any) -> None:
        try:
            action()
        except DriverError as err:
            if isinstance(err, (DriverDisconnected, DriverProtocolError)):
                self._read = None
            note_failure(self, err)
            raise

    # -- hooks --------------------------------------------------------------------
    def _open(self) -> None:
        self._client.open()

    def _close(self) -> None:
        try:
            if self._client.port.connected:
                self._link.relay(self.relay, False)
        except DriverError as err:
            log.warning("%s: could not switch the relay off while closing: %s", self.name, err)
        finally:
            self._read = None
            self._client.close()

    def _poll(self) -> None:
        try:
            self._store(self._link.relay_read(self.relay))
        except DriverTimeout as err:  # silence is judged by the health clock
            log.debug("%s: %s", self.name, err)
        except (DriverDisconnected, DriverProtocolError):
            self._read = None
            raise

    def _on(self) -> None:
        self._guard(lambda: self._switch(True))

    def _off(self) -> None:
        self._guard(lambda: self._switch(False))

    def _read_back(self) -> LampState:
        if self._read is None or self._read_s is None:
            return LampState.UNKNOWN
        if self.clock.now() - self._read_s > SILENT_PERIODS * self.period_s:
            return LampState.UNKNOWN
        return LampState.ON if self._read else LampState.OFF


# ----------------------------------------------------------------------------------
SAFETY_INPUTS: tuple[str, ...] = ("door_closed", "motion", "estop_pressed")


class NumatoSafety(SafetyInputs):
    """Door interlock, motion sensor and e-stop on three Numato GPIO inputs.

    Settings: ``url``, ``door_closed_gpio``, ``motion_gpio``, ``estop_gpio`` (distinct
    0..31), and the level meaning "true" per input: ``door_closed_level``,
    ``motion_level``, ``estop_pressed_level`` (0 or 1, default 1). Each poll reads the
    three inputs; each value carries the clock time it was read. After a disconnect the
    values are forgotten (``None``) until they are read again.
    """

    kind: ClassVar[str] = "numato"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        gpios: Mapping[str, int],
        true_levels: Mapping[str, int] | None = None,
        timeout_s: float = 0.05,
        period_s: float = 0.1,
    ) -> None:
        super().__init__(name, clock, period_s=period_s)
        if set(gpios) != set(SAFETY_INPUTS):
            raise ValueError(f"gpios must name exactly {SAFETY_INPUTS}, got {sorted(gpios)}")
        if len(set(gpios.values())) != len(gpios):
            raise ValueError(f"safety inputs need distinct GPIOs, got {dict(gpios)}")
        for index in gpios.values():
            index_token(index)
        levels = {name: 1 for name in SAFETY_INPUTS} | dict(true_levels or {})
        self.gpios = dict(gpios)
        self.true_levels = levels
        self._client = PortClient(port, self._init_device, priority=10)
        self._link = NumatoLink(self._client, timeout_s)
        self._values: dict[str, tuple[bool, float] | None] = {name: None for name in SAFETY_INPUTS}

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> NumatoSafety:
        s = driver_settings(NumatoSafetySettings, role, settings, context)
        port, timeout_s, period_s = _port_for(s, role, context)
        gpios = {"door_closed": s.door_closed_gpio, "motion": s.motion_gpio, "estop_pressed": s.estop_gpio}
        levels = {
            "door_closed": s.door_closed_level, "motion": s.motion_level, "estop_pressed": s.estop_pressed_level
        }
        return cls(
            role, context.clock, port=port, gpios=gpios, true_levels=levels, timeout_s=timeout_s, period_s=period_s
        )

    @property
    def port(self) -> SerialPort:
        return self._client.port

    def _init_device(self) -> None:
        self._read_all()

    def _read_all(self) -> None:
        try:
            for name in SAFETY_INPUTS:
                level = self._link.gpio_read(self.gpios[name])
                self._values[name] = (level == self.true_levels[name], self.clock.now())
                self._seen()
        except DriverDisconnected:
            self._values = {name: None for name in SAFETY_INPUTS}
            raise

    def _open(self) -> None:
        self._client.open()

    def _close(self) -> None:
        self._values = {name: None for name in SAFETY_INPUTS}
        self._client.close()

    def _poll(self) -> None:
        try:
            self._read_all()
        except DriverTimeout as err:
            log.debug("%s: %s", self.name, err)

    def _reading(self) -> SafetyReading:
        def part(name: str) -> tuple[bool | None, float | None]:
            value = self._values[name]
            return (None, None) if value is None else value

        door, door_s = part("door_closed")
        motion, motion_s = part("motion")
        estop, estop_s = part("estop_pressed")
        return SafetyReading(door, door_s, motion, motion_s, estop, estop_s)


# ----------------------------------------------------------------------------------
class NumatoBeacon(Beacon):
    """Warning light / buzzer on a Numato relay or GPIO output (exactly one of
    ``relay`` or ``gpio``). Polls ``ver`` as a heartbeat (reading a GPIO back would turn
    it into an input). Re-set to its last state after a reconnect; off at close."""

    kind: ClassVar[str] = "numato"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        relay: int | None = None,
        gpio: int | None = None,
        timeout_s: float = 0.05,
        period_s: float = 0.1,
    ) -> None:
        super().__init__(name, clock, period_s=period_s)
        index = relay if relay is not None else gpio
        if (relay is None) == (gpio is None) or index is None:
            raise ValueError("a Numato beacon needs exactly one of relay or gpio")
        index_token(index)
        self.relay = relay
        self.gpio = gpio
        self._client = PortClient(port, self._init_device, priority=5)
        self._link = NumatoLink(self._client, timeout_s)
        self._lit = False

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> NumatoBeacon:
        s = driver_settings(NumatoBeaconSettings, role, settings, context)
        port, timeout_s, period_s = _port_for(s, role, context)
        return cls(role, context.clock, port=port, relay=s.relay, gpio=s.gpio, timeout_s=timeout_s, period_s=period_s)

    @property
    def port(self) -> SerialPort:
        return self._client.port

    @property
    def is_on(self) -> bool:
        return self._lit

    def _write(self, on: bool) -> None:
        if self.relay is not None:
            self._link.relay(self.relay, on)
        else:
            if self.gpio is None:
                raise RuntimeError("a beacon with neither relay nor gpio (the constructor refuses it)")
            self._link.gpio(self.gpio, on)
        self._seen()

    def _init_device(self) -> None:
        self._write(self._lit)

    def _open(self) -> None:
        self._client.open()

    def _close(self) -> None:
        try:
            if self._client.port.connected:
                self._write(False)
        except DriverError as err:
            log.warning("%s: could not switch the beacon off while closing: %s", self.name, err)
        finally:
            self._client.close()

    def _poll(self) -> None:
        try:
            self._link.version()
            self._seen()
        except DriverTimeout as err:
            log.debug("%s: %s", self.name, err)

    def _set(self, on: bool) -> None:
        self._lit = on
        try:
            self._write(on)
        except DriverError as err:
            note_failure(self, err)
            raise
