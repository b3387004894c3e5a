"""The sim drivers: one :class:`~drivers.base.Driver` per role over a
:class:`~drivers.sim.world.SimWorld` (registered as kind ``sim``), and
:func:`sim_drivers` to make all of them.

Devices going away (scenario ``driver_silent`` / ``driver_unplug`` or the methods
:meth:`SimWorld.silence` / :meth:`SimWorld.unplug`), per role:

==========  ====================================  ====================================
role        silent (no answers)                    unplugged (port gone)
==========  ====================================  ====================================
drive       commands ignored, odometry stale,      commands raise DriverDisconnected,
            the controller's watchdog stops the    the wheels stop
            wheels
lamp        commands raise DriverTimeout and are   commands raise DriverDisconnected,
            not applied; the relay holds its       the relay drops out (lamp off),
            state; read-back stale                 read-back ``unknown``
safety      readings (and their times) stale       readings stale, DriverDisconnected
battery     reading stale                          reading stale, DriverDisconnected
beacon      commands ignored                       commands raise DriverDisconnected,
                                                   the beacon goes dark
==========  ====================================  ====================================

A silent driver's health turns ``FAULT`` after ``SILENT_PERIODS`` of its period (the
base class does that); an unplugged one is ``DISCONNECTED`` from its next poll or
command. Pressing the e-stop cuts motor power: wheel commands are dropped and ignored
while it is pressed, and :meth:`SimDrive.faults` reports it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Annotated, Any

from pydantic import Field

from drivers.base import (
    Battery,
    BatteryReading,
    Beacon,
    DriveBase,
    Lamp,
    LampState,
    Odometry,
    SafetyInputs,
    SafetyReading,
)
from drivers.errors import DriverConfigError, DriverDisconnected, DriverTimeout
from drivers.registry import ROLES, DriverContext, driver_settings
from drivers.settings import Expect, PositiveFloat, Settings, non_negative, positive
from drivers.sim.checks import _require_positive
from drivers.sim.faults import LinkState
from drivers.sim.world import SimWorld


def _world_from(context: DriverContext, role: str) -> SimWorld:
    world = context.shared.get("sim_world")
    field = f"drivers.{role}.kind"
    if not isinstance(world, SimWorld):
        raise DriverConfigError(
            "the sim driver runs only in a dry run (uvc run --dry-run, uvc console --dry-run);"
            " to run on the robot, configure its real driver for this role", file=context.config_file, field=field,
            value="sim"
        )
    if world.clock is not context.clock:
        raise DriverConfigError(
            "the SimWorld runs on another clock than the drivers' context", file=context.config_file, field=field,
            value="sim"
        )
    return world


Seconds = Annotated[float, Expect("a positive number of seconds", positive)]


class SimDriveSettings(Settings):
    """``[drivers.drive]`` of ``kind = "sim"``."""

    period_s: Seconds = Field(default=0.05, description="the control period (s)")
    counts_per_m: PositiveFloat = Field(default=10000.0, description="encoder counts per metre of wheel travel")


class SimLampSettings(Settings):
    """``[drivers.lamp]`` of ``kind = "sim"``."""

    period_s: Seconds = Field(default=0.1, description="the poll period (s)")
    lamp_hours: Annotated[float, Expect("a number >= 0", non_negative)] = Field(
        default=0.0, description="the lamp's hours at the start"
    )
    current_a: PositiveFloat | None = Field(default=None, description="a lamp-current sensor reading this when on (A)")


class SimSafetySettings(Settings):
    """``[drivers.safety]`` of ``kind = "sim"``."""

    period_s: Seconds = Field(default=0.1, description="the poll period (s)")


class SimBatterySettings(Settings):
    """``[drivers.battery]`` of ``kind = "sim"``."""

    period_s: Seconds = Field(default=1.0, description="the poll period (s)")


class SimBeaconSettings(Settings):
    """``[drivers.beacon]`` of ``kind = "sim"``."""

    period_s: Seconds = Field(default=0.5, description="the poll period (s)")


class _Link:
    """What the sim drivers share: their role's link state in the world."""

    def __init__(self, world: SimWorld, role: str, name: str) -> None:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")
        self.world = world
        self.role = role
        self.name = name

    def state(self) -> LinkState:
        """Sync the world, then raise DriverDisconnected if unplugged; else the state."""
        self.world.sync()
        state = self.world.link(self.role)
        if state is LinkState.UNPLUGGED:
            raise DriverDisconnected(f"{self.name}: {self.world.link_reason(self.role)}")
        return state

    def opened(self) -> None:
        if self.state() is LinkState.SILENT:
            raise DriverTimeout(f"{self.name}: no answer ({self.world.link_reason(self.role)})")


