"""Kinematics of the sim robot: a disc on two wheels, its true pose, its odometry.

Differential drive, wheel speeds ramp towards the command at ``wheel_accel_mps2``
(instantaneous when ``None``), integrated in sub-steps of at most ``max_substep_s`` (and
at most 2.5 cm of travel). A translation that would bring the robot's footprint
(``radius_m``) closer to a wall or a block than its radius, and closer than it already
is, is refused: the robot stops at the contact (found by bisection), its wheels stall,
and the world counts it as blocked (:attr:`SimWorld.blocked`, :attr:`SimWorld.collisions`).
Rotation in place is never blocked (a disc robot). What the footprint must clear is in
:mod:`drivers.sim.obstacles`.

Odometry integrates the wheels' measured travel, with optional noise: each wheel's
travel over a sub-step of length ``d`` gets Gaussian noise of standard deviation
``wheel_noise_m_per_sqrt_m * sqrt(d)`` (seeded). It starts at the true start pose.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from drivers.base import Odometry
from drivers.sim.checks import _require_positive
from drivers.sim.obstacles import Obstacles

log = logging.getLogger(__name__)

#: Longest travel (m) of one kinematic sub-step.
_MAX_SUBSTEP_TRAVEL_M = 0.025
_EPS = 1e-12


@dataclass(frozen=True)
class RobotSpec:
    """The simulated robot's body and wheels."""

    radius_m: float = 0.4
    wheel_base_m: float = 0.5
    max_wheel_speed_mps: float = 0.5
    #: Wheel acceleration limit (m/s^2); None = wheels follow the command at once.
    wheel_accel_mps2: float | None = 2.0

    def __post_init__(self) -> None:
        for name in ("radius_m", "wheel_base_m", "max_wheel_speed_mps"):
            _require_positive(name, getattr(self, name))
        if self.wheel_accel_mps2 is not None:
            _require_positive("wheel_accel_mps2", self.wheel_accel_mps2)


