"""RoboteQ dual-channel motor controllers over serial: drive base and battery.

Protocol (ASCII, commands end with ``\\r``; the controller echoes each command unless
echo is off): queries ``?C`` (absolute encoder counts, ``C=l:r``), ``?V 2`` (battery
volts times ten, ``V=241``), ``?FF`` (fault flags, ``FF=n``); commands ``!S cc nn``
(speed, RPM), ``!G cc nn`` (motor command -1000..1000) and ``^RWD nn`` (serial
watchdog in ms) answered ``+`` (accepted) or ``-`` (rejected). The pure codec below
parses replies strictly: a malformed one is a :class:`DriverProtocolError` naming the
command and the bytes.

The watchdog: only ``!`` commands refresh it; after it expires the next valid ``!``
command resumes every channel at its previous speed. So at connect and after every
reconnect the driver sends zero speed to both channels first, then sets ``^RWD``;
between those moments call :meth:`~drivers.base.DriveBase.set_wheel_velocity` at least
once per ``watchdog_ms`` while moving (the navigator does, every period).

Odometry integrates ``?C`` deltas (32-bit wrap handled) on the injected clock; after a
reconnect the counts are re-baselined, never integrated across the gap. *Unverified*:
the ``?V`` scale (tenths of a volt) and the ranges of ``!S`` / ``!G``, from the
manual's command pages; check them on the bench.
"""

from __future__ import annotations

import logging
import math
import re
from collections import deque
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, model_validator

from drivers.base import Battery, BatteryReading, DriveBase, Odometry
from drivers.clock import Clock
from drivers.errors import DriverDisconnected, DriverError, DriverProtocolError, DriverTimeout
from drivers.protocols.serialport import (
    PortClient,
    SerialPort,
    SerialSettings,
    note_failure,
    read_serial_config,
    shared_port,
)
from drivers.registry import DriverContext, driver_settings
from drivers.settings import Bool, Expect, PositiveFloat, PositiveInt, positive, refuse

log = logging.getLogger(__name__)

DEFAULT_BAUDRATE = 115200
GO_LIMIT = 1000
_INT = re.compile(r"[+-]?[0-9]{1,10}")
WATCHDOG_MAX_MS = 65000

#: ``?FF`` bits, from the protocol notes.
FAULT_BITS: tuple[str, ...] = (
    "overheat",
    "overvoltage",
    "undervoltage",
    "short circuit",
    "emergency stop",
    "sensor fault",
    "MOSFET failure",
    "default configuration loaded",
)


# ----------------------------------------------------------------------------------
# codec (pure)
def encode(command: str) -> bytes:
    return command.encode("ascii") + b"\r"


def _channel(channel: int) -> int:
    if isinstance(channel, bool) or not isinstance(channel, int) or channel < 1:
        raise ValueError(f"RoboteQ channel must be an integer >= 1, got {channel!r}")
    return channel


def speed_command(channel: int, rpm: int) -> str:
    return f"!S {_channel(channel)} {int(rpm)}"


def go_command(channel: int, value: int) -> str:
    if not -GO_LIMIT <= value <= GO_LIMIT:
        raise ValueError(f"!G value must be within -{GO_LIMIT}..{GO_LIMIT}, got {value!r}")
    return f"!G {_channel(channel)} {int(value)}"


def watchdog_command(ms: int) -> str:
    if not 0 <= ms <= WATCHDOG_MAX_MS:
        raise ValueError(f"watchdog must be 0..{WATCHDOG_MAX_MS} ms, got {ms!r}")
    return f"^RWD {int(ms)}"


def _text(command: str, line: bytes) -> str:
    try:
        text = line.decode("ascii").strip()
    except UnicodeDecodeError:
        raise DriverProtocolError(f"roboteq: bad reply to {command!r}: {line!r} (not ASCII)") from None
    if not text.isprintable():
        raise DriverProtocolError(f"roboteq: bad reply to {command!r}: {line!r} (control bytes)")
    return text


def check_echo(command: str, line: bytes) -> None:
    if _text(command, line) != command:
        raise DriverProtocolError(f"roboteq: bad reply to {command!r}: {line!r} (expected its echo)")


