"""Serial transport shared by the serial drivers (Numato, LCUS, RoboteQ).

A :class:`SerialPort` is one device reached by a pyserial URL (``/dev/ttyACM0``,
``/dev/serial/by-id/...``, ``socket://host:port``, ``spy://...``; anything
:func:`serial.serial_for_url` opens). It gives line and byte I/O with timeouts, turns
every transport error into :class:`~drivers.errors.DriverDisconnected` raised ``from``
the pyserial / OS error, and reconnects with exponential backoff timed on the injected
clock.

Several drivers may talk to one device (a Numato module carries the lamp relay and the
safety inputs; a RoboteQ controller is both drive and battery). Each driver holds a
:class:`PortClient` on a port shared through :func:`shared_port`; a client registers an
``init`` callback that brings its part of the device to a known state. ``init`` runs when
the client opens and again before the next exchange after every reconnect, clients in
ascending ``priority`` (the RoboteQ drive, which must send zero speed first, has the
lowest). I/O timeouts are real time (the device answers in real time); the reconnect
backoff and everything the drivers do with health uses the injected clock.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Annotated, Any

import serial
from pydantic import Field, model_validator

from drivers.clock import Clock
from drivers.errors import DriverConfigError, DriverDisconnected, DriverError, DriverTimeout
from drivers.settings import Expect, PositiveInt, Settings, positive, refuse

try:  # termios exists on POSIX only; pyserial raises termios.error from tcflush
    import termios

    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # pragma: no cover - Windows
    _TERMIOS_ERRORS = ()

log = logging.getLogger(__name__)

#: Errors pyserial and the OS raise when a port is closed, unplugged or broken.
TRANSPORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError) + _TERMIOS_ERRORS

#: Key of the shared-port table in ``DriverContext.shared``.
SHARED_KEY = "serial_ports"

#: Granularity of the pyserial read timeout; reads loop on it until their deadline.
_READ_SLICE_S = 0.01
#: Upper bound on one reply line, so a babbling device cannot grow a buffer forever.
MAX_LINE_BYTES = 512


@dataclass(frozen=True)
class PortSettings:
    """Everything that must agree between drivers sharing one port."""

    baudrate: int = 9600
    write_timeout_s: float = 0.2
    reconnect_min_s: float = 0.2
    reconnect_max_s: float = 5.0

    def __post_init__(self) -> None:
        if self.baudrate <= 0:
            raise ValueError(f"baudrate must be positive, got {self.baudrate!r}")
        if not self.write_timeout_s > 0:
            raise ValueError(f"write_timeout_s must be positive, got {self.write_timeout_s!r}")
        if not 0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise ValueError(
                f"need 0 < reconnect_min_s <= reconnect_max_s, got {self.reconnect_min_s!r}, {self.reconnect_max_s!r}"
            )


class SerialPort:
    """One serial device, opened by URL, shared by reference-counted clients.

    All methods take :attr:`lock` (re-entrant); a driver holds it across one
    command-and-reply exchange with :meth:`PortClient.session`.
    """

    def __init__(
        self,
        url: str,
        clock: Clock,
        settings: PortSettings | None = None,
        *,
        opener: Callable[..., Any] = serial.serial_for_url,
    ) -> None:
        self.url = url
        self.clock = clock
        self.settings = settings or PortSettings()
        self._opener = opener
        self.lock = threading.RLock()
        self._serial: Any = None
        self._rx = bytearray()
        self._users = 0
        self._clients: list[PortClient] = []
        #: Incremented at every successful (re)connect; clients re-init when it moves.
        self.generation = 0
        self._lost_reason: str | None = None
        self._next_attempt_s = 0.0
        self._backoff_s = self.settings.reconnect_min_s
        self._in_init = False
        self.reconnects = 0
        #: Bytes written on the current connection.
        self.bytes_written = 0

    # -- lifecycle --------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._serial is not None

    @property
    def users(self) -> int:
        return self._users

    def acquire(self, client: PortClient) -> None:
        """Register a client; the first one connects (raises DriverDisconnected)."""
        with self.lock:
            if self._users == 0:
                self._connect()
                self._backoff_s = self.settings.reconnect_min_s
            self._users += 1
            self._clients.append(client)

    def release(self, client: PortClient) -> None:
        """Unregister a client; the last one closes the port."""
        with self.lock:
            if client in self._clients:
                self._clients.remove(client)
                self._users -= 1
            if self._users == 0:
                self._drop()
                self._lost_reason = None

    def _connect(self) -> None:
        s = self.settings
        try:
            # exclusive: pyserial takes an flock on a local port, so a second process (a
            # second run on this robot, a terminal program) cannot open it as well; the
            # option is ignored for socket:// and other URL handlers
            port = self._opener(
                self.url,
                baudrate=s.baudrate,
                timeout=_READ_SLICE_S,
                write_timeout=s.write_timeout_s,
                exclusive=True,
            )
        except ValueError as err:  # malformed URL or parameters
            raise DriverDisconnected(f"{self.url}: cannot open: {open_error_text(err, self.url)}") from err
        except TRANSPORT_ERRORS as err:
            raise DriverDisconnected(f"{self.url}: cannot open: {open_error_text(err, self.url)}") from err
        self._serial = port
        self._rx.clear()
        self.bytes_written = 0
        self.generation += 1
        self._lost_reason = None
        log.info("%s: connected (generation %d)", self.url, self.generation)

    def _drop(self) -> None:
        port, self._serial = self._serial, None
        self._rx.clear()
        if port is not None:
            try:
                port.close()
            except TRANSPORT_ERRORS:
                log.debug("%s: error closing a lost port", self.url, exc_info=True)

    def lose(self, err: BaseException, what: str) -> DriverDisconnected:
        """Record that the device went away; the caller raises the result ``from err``."""
        with self.lock:
            first = self._serial is not None
            self._drop()
            self._lost_reason = f"{what}: {' '.join(str(err).split())}"
            if first:
                self._backoff_s = self.settings.reconnect_min_s
                self._next_attempt_s = self.clock.now() + self._backoff_s
                log.warning("%s: lost (%s); reconnecting in %.2f s", self.url, self._lost_reason, self._backoff_s)
            text = " ".join(str(err).split())
            return DriverDisconnected(f"{self.url}: {text if text.startswith(what) else f'{what}: {text}'}")

    def ensure_connected(self) -> None:
        """Reconnect a lost port once its backoff has elapsed on the clock; raise
        :class:`DriverDisconnected` while it is still gone."""
        with self.lock:
            if self._serial is not None:
                return
            if self._users == 0:
                raise DriverDisconnected(f"{self.url}: port is not open")
            now = self.clock.now()
            if now < self._next_attempt_s:
                raise DriverDisconnected(
                    f"{self.url}: disconnected ({self._lost_reason}); next reconnect attempt in "
                    f"{self._next_attempt_s - now:.2f} s"
                )
            try:
                self._connect()
            except DriverDisconnected as err:
                self._backoff_s = min(2.0 * self._backoff_s, self.settings.reconnect_max_s)
                self._next_attempt_s = now + self._backoff_s
                self._lost_reason = str(err)
                raise DriverDisconnected(f"{err}; next attempt in {self._backoff_s:.2f} s") from err.__cause__
            self.reconnects += 1
            self._backoff_s = self.settings.reconnect_min_s

    def run_inits(self) -> None:
        """Run the ``init`` of every client not initialised on this connection, in
        priority order. Re-entrant calls (from inside an ``init``) do nothing."""
        if self._in_init:
            return
        self._in_init = True
        try:
            for client in sorted(self._clients, key=lambda c: c.priority):
                if client.generation != self.generation:
                    client.run_init()
        finally:
            self._in_init = False

    # -- I/O ----------------------------------------------------------------------
    def _port(self) -> Any:
        if self._serial is None:
            self.ensure_connected()
        return self._serial

    def write(self, data: bytes) -> None:
        with self.lock:
            port = self._port()
            try:
                port.write(data)
                self.bytes_written += len(data)
            except serial.SerialTimeoutException as err:
                raise DriverTimeout(f"{self.url}: write of {bytes(data)!r} timed out") from err
            except TRANSPORT_ERRORS as err:
                raise self.lose(err, "write failed") from err

    def discard_input(self) -> None:
        """Drop whatever the device sent that nobody read (late replies, prompts)."""
        with self.lock:
            port = self._port()
            self._rx.clear()
            try:
                port.reset_input_buffer()
            except TRANSPORT_ERRORS as err:
                raise self.lose(err, "flush failed") from err

    def _fill(self, deadline: float) -> bool:
        """Read what is available (waiting at most one slice); False at the deadline."""
        port = self._port()
        if time.monotonic() >= deadline:
            return False
        try:
            waiting = port.in_waiting
            chunk = port.read(max(1, min(waiting, 4096)))
        except TRANSPORT_ERRORS as err:
            raise self.lose(err, "read failed") from err
        self._rx.extend(chunk)
        return True

    def read_line(self, timeout_s: float, *, terminators: bytes = b"\r\n", skip_empty: bool = True) -> bytes:
        """One line without its terminator. Any byte in ``terminators`` ends a line;
        empty lines (``\\n\\r`` pairs) are skipped when ``skip_empty``. Raises
        :class:`DriverTimeout` (naming the partial bytes) when no line arrives in time."""
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while True:
                cut = next((i for i, b in enumerate(self._rx) if b in terminators), -1)
                while cut >= 0:
                    line = bytes(self._rx[:cut])
                    del self._rx[: cut + 1]
                    if line or not skip_empty:
                        return line
                    cut = next((i for i, b in enumerate(self._rx) if b in terminators), -1)
                if len(self._rx) > MAX_LINE_BYTES:
                    junk = bytes(self._rx[:40])
                    self._rx.clear()
                    raise DriverTimeout(f"{self.url}: no line end within {MAX_LINE_BYTES} bytes (starts {junk!r})")
                if not self._fill(deadline):
                    partial = bytes(self._rx)
                    raise DriverTimeout(
                        f"{self.url}: no reply line within {timeout_s * 1000:.0f} ms"
                        + (f" (got {partial!r})" if partial else "")
                    )

    def read_exact(self, size: int, timeout_s: float) -> bytes:
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while len(self._rx) < size:
                if not self._fill(deadline):
                    raise DriverTimeout(
                        f"{self.url}: {len(self._rx)} of {size} bytes within {timeout_s * 1000:.0f} ms"
                    )
            data = bytes(self._rx[:size])
            del self._rx[:size]
            return data


class PortClient:
    """One driver's handle on a shared :class:`SerialPort`.

    ``init`` brings the driver's part of the device to a known state; it runs at
    :meth:`open` and again after every reconnect, before the next exchange.
    """

    def __init__(self, port: SerialPort, init: Callable[[], None] | None = None, *, priority: int = 10) -> None:
        self.port = port
        self._init = init
        self.priority = priority
        self.generation = 0
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> None:
        """Acquire the port and run ``init``; on failure the port is released again."""
        if self._open:
            return
        self.port.acquire(self)
        self._open = True
        try:
            with self.session():
                pass
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        self.port.release(self)
        self.generation = 0

    def run_init(self) -> None:
        if self._init is not None:
            self._init()
        self.generation = self.port.generation

    @contextmanager
    def session(self) -> Iterator[SerialPort]:
        """Hold the port for one exchange: reconnect if due, re-initialise every
        client that has not been on this connection, then yield the port."""
        if not self._open:
            raise DriverError(f"{self.port.url}: port client is not open")
        with self.port.lock:
            self.port.ensure_connected()
            self.port.run_inits()
            yield self.port


def shared_port(
    shared: dict[str, Any], url: str, clock: Clock, settings: PortSettings, *, config_file: str | None, field: str
) -> SerialPort:
    """The :class:`SerialPort` for ``url`` in a driver context's ``shared`` table,
    created on first use. Two drivers on one URL must agree on its settings."""
    table: dict[str, SerialPort] = shared.setdefault(SHARED_KEY, {})
    port = table.get(url)
    if port is None:
        port = SerialPort(url, clock, settings)
        table[url] = port
    elif port.settings != settings:
        raise DriverConfigError(
            f"another driver opens this port with different settings ({port.settings} vs {settings})",
            file=config_file,
            field=field,
            value=url,
        )
    return port


def open_error_text(err: BaseException, url: str) -> str:
    """Why opening ``url`` failed, without the path again: pyserial wraps the OS error
    as ``[Errno 2] could not open port URL: [Errno 2] No such file or directory: 'URL'``;
    the caller's message already starts with the URL."""
    if "exclusively lock" in str(err):
        return ("in use by another process (the port is opened exclusively: another uvc run or"
                " `uvc drivers check` on this robot, or a terminal program, has it open)")
    cause: BaseException | None = err
    seen = 0
    while cause is not None and seen < 8:  # the innermost OS error names the reason
        if isinstance(cause, OSError) and not isinstance(cause, serial.SerialException) and cause.strerror:
            return cause.strerror
        cause = cause.__cause__ or cause.__context__
        seen += 1
    text = " ".join(str(err).split())
    for noise in (f"could not open port {url}: ", f": '{url}'", f"{url}: "):
        text = text.replace(noise, "")
    return text


