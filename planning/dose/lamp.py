"""The lamp's irradiance model (the paper's).

A point lamp of power ``power_w`` at height ``height_m`` above the floor radiates
isotropically. A floor point at horizontal distance ``d`` receives

    E = P cos(a) / (4 pi (d^2 + h^2)),   cos(a) = h / sqrt(d^2 + h^2)

(W/m^2; a dose in J/m^2 is E times seconds). The lowest point of a wall (at floor
level) at horizontal offset ``(dx, dy)`` from the lamp with unit wall normal ``n``
(pointing into the room) sees the lamp at incidence

    cos(b) = (n . (dx, dy)) / sqrt(d^2 + h^2)

(the lamp is at height h above it; the normal is horizontal), so E = P cos(b) / (4 pi
(d^2 + h^2)), and zero when the lamp is behind the wall (cos(b) <= 0). A point is not
lit at all without line of sight or when it lies within ``shadow_radius_m`` of the
lamp's axis (the robot's own body shades it).

Defaults are the constants of the paper's authors' code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class LampModel:
    """Lamp, dose and robot constants (SI units, named)."""

    power_w: float = 55.0
    height_m: float = 1.2192
    dose_j_m2: float = 1206.0  # 120,600 uWs/cm^2
    shadow_radius_m: float = 0.4
    robot_radius_m: float = 0.4

    def __post_init__(self) -> None:
        for name in ("power_w", "height_m", "dose_j_m2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("shadow_radius_m", "robot_radius_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {value!r}")

    def floor_irradiance_w_m2(self, distance_m: ArrayLike) -> NDArray[np.float64]:
        """E at floor points ``distance_m`` (horizontal) from the lamp, line of sight assumed.

        Zero inside the shadow radius (strictly closer than ``shadow_radius_m``).
        """
        d = np.asarray(distance_m, dtype=np.float64)
        h = self.height_m
        r2 = d * d + h * h
        e = self.power_w * h / (4.0 * math.pi * r2 * np.sqrt(r2))
        return np.where(d < self.shadow_radius_m, 0.0, e)

    def wall_irradiance_w_m2(
        self, dx_m: ArrayLike, dy_m: ArrayLike, normal_x: ArrayLike, normal_y: ArrayLike
    ) -> NDArray[np.float64]:
        """E at the lowest point of a wall.

        ``(dx_m, dy_m)`` is the horizontal vector from the wall point to the lamp;
        ``(normal_x, normal_y)`` the wall's unit normal pointing into the room.
        Line of sight assumed; zero inside the shadow radius or when lit from behind.
        """
        dx = np.asarray(dx_m, dtype=np.float64)
        dy = np.asarray(dy_m, dtype=np.float64)
        h = self.height_m
        d2 = dx * dx + dy * dy
        r2 = d2 + h * h
        cos_b = (np.asarray(normal_x) * dx + np.asarray(normal_y) * dy) / np.sqrt(r2)
        e = self.power_w * np.clip(cos_b, 0.0, None) / (4.0 * math.pi * r2)
        return np.where(np.sqrt(d2) < self.shadow_radius_m, 0.0, e)

    def dwell_for_dose_s(self, distance_m: float) -> float:
        """Seconds a single stop needs for a floor point at ``distance_m`` to get the dose."""
        e = float(self.floor_irradiance_w_m2(distance_m))
        return math.inf if e <= 0 else self.dose_j_m2 / e