def parse_ack(command: str, line: bytes) -> None:
    """``+`` accepted; ``-`` rejected; anything else malformed."""
    text = _text(command, line)
    if text == "+":
        return
    if text == "-":
        raise DriverProtocolError(f"roboteq: controller rejected {command!r} (replied '-')")
    raise DriverProtocolError(f"roboteq: bad reply to {command!r}: {line!r} (expected '+' or '-')")


def parse_values(command: str, line: bytes, key: str, count: int) -> list[int]:
    """``KEY=v1:v2...`` with exactly ``count`` signed integers."""
    text = _text(command, line)
    head, sep, body = text.partition("=")
    values = body.split(":") if sep else []
    ok = head == key and len(values) == count and all(_INT.fullmatch(v) for v in values)
    if not ok:
        raise DriverProtocolError(
            f"roboteq: bad reply to {command!r}: {line!r} (expected {key}= with {count} integer(s))"
        )
    return [int(v) for v in values]


def decode_fault_flags(flags: int) -> list[str]:
    """Names of the set ``?FF`` bits, lowest first."""
    if flags < 0:
        raise ValueError(f"fault flags cannot be negative, got {flags}")
    names = [name for bit, name in enumerate(FAULT_BITS) if flags >> bit & 1]
    names += [f"fault bit {bit}" for bit in range(len(FAULT_BITS), flags.bit_length()) if flags >> bit & 1]
    return names


def count_delta(new: int, old: int) -> int:
    """Difference of two 32-bit signed counter readings, across a wrap."""
    return (new - old + 2**31) % 2**32 - 2**31


# ----------------------------------------------------------------------------------
class RoboteqLink:
    """Command-and-reply exchanges with a RoboteQ controller."""

    def __init__(self, client: PortClient, timeout_s: float, *, echo: bool = True) -> None:
        self.client = client
        self.timeout_s = timeout_s
        self.echo = echo

    def exchange(self, command: str) -> bytes:
        with self.client.session() as port:
            port.discard_input()
            port.write(encode(command))
            if self.echo:
                check_echo(command, port.read_line(self.timeout_s))
            return port.read_line(self.timeout_s)

    def command(self, command: str) -> None:
        parse_ack(command, self.exchange(command))

    def query(self, command: str, key: str, count: int) -> list[int]:
        return parse_values(command, self.exchange(command), key, count)


def _port_for(
    settings: SerialSettings, role: str, context: DriverContext, period_s: float
) -> tuple[SerialPort, float, float]:
    cfg = read_serial_config(settings, baudrate=DEFAULT_BAUDRATE, period_s=period_s)
    port = shared_port(
        context.shared, cfg.url, context.clock, cfg.port, config_file=context.config_file, field=f"drivers.{role}.url"
    )
    return port, cfg.timeout_s, cfg.period_s


Channel = Annotated[int, Expect("1 or 2", lambda v: 1 <= v <= 2)]


class RoboteqDriveSettings(SerialSettings):
    """``[drivers.drive]`` of ``kind = "roboteq"`` (see :class:`RoboteqDrive`)."""

    wheel_base_m: PositiveFloat = Field(description="distance between the wheel contact points (m)")
    wheel_diameter_m: PositiveFloat = Field(description="wheel diameter (m)")
    counts_per_rev: PositiveInt = Field(description="encoder counts per motor revolution, as '?C' counts them")
    gear_ratio: PositiveFloat = Field(default=1.0, description="motor revolutions per wheel revolution")
    max_wheel_speed_mps: PositiveFloat = Field(default=0.5, description="top wheel speed (m/s)")
    left_channel: Channel = Field(default=1, description="the left wheel's channel")
    right_channel: Channel = Field(default=2, description="the right wheel's channel")
    left_invert: Bool = Field(default=False, description="the left motor is mounted mirrored")
    right_invert: Bool = Field(default=False, description="the right motor is mounted mirrored")
    command: Annotated[Literal["speed", "go"], Expect("'speed' or 'go'")] = Field(
        default="speed", description="'!S' in motor RPM, or '!G' scaled by max_rpm"
    )
    max_rpm: PositiveFloat | None = Field(default=None, description="motor RPM of '!G 1000' (command = \"go\" only)")
    watchdog_ms: Annotated[int, Expect(f"1..{WATCHDOG_MAX_MS} ms", lambda v: 1 <= v <= WATCHDOG_MAX_MS)] = Field(
        default=500, description="the controller's command watchdog"
    )
    echo: Bool = Field(default=True, description="the controller echoes commands")

    @model_validator(mode="after")
    def _consistent(self) -> RoboteqDriveSettings:
        if self.left_channel == self.right_channel:
            raise refuse("right_channel", "must differ from left_channel", self.right_channel)
        if self.command == "go" and self.max_rpm is None:
            raise refuse("max_rpm", "missing")
        if self.command != "go" and "max_rpm" in self.model_fields_set:
            raise refuse("max_rpm", 'unknown setting unless command = "go"', self.max_rpm)
        return self


