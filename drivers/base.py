"""Driver interfaces.

Every driver is a :class:`Driver`: configured in ``__init__`` (no I/O, so a mission
tree can be built and rendered with no hardware), connected by :meth:`Driver.open`,
refreshed by :meth:`Driver.poll` once per control period, released by the idempotent
:meth:`Driver.close`. Public methods are template methods (python-can's ``BusABC``
style): they validate, log, keep health and translate transport errors; each backend
implements the small ``_hooks``.

Health: a driver is ``FAULT`` when its device has been silent for more than
``SILENT_PERIODS`` of its ``period_s``, when its last operation failed, or when the
device reports a fault; ``DISCONNECTED`` when its port or bus is gone.

All time comes from the injected :class:`drivers.clock.Clock`.

Thread safety: template methods hold the driver's I/O lock, so the control loop and
the lamp watchdog thread can share a driver; the safety commands (``Lamp.off``,
``DriveBase.stop``, ``close``) wait at most ``SAFETY_LOCK_WAIT_S`` for it.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Self

from drivers.clock import Clock
from drivers.errors import DriverDisconnected, DriverError, DriverTimeout

log = logging.getLogger(__name__)

#: A driver silent for more than this many of its periods is faulted.
SILENT_PERIODS = 3

#: Safety commands (lamp off, motors stop) wait at most this long for a driver's I/O
#: lock held by another thread (e.g. a hung read) before they go ahead regardless.
SAFETY_LOCK_WAIT_S = 0.02


class Health(enum.Enum):
    OK = "ok"
    FAULT = "fault"
    DISCONNECTED = "disconnected"
    CLOSED = "closed"


@dataclass(frozen=True)
class HealthReport:
    name: str
    kind: str
    state: Health
    reason: str = ""
    last_seen_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.state is Health.OK


class Driver(ABC):
    """Base of every driver: lifecycle, health, clock.

    Subclasses implement :meth:`_open`, :meth:`_close` and :meth:`_poll`; ``_poll``
    talks to the device and calls :meth:`_seen` when the device answered.
    """

    #: Registry name of the backend (``"numato"``, ``"sim"``, ...).
    kind: ClassVar[str] = "?"

    def __init__(self, name: str, clock: Clock, *, period_s: float = 0.1) -> None:
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period_s must be positive, got {period_s!r}")
        self.name = name
        self.clock = clock
        self.period_s = float(period_s)
        self._opened = False
        self._closed = False
        self._last_seen_s: float | None = None
        self._opened_at_s: float | None = None
        self._fault: str | None = None
        self._disconnected: str | None = None
        #: Serialises device I/O between the control loop and the safety watchdog.
        self._io_lock = threading.RLock()

    @contextmanager
    def _io(self, *, safety: bool = False) -> Iterator[None]:
        """Hold the I/O lock; a safety command does not wait behind a hung operation."""
        if safety:
            got = self._io_lock.acquire(timeout=SAFETY_LOCK_WAIT_S)
            if not got:
                log.warning("%s: I/O busy; sending the safety command regardless", self.name)
            try:
                yield
            finally:
                if got:
                    self._io_lock.release()
        else:
            with self._io_lock:
                yield

    # -- lifecycle --------------------------------------------------------------
    def open(self) -> None:
        """Connect to the device and initialise it. Idempotent while open."""
        if self._opened and not self._closed:
            return
        self._closed = False
        try:
            with self._io():
                self._open()
        except DriverError:
            raise
        except OSError as err:
            raise DriverDisconnected(f"{self.name}: cannot open: {err}") from err
        self._opened = True
        self._opened_at_s = self.clock.now()
        self._fault = None
        self._disconnected = None
        log.info("%s (%s) open", self.name, self.kind)

    def close(self) -> None:
        """Release the device. Idempotent; never raises for an already-gone device."""
        if self._closed or not self._opened:
            self._closed = True
            return
        self._closed = True
        try:
            with self._io(safety=True):
                self._close()
        except Exception:  # closing a gone device must not mask the original problem
            log.warning("%s: error while closing", self.name, exc_info=True)
        log.info("%s (%s) closed", self.name, self.kind)

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._opened and not self._closed

    # -- polling and health -----------------------------------------------------
    def poll(self) -> None:
        """Read the device once and refresh cached state; records faults, never raises
        for transport errors (they show in :meth:`health`)."""
        if not self.is_open:
            return
        try:
            with self._io():
                self._poll()
        except DriverDisconnected as err:
            if self._disconnected != str(err):
                log.warning("%s: %s", self.name, err)
            self._disconnected = str(err)
        except DriverTimeout as err:
            # No answer this period: silence is judged by health() over SILENT_PERIODS.
            log.debug("%s: %s", self.name, err)
        except DriverError as err:
            if self._fault != str(err):
                log.warning("%s: %s", self.name, err)
            self._fault = str(err)

    def health(self) -> HealthReport:
        now = self.clock.now()
        if not self.is_open:
            return self._report(Health.CLOSED, "not open")
        if self._disconnected is not None:
            return self._report(Health.DISCONNECTED, self._disconnected)
        if self._fault is not None:
            return self._report(Health.FAULT, self._fault)
        device_fault = self._device_fault()
        if device_fault:
            return self._report(Health.FAULT, device_fault)
        ref = self._last_seen_s if self._last_seen_s is not None else self._opened_at_s
        if ref is not None and now - ref > SILENT_PERIODS * self.period_s:
            return self._report(Health.FAULT, f"silent for {now - ref:.3f} s (period {self.period_s:g} s)")
        if self._last_seen_s is None:
            return self._report(Health.FAULT, "no answer yet") if ref is None else self._report(Health.OK, "starting")
        return self._report(Health.OK)

    def _report(self, state: Health, reason: str = "") -> HealthReport:
        return HealthReport(self.name, self.kind, state, reason, self._last_seen_s)

    def _seen(self) -> None:
        """Backends call this whenever the device answered correctly."""
        self._last_seen_s = self.clock.now()
        self._fault = None
        self._disconnected = None

    def _set_fault(self, reason: str | None) -> None:
        self._fault = reason

    def _set_disconnected(self, reason: str | None) -> None:
        self._disconnected = reason

    def _device_fault(self) -> str | None:
        """A fault the device itself reports (override where the device has one)."""
        return None

    # -- hooks ------------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def _poll(self) -> None: ...


# ----------------------------------------------------------------------------------
class LampState(enum.Enum):
    ON = "on"
    OFF = "off"
    UNKNOWN = "unknown"


class Lamp(Driver):
    """A germicidal lamp switch.

    :meth:`state` is the lamp's state as read back from the device (relay read-back,
    or a current / UV sensor), ``UNKNOWN`` when the hardware cannot tell or after a
    disconnect. :meth:`commanded` is what was last asked for. Lamp hours accumulate
    on the clock while the lamp is commanded on and are persisted by the caller via
    :attr:`lamp_hours`.
    """

    def __init__(self, name: str, clock: Clock, *, period_s: float = 0.1, lamp_hours: float = 0.0) -> None:
        super().__init__(name, clock, period_s=period_s)
        self._commanded = LampState.OFF
        self._on_since_s: float | None = None
        self._lamp_hours = float(lamp_hours)

    def on(self) -> None:
        """Switch the lamp on. Raises :class:`DriverError` if the command failed."""
        if not self.is_open:
            raise DriverError(f"{self.name}: lamp on requested while the driver is not open")
        with self._io():
            self._on()
        if self._commanded is not LampState.ON:
            self._on_since_s = self.clock.now()
        self._commanded = LampState.ON
        log.info("%s: lamp ON commanded", self.name)

    def off(self) -> None:
        """Switch the lamp off. Always records the intent; raises if the device could not
        be told (the caller escalates)."""
        self._accumulate()
        was = self._commanded
        self._commanded = LampState.OFF
        self._on_since_s = None
        if not self.is_open:
            return
        with self._io(safety=True):
            self._off()
        # the safe state repeats OFF every tick of a hazard hold: log the change only
        log.log(logging.INFO if was is not LampState.OFF else logging.DEBUG, "%s: lamp OFF commanded", self.name)

    def commanded(self) -> LampState:
        return self._commanded

    def state(self) -> LampState:
        """The lamp as the hardware reports it (cached by the last poll)."""
        if not self.is_open or self._disconnected is not None:
            return LampState.UNKNOWN
        return self._read_back()

    def sensor(self) -> float | None:
        """Lamp current (A) or UV irradiance, when a sensor is fitted; else None."""
        return None

    @property
    def lamp_hours(self) -> float:
        extra = 0.0
        if self._on_since_s is not None:
            extra = (self.clock.now() - self._on_since_s) / 3600.0
        return self._lamp_hours + extra

    def restore_hours(self, hours: float) -> None:
        """Continue the lamp-hours counter from a persisted value (before the lamp is used)."""
        if not (math.isfinite(hours) and hours >= 0):
            raise ValueError(f"lamp hours must be a finite number >= 0, got {hours!r}")
        self._lamp_hours = float(hours)

    def _forget_on(self) -> None:
        """The device lost its state (reconnect, power loss): the lamp is no longer
        commanded on. Lamp hours up to now are kept."""
        self._accumulate()
        self._commanded = LampState.OFF
        self._on_since_s = None

    def _accumulate(self) -> None:
        if self._on_since_s is not None:
            self._lamp_hours += (self.clock.now() - self._on_since_s) / 3600.0
            self._on_since_s = self.clock.now()

    @abstractmethod
    def _on(self) -> None: ...

    @abstractmethod
    def _off(self) -> None: ...

    @abstractmethod
    def _read_back(self) -> LampState: ...


# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SafetyReading:
    """The safety inputs as last read; ``None`` = never read. Times are clock seconds."""

    door_closed: bool | None = None
    door_read_s: float | None = None
    motion: bool | None = None
    motion_read_s: float | None = None
    estop_pressed: bool | None = None
    estop_read_s: float | None = None

    def all_read(self) -> bool:
        return None not in (self.door_closed, self.motion, self.estop_pressed)


class SafetyInputs(Driver):
    """Door interlock, motion sensor and e-stop inputs."""

    def read(self) -> SafetyReading:
        """The latest values (from the last :meth:`poll`)."""
        return self._reading()

    @abstractmethod
    def _reading(self) -> SafetyReading: ...


# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Odometry:
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    v_mps: float = 0.0
    w_radps: float = 0.0
    t_s: float = 0.0


class DriveBase(Driver):
    """A differential-drive base.

    ``wheel_base_m`` is the distance between the wheels; body velocity commands are
    turned into wheel speeds with it. Odometry is integrated from encoders (or, for
    the sim, from the simulated wheels).
    """

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        period_s: float = 0.05,
        wheel_base_m: float = 0.5,
        max_wheel_speed_mps: float = 0.5,
    ) -> None:
        super().__init__(name, clock, period_s=period_s)
        if not wheel_base_m > 0:
            raise ValueError(f"wheel_base_m must be positive, got {wheel_base_m!r}")
        if not max_wheel_speed_mps > 0:
            raise ValueError(f"max_wheel_speed_mps must be positive, got {max_wheel_speed_mps!r}")
        self.wheel_base_m = float(wheel_base_m)
        self.max_wheel_speed_mps = float(max_wheel_speed_mps)
        self._cmd_left_mps = 0.0
        self._cmd_right_mps = 0.0

    def set_wheel_velocity(self, left_mps: float, right_mps: float) -> None:
        if not (math.isfinite(left_mps) and math.isfinite(right_mps)):
            raise ValueError(f"wheel speeds must be finite, got {left_mps!r}, {right_mps!r}")
        if not self.is_open:
            raise DriverError(f"{self.name}: motion requested while the driver is not open")
        limit = self.max_wheel_speed_mps
        left = max(-limit, min(limit, float(left_mps)))
        right = max(-limit, min(limit, float(right_mps)))
        with self._io():
            self._set_wheels(left, right)
        self._cmd_left_mps, self._cmd_right_mps = left, right

    def set_body_velocity(self, v_mps: float, w_radps: float) -> None:
        """Forward speed and turn rate; wheel speeds are scaled together so the
        curvature is kept when a wheel would exceed its limit."""
        half = 0.5 * self.wheel_base_m
        left, right = v_mps - w_radps * half, v_mps + w_radps * half
        peak = max(abs(left), abs(right))
        if peak > self.max_wheel_speed_mps:
            scale = self.max_wheel_speed_mps / peak
            left, right = left * scale, right * scale
        self.set_wheel_velocity(left, right)

    def stop(self) -> None:
        """Command zero speed. Safe to call at any time, open or not."""
        self._cmd_left_mps = self._cmd_right_mps = 0.0
        if self.is_open:
            with self._io(safety=True):
                self._stop()

    def commanded_wheels(self) -> tuple[float, float]:
        return (self._cmd_left_mps, self._cmd_right_mps)

    def odometry(self) -> Odometry:
        return self._odometry()

    def encoder_counts(self) -> tuple[int, int] | None:
        """Raw encoder counts (left, right) when the device reports them."""
        return None

    def faults(self) -> list[str]:
        """Faults the device reports now (empty when none)."""
        return []

    def _device_fault(self) -> str | None:
        faults = self.faults()
        return "; ".join(faults) if faults else None

    @abstractmethod
    def _set_wheels(self, left_mps: float, right_mps: float) -> None: ...

    @abstractmethod
    def _stop(self) -> None: ...

    @abstractmethod
    def _odometry(self) -> Odometry: ...


# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BatteryReading:
    volts: float | None = None
    fraction: float | None = None
    t_s: float | None = None


class Battery(Driver):
    def read(self) -> BatteryReading:
        return self._reading()

    @abstractmethod
    def _reading(self) -> BatteryReading: ...


class Beacon(Driver):
    """Warning light / buzzer shown while arming and while the lamp is on."""

    def set(self, on: bool) -> None:
        if self.is_open:
            with self._io():
                self._set(bool(on))

    @abstractmethod
    def _set(self, on: bool) -> None: ...


# ----------------------------------------------------------------------------------
class NavState(enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


@dataclass(frozen=True)
class NavStatus:
    state: NavState
    reason: str = ""
    remaining_m: float = 0.0
    pose: Odometry = field(default_factory=Odometry)


class Navigator(ABC):
    """Drives to a goal along a given path. :meth:`update` never blocks; call it
    once per control period. :meth:`cancel` stops the motors."""

    @abstractmethod
    def start(self, path_xy: Any, *, goal_heading_rad: float | None = None) -> None: ...

    @abstractmethod
    def update(self) -> NavStatus: ...

    @abstractmethod
    def cancel(self) -> None: ...