# -- helpers for the drivers' from_config and command paths -------------------------
@dataclass(frozen=True)
class SerialConfig:
    """Settings every serial driver reads (see :func:`read_serial_config`)."""

    url: str
    port: PortSettings
    timeout_s: float
    period_s: float


Seconds = Annotated[float, Expect("a positive number of seconds", positive)]


class SerialSettings(Settings):
    """The settings every serial driver reads (its model derives from this one); an
    unset ``baudrate``, ``timeout_s`` or ``period_s`` takes the driver's default."""

    url: Annotated[str, Expect("a non-empty serial URL or device path", lambda v: bool(v.strip()))] = Field(
        description="the port: a device path (/dev/serial/by-id/...) or a pyserial URL"
    )
    baudrate: PositiveInt | None = Field(default=None, description="line speed (default: the driver's)")
    timeout_s: Seconds | None = Field(default=None, description="reply timeout (default: the driver's)")
    period_s: Seconds | None = Field(default=None, description="poll period (default: the driver's)")
    write_timeout_s: Seconds = Field(default=0.2, description="write timeout")
    reconnect_min_s: Seconds = Field(default=0.2, description="first wait before reopening a lost port")
    reconnect_max_s: Annotated[float, Expect("seconds, at least reconnect_min_s", positive)] = Field(
        default=5.0, description="longest wait between reopening attempts"
    )

    @model_validator(mode="after")
    def _reconnect_order(self) -> SerialSettings:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise refuse("reconnect_max_s", "must be seconds, at least reconnect_min_s", self.reconnect_max_s)
        return self


def read_serial_config(
    settings: SerialSettings, *, baudrate: int, timeout_s: float = 0.05, period_s: float = 0.1
) -> SerialConfig:
    """The port settings of a driver's validated :class:`SerialSettings`, with the
    driver's defaults for ``baudrate``, ``timeout_s`` (reply timeout) and ``period_s``
    (poll period)."""
    baud = settings.baudrate if settings.baudrate is not None else baudrate
    reply_s = settings.timeout_s if settings.timeout_s is not None else timeout_s
    poll_s = settings.period_s if settings.period_s is not None else period_s
    port = PortSettings(baud, settings.write_timeout_s, settings.reconnect_min_s, settings.reconnect_max_s)
    return SerialConfig(settings.url, port, reply_s, poll_s)


def note_failure(driver: Any, err: DriverError) -> None:
    """Record a failed command on a driver's health (disconnect or fault)."""
    if isinstance(err, DriverDisconnected):
        driver._set_disconnected(str(err))
    else:
        driver._set_fault(str(err))