class SimDrive(DriveBase):
    """The sim robot's wheels. Wheel base and speed limit are the world's robot's."""

    kind = "sim"

    def __init__(
        self, name: str, world: SimWorld, *, period_s: float = 0.05, role: str = "drive", counts_per_m: float = 10000.0
    ) -> None:
        super().__init__(
            name,
            world.clock,
            period_s=period_s,
            wheel_base_m=world.robot.wheel_base_m,
            max_wheel_speed_mps=world.robot.max_wheel_speed_mps,
        )
        _require_positive("counts_per_m", counts_per_m)
        self.world = world
        self._link = _Link(world, role, name)
        self.counts_per_m = float(counts_per_m)
        self._odo = world.odometry()
        self._enc = world.encoder_travel_m()

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> SimDrive:
        s = driver_settings(SimDriveSettings, role, settings, context)
        return cls(role, _world_from(context, role), period_s=s.period_s, role=role, counts_per_m=s.counts_per_m)

    def _read(self) -> None:
        self._odo = self.world.odometry()
        self._enc = self.world.encoder_travel_m()
        self._seen()

    def _open(self) -> None:
        self._link.opened()
        self.world.command_wheels(0.0, 0.0)  # zero speed first, as after any connect
        self._read()

    def _close(self) -> None:
        if self.world.link(self._link.role) is LinkState.OK:
            self.world.command_wheels(0.0, 0.0)

    def _poll(self) -> None:
        if self._link.state() is LinkState.OK:
            self._read()

    def _set_wheels(self, left_mps: float, right_mps: float) -> None:
        try:
            state = self._link.state()
        except DriverDisconnected as err:
            self._set_disconnected(str(err))
            raise
        if state is LinkState.OK:
            self.world.command_wheels(left_mps, right_mps)

    def _stop(self) -> None:
        if self.world.link(self._link.role) is LinkState.OK:
            self.world.command_wheels(0.0, 0.0)

    def _odometry(self) -> Odometry:
        return self._odo

    def encoder_counts(self) -> tuple[int, int] | None:
        return (round(self._enc[0] * self.counts_per_m), round(self._enc[1] * self.counts_per_m))

    def faults(self) -> list[str]:
        return ["e-stop pressed (motor power cut)"] if self.world.estop_pressed else []


class SimLamp(Lamp):
    """The sim lamp relay, with read-back (and a lamp-current sensor if ``current_a``)."""

    kind = "sim"

    def __init__(
        self,
        name: str,
        world: SimWorld,
        *,
        period_s: float = 0.1,
        lamp_hours: float = 0.0,
        current_a: float | None = None,
        role: str = "lamp",
    ) -> None:
        super().__init__(name, world.clock, period_s=period_s, lamp_hours=lamp_hours)
        if current_a is not None:
            _require_positive("current_a", current_a)
        self.world = world
        self._link = _Link(world, role, name)
        self.current_a = current_a
        self._read: bool | None = None

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> SimLamp:
        s = driver_settings(SimLampSettings, role, settings, context)
        return cls(role, _world_from(context, role), period_s=s.period_s, lamp_hours=s.lamp_hours,
                   current_a=s.current_a, role=role)

    def _open(self) -> None:
        self._link.opened()
        self._read = self.world.lamp_energised
        self._seen()

    def _close(self) -> None:
        self._read = None

    def _poll(self) -> None:
        if self._link.state() is LinkState.OK:
            self._read = self.world.lamp_energised
            self._seen()

    def _switch(self, on: bool) -> None:
        try:
            state = self._link.state()
        except DriverDisconnected as err:
            self._read = None
            self._set_disconnected(str(err))
            raise
        if state is LinkState.SILENT:
            timeout = DriverTimeout(
                f"{self.name}: no answer to 'lamp {'on' if on else 'off'}' ({self.world.link_reason(self._link.role)})"
            )
            self._set_fault(str(timeout))
            raise timeout
        self.world.set_lamp(on)
        self._read = self.world.lamp_energised
        self._seen()

    def _on(self) -> None:
        self._switch(True)

    def _off(self) -> None:
        self._switch(False)

    def _read_back(self) -> LampState:
        if self._read is None:
            return LampState.UNKNOWN
        return LampState.ON if self._read else LampState.OFF

    def sensor(self) -> float | None:
        if self.current_a is None or self._read is None or not self.is_open:
            return None
        return self.current_a if self._read else 0.0


