"""The sim battery: its charge and the robot's power draw.

``idle_w`` always, ``drive_w`` while the wheels turn (or while a
:class:`~drivers.sim.navigator.SimNavigator` moves the robot), ``lamp_w`` while the lamp
is energised; ``capacity_wh`` gives the fraction, volts are linear between ``empty_v``
and ``full_v``. An empty battery cuts power (the world switches the lamp off, stops the
wheels and unplugs every driver) until
:meth:`~drivers.sim.world.SimWorld.set_battery_fraction` gives it charge again.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.sim.checks import _is_number, _require_positive


@dataclass(frozen=True)
class BatterySpec:
    """The simulated battery and the robot's power draw."""

    capacity_wh: float = 800.0
    idle_w: float = 20.0
    drive_w: float = 60.0
    lamp_w: float = 70.0
    full_v: float = 25.6
    empty_v: float = 21.0

    def __post_init__(self) -> None:
        _require_positive("capacity_wh", self.capacity_wh)
        for name in ("idle_w", "drive_w", "lamp_w"):
            value = getattr(self, name)
            if not (_is_number(value) and value >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {value!r}")
        _require_positive("empty_v", self.empty_v)
        if not (_is_number(self.full_v) and self.full_v > self.empty_v):
            raise ValueError(f"full_v must be above empty_v ({self.empty_v!r}), got {self.full_v!r}")


class Charge:
    """The energy left in a battery of ``spec`` filled to ``fraction``, and whether the
    power is lost. Not locked: the world holds its lock around every call."""

    def __init__(self, spec: BatterySpec, fraction: float) -> None:
        self.spec = spec
        self.energy_wh = spec.capacity_wh * float(fraction)
        #: True from the battery running empty until it is given charge again.
        self.power_lost = False

    def drain(self, dt: float, drive_s: float, lamp_on: bool) -> bool:
        """Use ``dt`` seconds' idle power, ``drive_s`` seconds' drive power and, if
        ``lamp_on``, ``dt`` seconds' lamp power; True when the battery just ran empty."""
        if self.power_lost:
            return False
        b = self.spec
        used_wh = (b.idle_w * dt + b.drive_w * drive_s + (b.lamp_w * dt if lamp_on else 0.0)) / 3600.0
        self.energy_wh -= used_wh
        if self.energy_wh <= 0.0:
            self.energy_wh = 0.0
            return True
        return False

    def fraction(self) -> float:
        return self.energy_wh / self.spec.capacity_wh

    def volts(self) -> float:
        b = self.spec
        return b.empty_v + (b.full_v - b.empty_v) * self.fraction()

    def set_fraction(self, fraction: float) -> None:
        self.energy_wh = self.spec.capacity_wh * fraction