class RoboteqBatterySettings(SerialSettings):
    """``[drivers.battery]`` of ``kind = "roboteq"``: the battery volts, linear between
    empty and full."""

    empty_volts: PositiveFloat = Field(description="volts of an empty battery")
    full_volts: Annotated[float, Expect("volts above empty_volts", positive)] = Field(
        description="volts of a full battery"
    )
    echo: Bool = Field(default=True, description="the controller echoes commands")

    @model_validator(mode="after")
    def _order(self) -> RoboteqBatterySettings:
        if self.full_volts <= self.empty_volts:
            raise refuse("full_volts", "must be volts above empty_volts", self.full_volts)
        return self


def _positive(v: float) -> bool:
    return v > 0 and math.isfinite(v)


# ----------------------------------------------------------------------------------
class RoboteqDrive(DriveBase):
    """Two wheels on the two channels of a RoboteQ controller.

    Settings: ``url``; ``wheel_base_m``, ``wheel_diameter_m``, ``counts_per_rev``
    (encoder counts per motor revolution, as ``?C`` counts them), ``gear_ratio`` (motor
    revolutions per wheel revolution, default 1); ``left_channel`` / ``right_channel``
    (default 1 / 2), ``left_invert`` / ``right_invert`` (mirrored motors); ``command``
    ``"speed"`` (``!S`` in motor RPM, default) or ``"go"`` (``!G`` scaled by ``max_rpm``);
    ``max_wheel_speed_mps`` (default 0.5); ``watchdog_ms`` (1..65000, default 500);
    ``echo`` (default true); and the serial settings (``baudrate`` default 115200,
    ``period_s`` default 0.05).
    """

    kind: ClassVar[str] = "roboteq"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        wheel_base_m: float,
        wheel_diameter_m: float,
        counts_per_rev: int,
        gear_ratio: float = 1.0,
        max_wheel_speed_mps: float = 0.5,
        left_channel: int = 1,
        right_channel: int = 2,
        left_invert: bool = False,
        right_invert: bool = False,
        command: str = "speed",
        max_rpm: float | None = None,
        watchdog_ms: int = 500,
        echo: bool = True,
        timeout_s: float = 0.05,
        period_s: float = 0.05,
    ) -> None:
        super().__init__(
            name, clock, period_s=period_s, wheel_base_m=wheel_base_m, max_wheel_speed_mps=max_wheel_speed_mps
        )
        if not _positive(wheel_diameter_m):
            raise ValueError(f"wheel_diameter_m must be positive, got {wheel_diameter_m!r}")
        if not counts_per_rev > 0:
            raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev!r}")
        if not _positive(gear_ratio):
            raise ValueError(f"gear_ratio must be positive, got {gear_ratio!r}")
        if left_channel == right_channel:
            raise ValueError(f"left and right need different channels, both are {left_channel}")
        if command not in ("speed", "go"):
            raise ValueError(f"command must be 'speed' or 'go', got {command!r}")
        if command == "go" and (max_rpm is None or not _positive(max_rpm)):
            raise ValueError(f"command 'go' needs a positive max_rpm, got {max_rpm!r}")
        if not 1 <= watchdog_ms <= WATCHDOG_MAX_MS:
            raise ValueError(f"watchdog_ms must be 1..{WATCHDOG_MAX_MS}, got {watchdog_ms!r}")
        self.wheel_diameter_m = float(wheel_diameter_m)
        self.counts_per_rev = int(counts_per_rev)
        self.gear_ratio = float(gear_ratio)
        self.channels = (_channel(left_channel), _channel(right_channel))
        self.signs = (-1 if left_invert else 1, -1 if right_invert else 1)
        self.command_mode = command
        self.max_rpm = max_rpm
        self.watchdog_ms = int(watchdog_ms)
        self._client = PortClient(port, self._init_device, priority=0)
        self._link = RoboteqLink(self._client, timeout_s, echo=echo)
        self._counts: tuple[int, int] | None = None
        self._counts_s: float | None = None
        self._odom = Odometry(t_s=clock.now())
        self._fault_flags = 0
        #: The last commands sent (newest last), for logs and tests.
        self.sent: deque[str] = deque(maxlen=64)

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> RoboteqDrive:
        s = driver_settings(RoboteqDriveSettings, role, settings, context)
        port, timeout_s, period_s = _port_for(s, role, context, 0.05)
        return cls(
            role, context.clock, port=port, timeout_s=timeout_s, period_s=period_s, wheel_base_m=s.wheel_base_m,
            wheel_diameter_m=s.wheel_diameter_m, counts_per_rev=s.counts_per_rev, gear_ratio=s.gear_ratio,
            max_wheel_speed_mps=s.max_wheel_speed_mps, left_channel=s.left_channel, right_channel=s.right_channel,
            left_invert=s.left_invert, right_invert=s.right_invert, command=s.command,
            max_rpm=s.max_rpm if s.command == "go" else None, watchdog_ms=s.watchdog_ms, echo=s.echo,
        )

    @property
    def port(self) -> SerialPort:
        return self._client.port

    # -- conversions --------------------------------------------------------------
    def motor_rpm(self, wheel_mps: float) -> float:
        """Motor RPM for a wheel surface speed (before the channel's sign)."""
        return wheel_mps / (math.pi * self.wheel_diameter_m) * 60.0 * self.gear_ratio

    def _wheel_command(self, index: int, wheel_mps: float) -> str:
        rpm = self.signs[index] * self.motor_rpm(wheel_mps)
        channel = self.channels[index]
        if self.command_mode == "speed":
            return speed_command(channel, round(rpm))
        if self.max_rpm is None:
            raise RuntimeError("command 'go' without max_rpm (the constructor refuses it)")
        value = max(-GO_LIMIT, min(GO_LIMIT, round(rpm / self.max_rpm * GO_LIMIT)))
        return go_command(channel, value)

    def _metres(self, counts: int) -> float:
        return counts / (self.counts_per_rev * self.gear_ratio) * math.pi * self.wheel_diameter_m

    # -- device -------------------------------------------------------------------
    def _send(self, command: str) -> None:
        self.sent.append(command)
        self._link.command(command)
        self._seen()

    def _send_wheels(self, left_mps: float, right_mps: float) -> None:
        self._send(self._wheel_command(0, left_mps))
        self._send(self._wheel_command(1, right_mps))

    def _init_device(self) -> None:
        """Zero speed first (the watchdog would resume old speeds), then the watchdog."""
        self._cmd_left_mps = self._cmd_right_mps = 0.0
        self._counts = None
        self._send_wheels(0.0, 0.0)
        self._send(watchdog_command(self.watchdog_ms))
        self._read_counts()
        self._read_faults()

    def _read_counts(self) -> None:
        raw = self._link.query("?C", "C", 2)
        by_channel = {1: raw[0], 2: raw[1]}
        counts = (self.signs[0] * by_channel[self.channels[0]], self.signs[1] * by_channel[self.channels[1]])
        now = self.clock.now()
        if self._counts is not None and self._counts_s is not None:
            dl = self._metres(count_delta(counts[0], self._counts[0]))
            dr = self._metres(count_delta(counts[1], self._counts[1]))
            self._integrate(dl, dr, now - self._counts_s, now)
        else:
            self._odom = Odometry(self._odom.x_m, self._odom.y_m, self._odom.yaw_rad, 0.0, 0.0, now)
        self._counts, self._counts_s = counts, now
        self._seen()

    def _integrate(self, dl_m: float, dr_m: float, dt_s: float, now_s: float) -> None:
        o = self._odom
        ds = 0.5 * (dl_m + dr_m)
        dyaw = (dr_m - dl_m) / self.wheel_base_m
        mid = o.yaw_rad + 0.5 * dyaw
        yaw = math.atan2(math.sin(o.yaw_rad + dyaw), math.cos(o.yaw_rad + dyaw))
        v, w = (ds / dt_s, dyaw / dt_s) if dt_s > 0 else (o.v_mps, o.w_radps)
        self._odom = Odometry(o.x_m + ds * math.cos(mid), o.y_m + ds * math.sin(mid), yaw, v, w, now_s)

    def _read_faults(self) -> None:
        (flags,) = self._link.query("?FF", "FF", 1)
        if flags < 0:
            raise DriverProtocolError(f"roboteq: bad reply to '?FF': FF={flags} (negative)")
        if flags != self._fault_flags:
            log.warning("%s: fault flags %#x: %s", self.name, flags, ", ".join(decode_fault_flags(flags)) or "none")
        self._fault_flags = flags
        self._seen()

    def _guard(self, action: Any) -> None:
        try:
            action()
        except DriverError as err:
            note_failure(self, err)
            raise

    # -- hooks --------------------------------------------------------------------
    def _open(self) -> None:
        self._client.open()

    def _close(self) -> None:
        try:
            if self._client.port.connected:
                self._send_wheels(0.0, 0.0)
        except DriverError as err:
            log.warning("%s: could not send zero speed while closing: %s", self.name, err)
        finally:
            self._client.close()

    def _poll(self) -> None:
        try:
            self._read_counts()
            self._read_faults()
        except DriverTimeout as err:
            log.debug("%s: %s", self.name, err)

    def _set_wheels(self, left_mps: float, right_mps: float) -> None:
        self._guard(lambda: self._send_wheels(left_mps, right_mps))

    def _stop(self) -> None:
        self._guard(lambda: self._send_wheels(0.0, 0.0))

    def _odometry(self) -> Odometry:
        return self._odom

    def encoder_counts(self) -> tuple[int, int] | None:
        return self._counts

    @property
    def fault_flags(self) -> int:
        return self._fault_flags

    def faults(self) -> list[str]:
        return decode_fault_flags(self._fault_flags) if self.is_open else []