class _SampledInput:
    """Lifecycle of the sim's read-only inputs (safety, battery): sample the world at
    open and at every poll while the link answers. Subclasses set ``_link`` and
    implement ``_sample``."""

    _link: _Link
    _sample: Callable[[], None]

    def _open(self) -> None:
        self._link.opened()
        self._sample()

    def _close(self) -> None:
        pass

    def _poll(self) -> None:
        if self._link.state() is LinkState.OK:
            self._sample()


class SimSafety(_SampledInput, SafetyInputs):
    """The sim door interlock, motion sensor and e-stop."""

    kind = "sim"

    def __init__(self, name: str, world: SimWorld, *, period_s: float = 0.1, role: str = "safety") -> None:
        super().__init__(name, world.clock, period_s=period_s)
        self.world = world
        self._link = _Link(world, role, name)
        self._last = SafetyReading()

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> SimSafety:
        s = driver_settings(SimSafetySettings, role, settings, context)
        return cls(role, _world_from(context, role), period_s=s.period_s, role=role)

    def _sample(self) -> None:
        now = self.clock.now()
        values = self.world.inputs()
        self._last = SafetyReading(
            door_closed=values["door_closed"],
            door_read_s=now,
            motion=values["motion"],
            motion_read_s=now,
            estop_pressed=values["estop_pressed"],
            estop_read_s=now,
        )
        self._seen()

    def _reading(self) -> SafetyReading:
        return self._last


class SimBattery(_SampledInput, Battery):
    """The sim battery's volts and state of charge."""

    kind = "sim"

    def __init__(self, name: str, world: SimWorld, *, period_s: float = 1.0, role: str = "battery") -> None:
        super().__init__(name, world.clock, period_s=period_s)
        self.world = world
        self._link = _Link(world, role, name)
        self._last = BatteryReading()

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> SimBattery:
        s = driver_settings(SimBatterySettings, role, settings, context)
        return cls(role, _world_from(context, role), period_s=s.period_s, role=role)

    def _sample(self) -> None:
        self._last = BatteryReading(self.world.battery_volts(), self.world.battery_fraction(), self.clock.now())
        self._seen()

    def _reading(self) -> BatteryReading:
        return self._last


class SimBeacon(Beacon):
    """The sim warning light / buzzer."""

    kind = "sim"

    def __init__(self, name: str, world: SimWorld, *, period_s: float = 0.5, role: str = "beacon") -> None:
        super().__init__(name, world.clock, period_s=period_s)
        self.world = world
        self._link = _Link(world, role, name)

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> SimBeacon:
        s = driver_settings(SimBeaconSettings, role, settings, context)
        return cls(role, _world_from(context, role), period_s=s.period_s, role=role)

    def _open(self) -> None:
        self._link.opened()
        self._seen()

    def _close(self) -> None:
        pass

    def _poll(self) -> None:
        if self._link.state() is LinkState.OK:
            self._seen()

    def _set(self, on: bool) -> None:
        try:
            state = self._link.state()
        except DriverDisconnected as err:
            self._set_disconnected(str(err))
            raise
        if state is LinkState.OK:
            self.world.set_beacon(on)
            self._seen()


def sim_drivers(world: SimWorld, names: Iterable[str] = ROLES) -> dict[str, Any]:
    """One sim driver per role (not opened), named after the role."""
    table: dict[str, Callable[[str, SimWorld], Any]] = {
        "drive": SimDrive,
        "lamp": SimLamp,
        "safety": SimSafety,
        "battery": SimBattery,
        "beacon": SimBeacon,
    }
    return {role: table[role](role, world) for role in names}



__all__ = ("SimBattery", "SimBeacon", "SimDrive", "SimLamp", "SimSafety", "sim_drivers")
