"""LCUS-type USB relay boards (CH340, 9600 8N1) switching the lamp.

Frame (pure codec below): ``A0 addr state checksum`` with checksum = the sum of the
first three bytes mod 256 (``A0 01 01 A2`` on, ``A0 01 00 A1`` off). The board neither
acknowledges nor reports its state, so a bare LCUS lamp reads back ``UNKNOWN``.

Optional confirmation: a lamp-current sensor on a Numato ADC channel
(``sensor_url``, ``sensor_adc``). The lamp then reads ``ON`` when the counts reach
``sensor_on_counts`` and ``OFF`` when they fall to ``sensor_off_counts`` (hysteresis;
in between the last state holds); :meth:`LcusLamp.sensor` returns counts times
``sensor_scale`` (e.g. amps per count). The driver does not judge a disagreement
between command and sensor: the caller compares :meth:`state` with :meth:`commanded`.

Liveness: each poll re-sends the commanded frame; a write that succeeds is the only
sign of life the board gives (a gone port fails the write). Safe state: off at open,
at close and after every reconnect (a reconnect never re-energises the lamp by itself).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Annotated, Any, ClassVar

from pydantic import Field, model_validator

from drivers.base import SILENT_PERIODS, Lamp, LampState
from drivers.clock import Clock
from drivers.errors import DriverDisconnected, DriverError, DriverProtocolError, DriverTimeout
from drivers.protocols.numato import ADC_MAX, MAX_INDEX, NumatoLink
from drivers.protocols.numato import DEFAULT_BAUDRATE as NUMATO_BAUDRATE
from drivers.protocols.serialport import (
    PortClient,
    PortSettings,
    SerialPort,
    SerialSettings,
    note_failure,
    read_serial_config,
    shared_port,
)
from drivers.registry import DriverContext, driver_settings
from drivers.settings import Expect, PositiveFloat, refuse

log = logging.getLogger(__name__)

START = 0xA0
MAX_CHANNEL = 8
DEFAULT_BAUDRATE = 9600


Counts = Annotated[int, Expect(f"ADC counts 0..{ADC_MAX}", lambda v: 0 <= v <= ADC_MAX)]
_SENSOR_KEYS = ("sensor_on_counts", "sensor_off_counts", "sensor_scale")


class LcusLampSettings(SerialSettings):
    """``[drivers.lamp]`` of ``kind = "lcus"``; the sensor keys go with ``sensor_url``."""

    channel: Annotated[int, Expect(f"an integer 1..{MAX_CHANNEL}", lambda v: 1 <= v <= MAX_CHANNEL)] = Field(
        default=1, description="the board's relay channel"
    )
    sensor_url: Annotated[str, Expect("a non-empty serial URL", lambda v: bool(v.strip()))] | None = Field(
        default=None, description="the lamp-current sensor's Numato port"
    )
    sensor_adc: Annotated[int, Expect(f"an integer 0..{MAX_INDEX}", lambda v: 0 <= v <= MAX_INDEX)] | None = Field(
        default=None, description="the sensor's ADC channel"
    )
    sensor_on_counts: Counts | None = Field(default=None, description="counts at and above which the lamp is on")
    sensor_off_counts: Annotated[int, Expect("ADC counts 0..sensor_on_counts", lambda v: v >= 0)] | None = Field(
        default=None, description="counts at and below which it is off (default: sensor_on_counts)"
    )
    sensor_scale: PositiveFloat = Field(default=1.0, description="sensor() = counts x this")

    @model_validator(mode="after")
    def _sensor(self) -> LcusLampSettings:
        if (self.sensor_url is None) != (self.sensor_adc is None):
            raise refuse("sensor_adc" if self.sensor_url is not None else "sensor_url",
                         "missing (sensor_url and sensor_adc go together)")
        if self.sensor_url is None:
            for key in _SENSOR_KEYS:
                if key in self.model_fields_set:
                    raise refuse(key, "unknown setting without sensor_url", getattr(self, key))
            return self
        if self.sensor_on_counts is None:
            raise refuse("sensor_on_counts", "missing")
        if self.sensor_off_counts is not None and self.sensor_off_counts > self.sensor_on_counts:
            raise refuse("sensor_off_counts", "must be ADC counts 0..sensor_on_counts", self.sensor_off_counts)
        return self


# ----------------------------------------------------------------------------------
# codec (pure)
def checksum(data: bytes) -> int:
    return sum(data) & 0xFF


def encode_frame(channel: int, on: bool) -> bytes:
    """The 4-byte frame switching relay ``channel`` (1..8)."""
    if isinstance(channel, bool) or not isinstance(channel, int) or not 1 <= channel <= MAX_CHANNEL:
        raise ValueError(f"LCUS channel must be an integer 1..{MAX_CHANNEL}, got {channel!r}")
    head = bytes((START, channel, 1 if on else 0))
    return head + bytes((checksum(head),))


def decode_frame(frame: bytes) -> tuple[int, bool]:
    """``(channel, on)`` of a frame; anything malformed is a :class:`DriverProtocolError`."""
    if len(frame) != 4:
        raise DriverProtocolError(f"lcus: frame {frame!r} has {len(frame)} bytes (expected 4)")
    if frame[0] != START:
        raise DriverProtocolError(f"lcus: frame {frame!r} does not start with 0xA0")
    if not 1 <= frame[1] <= MAX_CHANNEL:
        raise DriverProtocolError(f"lcus: frame {frame!r} addresses channel {frame[1]} (expected 1..{MAX_CHANNEL})")
    if frame[2] not in (0, 1):
        raise DriverProtocolError(f"lcus: frame {frame!r} has state byte {frame[2]:#04x} (expected 0 or 1)")
    if frame[3] != checksum(frame[:3]):
        raise DriverProtocolError(
            f"lcus: frame {frame!r} has checksum {frame[3]:#04x} (expected {checksum(frame[:3]):#04x})"
        )
    return frame[1], bool(frame[2])


# ----------------------------------------------------------------------------------
class LcusLamp(Lamp):
    """The lamp on an LCUS relay, optionally confirmed by a Numato ADC current sensor.

    Settings: ``url``, ``channel`` (1..8, default 1), the serial settings of
    :func:`drivers.protocols.serialport.read_serial_config` (``baudrate`` default 9600), and
    optionally ``sensor_url``, ``sensor_adc`` (0..31), ``sensor_on_counts``,
    ``sensor_off_counts`` (default: ``sensor_on_counts``), ``sensor_scale`` (default 1).
    """

    kind: ClassVar[str] = "lcus"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        port: SerialPort,
        channel: int = 1,
        period_s: float = 0.1,
        sensor_port: SerialPort | None = None,
        sensor_adc: int | None = None,
        sensor_on_counts: int = 0,
        sensor_off_counts: int | None = None,
        sensor_scale: float = 1.0,
        timeout_s: float = 0.05,
        lamp_hours: float = 0.0,
    ) -> None:
        super().__init__(name, clock, period_s=period_s, lamp_hours=lamp_hours)
        encode_frame(channel, False)
        self.channel = channel
        self._client = PortClient(port, self._init_device, priority=0)
        if (sensor_port is None) != (sensor_adc is None):
            raise ValueError("a lamp sensor needs both sensor_port and sensor_adc")
        off_counts = sensor_on_counts if sensor_off_counts is None else sensor_off_counts
        if sensor_port is not None and not 0 <= off_counts <= sensor_on_counts <= ADC_MAX:
            raise ValueError(
                f"need 0 <= sensor_off_counts <= sensor_on_counts <= {ADC_MAX}, got {off_counts}, {sensor_on_counts}"
            )
        self.sensor_adc = sensor_adc
        self.sensor_on_counts = sensor_on_counts
        self.sensor_off_counts = off_counts
        self.sensor_scale = float(sensor_scale)
        self._sensor_client = PortClient(sensor_port, None, priority=20) if sensor_port is not None else None
        self._sensor_link = NumatoLink(self._sensor_client, timeout_s) if self._sensor_client is not None else None
        self._counts: int | None = None
        self._sensed: bool | None = None
        self._sensed_s: float | None = None
        #: What the board was last told (the frame re-sent at each poll).
        self._frame_on = False

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> LcusLamp:
        s = driver_settings(LcusLampSettings, role, settings, context)
        cfg = read_serial_config(s, baudrate=DEFAULT_BAUDRATE)
        port = shared_port(
            context.shared, cfg.url, context.clock, cfg.port, config_file=context.config_file,
            field=f"drivers.{role}.url"
        )
        sensor_port = None
        if s.sensor_url is not None:
            sensor_settings = PortSettings(
                NUMATO_BAUDRATE, cfg.port.write_timeout_s, cfg.port.reconnect_min_s, cfg.port.reconnect_max_s
            )
            sensor_port = shared_port(
                context.shared, s.sensor_url, context.clock, sensor_settings, config_file=context.config_file,
                field=f"drivers.{role}.sensor_url"
            )
        on_counts = s.sensor_on_counts if s.sensor_on_counts is not None else 0
        off_counts = s.sensor_off_counts if s.sensor_off_counts is not None else s.sensor_on_counts
        channel, sensor_adc, scale = s.channel, s.sensor_adc, s.sensor_scale
        return cls(
            role,
            context.clock,
            port=port,
            channel=channel,
            period_s=cfg.period_s,
            sensor_port=sensor_port,
            sensor_adc=sensor_adc,
            sensor_on_counts=on_counts,
            sensor_off_counts=off_counts,
            sensor_scale=scale,
            timeout_s=cfg.timeout_s,
        )

    @property
    def port(self) -> SerialPort:
        return self._client.port

    @property
    def has_sensor(self) -> bool:
        return self._sensor_link is not None

    # -- device -------------------------------------------------------------------
    def _init_device(self) -> None:
        if self._commanded is LampState.ON:
            log.warning("%s: reconnected with the lamp commanded on: switched off, ask again", self.name)
            self._forget_on()
        self._send(False)

    def _send(self, on: bool | None) -> None:
        """Send a frame (``None``: re-send the current one). The state is chosen inside
        the session, after any re-initialisation it triggered."""
        with self._client.session() as port:
            state = self._frame_on if on is None else on
            port.write(encode_frame(self.channel, state))
        self._frame_on = state
        self._seen()

    def _sense(self) -> None:
        if self._sensor_link is None or self.sensor_adc is None:
            return
        try:
            counts = self._sensor_link.adc_read(self.sensor_adc)
        except (DriverDisconnected, DriverProtocolError):
            self._counts = self._sensed = None
            raise
        self._counts = counts
        if counts >= self.sensor_on_counts:
            self._sensed = True
        elif counts <= self.sensor_off_counts:
            self._sensed = False
        self._sensed_s = self.clock.now()
        self._seen()

    def _command(self, on: bool) -> None:
        try:
            self._send(on)
            self._sense()
        except DriverError as err:
            note_failure(self, err)
            raise

    # -- hooks --------------------------------------------------------------------
    def _open(self) -> None:
        self._client.open()
        if self._sensor_client is not None:
            try:
                self._sensor_client.open()
                self._sense()
            except DriverError:
                self._sensor_client.close()
                self._send_quietly_off()
                self._client.close()
                raise

    def _send_quietly_off(self) -> None:
        try:
            if self._client.port.connected:
                self._send(False)
        except DriverError as err:
            log.warning("%s: could not switch the relay off while closing: %s", self.name, err)

    def _close(self) -> None:
        self._send_quietly_off()
        self._client.close()
        if self._sensor_client is not None:
            self._sensor_client.close()
        self._counts = self._sensed = None

    def _poll(self) -> None:
        self._send(None)
        try:
            self._sense()
        except DriverTimeout as err:
            log.debug("%s: %s", self.name, err)

    def _on(self) -> None:
        self._command(True)

    def _off(self) -> None:
        self._command(False)

    def _read_back(self) -> LampState:
        if self._sensed is None or self._sensed_s is None:
            return LampState.UNKNOWN
        if self.clock.now() - self._sensed_s > SILENT_PERIODS * self.period_s:
            return LampState.UNKNOWN
        return LampState.ON if self._sensed else LampState.OFF

    def sensor(self) -> float | None:
        if self._counts is None:
            return None
        return self._counts * self.sensor_scale