# ----------------------------------------------------------------------------------
class RoboteqBattery(Battery):
    """Battery volts from ``?V 2`` (tenths of a volt); ``fraction`` is linear between
    ``empty_volts`` and ``full_volts``, clamped to 0..1.

    Settings: ``url``, ``empty_volts``, ``full_volts``, ``echo`` (default true), and the
    serial settings (``period_s`` default 1 s). Shares the port with a
    :class:`RoboteqDrive` on the same URL.
    """

    kind: ClassVar[str] = "roboteq"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        empty_volts: float,
        full_volts: float,
        echo: bool = True,
        timeout_s: float = 0.05,
        period_s: float = 1.0,
    ) -> None:
        super().__init__(name, clock, period_s=period_s)
        if not 0 < empty_volts < full_volts:
            raise ValueError(f"need 0 < empty_volts < full_volts, got {empty_volts!r}, {full_volts!r}")
        self.empty_volts = float(empty_volts)
        self.full_volts = float(full_volts)
        self._client = PortClient(port, self._init_device, priority=20)
        self._link = RoboteqLink(self._client, timeout_s, echo=echo)
        self._reading_now = BatteryReading()

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> RoboteqBattery:
        s = driver_settings(RoboteqBatterySettings, role, settings, context)
        port, timeout_s, period_s = _port_for(s, role, context, 1.0)
        return cls(
            role, context.clock, port=port, empty_volts=s.empty_volts, full_volts=s.full_volts, echo=s.echo,
            timeout_s=timeout_s, period_s=period_s
        )

    @property
    def port(self) -> SerialPort:
        return self._client.port

    def _init_device(self) -> None:
        self._read_volts()

    def _read_volts(self) -> None:
        try:
            (tenths,) = self._link.query("?V 2", "V", 1)
        except (DriverDisconnected, DriverProtocolError):
            self._reading_now = BatteryReading()
            raise
        if tenths < 0:
            raise DriverProtocolError(f"roboteq: bad reply to '?V 2': V={tenths} (negative volts)")
        volts = tenths / 10.0
        fraction = min(1.0, max(0.0, (volts - self.empty_volts) / (self.full_volts - self.empty_volts)))
        self._reading_now = BatteryReading(volts, fraction, self.clock.now())
        self._seen()

    def _open(self) -> None:
        self._client.open()

    def _close(self) -> None:
        self._client.close()
        self._reading_now = BatteryReading()

    def _poll(self) -> None:
        try:
            self._read_volts()
        except DriverTimeout as err:
            log.debug("%s: %s", self.name, err)

    def _reading(self) -> BatteryReading:
        return self._reading_now