@dataclass(frozen=True)
class Pose:
    x_m: float
    y_m: float
    yaw_rad: float


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class Body:
    """The robot's true pose and wheels, and the odometry and encoder travel they give,
    starting at ``pose`` ``(x_m, y_m, yaw_rad)``. Not locked: the world holds its lock
    around every call."""

    def __init__(
        self,
        robot: RobotSpec,
        obstacles: Obstacles,
        pose: tuple[float, float, float],
        *,
        noise_m_per_sqrt_m: float,
        seed: int,
        max_substep_s: float,
    ) -> None:
        self.robot = robot
        self.obstacles = obstacles
        x, y, yaw = pose
        #: The true pose (yaw unwrapped).
        self.x, self.y, self.yaw = x, y, yaw
        #: The odometry pose (yaw unwrapped).
        self.ox, self.oy, self.oyaw = x, y, yaw
        #: Wheel speeds (m/s, left and right): commanded, actual, as the encoders measure.
        self.cmd = (0.0, 0.0)
        self.wheel = (0.0, 0.0)
        self.meas_wheel = (0.0, 0.0)
        self.enc_m = [0.0, 0.0]
        self._noise = float(noise_m_per_sqrt_m)
        self._rng = np.random.default_rng(seed)
        travel_s = _MAX_SUBSTEP_TRAVEL_M / robot.max_wheel_speed_mps
        self._h_max = min(float(max_substep_s), travel_s)
        #: True while a commanded translation is refused by an obstacle.
        self.blocked = False
        self._stuck: tuple[float, float, float, float, float] | None = None
        #: Number of times the robot ran into something.
        self.collisions = 0
        #: What it ran into last (``"wall"`` or a block's name), if anything.
        self.blocked_by: str | None = None
        #: True distance travelled (m).
        self.distance_m = 0.0

    def advance(self, dt: float) -> float:
        """Integrate the wheels over ``dt`` if they turn or are told to; returns the
        seconds they turned."""
        cl, cr = self.cmd
        wl, wr = self.wheel
        if cl or cr or wl or wr:
            return self._move(dt)
        self.meas_wheel = (0.0, 0.0)
        return 0.0

    def _move(self, dt: float) -> float:
        """Integrate the wheels over ``dt``; returns the seconds the wheels turned."""
        cl, cr = self.cmd
        wl, wr = self.wheel
        accel = self.robot.wheel_accel_mps2
        base = self.robot.wheel_base_m
        radius = self.robot.radius_m
        noise = self._noise
        rem = dt
        moved_s = 0.0
        ml = mr = 0.0
        while rem > _EPS:
            h = rem if rem < self._h_max else self._h_max
            if accel is None:
                wl, wr = cl, cr
            else:
                dv = accel * h
                wl = cl if abs(cl - wl) <= dv else wl + math.copysign(dv, cl - wl)
                wr = cr if abs(cr - wr) <= dv else wr + math.copysign(dv, cr - wr)
            if wl == 0.0 and wr == 0.0:
                ml = mr = 0.0
                if cl == 0.0 and cr == 0.0:
                    break
                rem -= h
                continue
            ds = 0.5 * (wl + wr) * h
            dyaw = (wr - wl) / base * h
            frac = 1.0
            if ds != 0.0:
                mid = self.yaw + 0.5 * dyaw
                nx = self.x + ds * math.cos(mid)
                ny = self.y + ds * math.sin(mid)
                stuck = self.blocked and self._stuck == (self.x, self.y, self.yaw, cl, cr)
                if stuck or not self.obstacles.free_move(self.x, self.y, nx, ny, radius):
                    # still pushing the same way from the same contact: nothing to compute
                    frac = 0.0 if stuck else self.obstacles.contact_fraction(self.x, self.y, nx, ny, radius)
                    nx = self.x + frac * (nx - self.x)
                    ny = self.y + frac * (ny - self.y)
                    dyaw *= frac
                    if not self.blocked:
                        self.collisions += 1
                        self.blocked_by = self.obstacles.nearest(nx, ny)
                        log.info("sim: robot blocked by %s at (%.3f, %.3f)", self.blocked_by, nx, ny)
                    self.blocked = True
                    self._stuck = (nx, ny, self.yaw + dyaw, cl, cr)
                elif self.blocked:
                    self.blocked = False
                self.distance_m += abs(ds) * frac
                self.x, self.y = nx, ny
            self.yaw += dyaw
            dl = wl * h * frac
            dr = wr * h * frac
            if noise > 0.0:
                n = self._rng.standard_normal(2)
                dl += noise * math.sqrt(abs(dl)) * float(n[0])
                dr += noise * math.sqrt(abs(dr)) * float(n[1])
            self.enc_m[0] += dl
            self.enc_m[1] += dr
            dso = 0.5 * (dl + dr)
            dyo = (dr - dl) / base
            mo = self.oyaw + 0.5 * dyo
            self.ox += dso * math.cos(mo)
            self.oy += dso * math.sin(mo)
            self.oyaw += dyo
            ml, mr = dl / h, dr / h
            if frac < 1.0:
                wl = wr = 0.0  # the motors stall against the obstacle
            moved_s += h
            rem -= h
        self.wheel = (wl, wr)
        self.meas_wheel = (ml, mr)
        return moved_s


    def odometry(self, t_s: float, offset: tuple[float, float, float]) -> Odometry:
        """The odometry at time ``t_s``, shifted by a localisation ``offset``
        ``(dx_m, dy_m, dyaw_rad)``."""
        ml, mr = self.meas_wheel
        jx, jy, jyaw = offset
        return Odometry(
            x_m=self.ox + jx,
            y_m=self.oy + jy,
            yaw_rad=_wrap(self.oyaw + jyaw),
            v_mps=0.5 * (ml + mr),
            w_radps=(mr - ml) / self.robot.wheel_base_m,
            t_s=t_s,
        )

    def command(self, left_mps: float, right_mps: float) -> None:
        self.cmd = (float(left_mps), float(right_mps))
        if left_mps == 0.0 and right_mps == 0.0:
            self.blocked = False

    def teleport(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot at a pose (no collision check); odometry moves with it, keeping
        its accumulated error."""
        # odom = E * true, with E the current odometry error transform
        e_yaw = self.oyaw - self.yaw
        c, s = math.cos(e_yaw), math.sin(e_yaw)
        ex = self.ox - (c * self.x - s * self.y)
        ey = self.oy - (s * self.x + c * self.y)
        step = math.hypot(x_m - self.x, y_m - self.y)
        if step > 0.0:
            self.blocked = False
        self.distance_m += step
        self.enc_m[0] += step
        self.enc_m[1] += step
        self.x, self.y, self.yaw = float(x_m), float(y_m), float(yaw_rad)
        self.ox = ex + c * self.x - s * self.y
        self.oy = ey + s * self.x + c * self.y
        self.oyaw = self.yaw + e_yaw

    def mark_blocked(self, what: str) -> None:
        """Count a contact with ``what`` by motion the body does not integrate itself."""
        if not self.blocked:
            self.collisions += 1
        self.blocked = True
        self.blocked_by = what

    def unstick(self) -> None:
        """Forget the contact it pushes against (the way may be free now)."""
        self._stuck = None
