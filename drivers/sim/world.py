"""The simulated robot: the :class:`SimWorld`.

The world is a room polygon (map metres; its walls and holes are obstacles) with a
disc robot on two wheels, a lamp relay, a beacon, the safety inputs (door interlock,
motion sensor, e-stop), a battery and scripted events (:mod:`drivers.sim.scenario`). It
runs on the injected :class:`drivers.clock.SimClock`: :meth:`SimWorld.step` advances
the clock and integrates everything up to the new time; :meth:`SimWorld.sync` catches
the world up with a clock someone else advanced. Drivers never advance the clock; they
call ``sync`` before every read or command, so commands take effect from "now".

Kinematics: differential drive, wheel speeds ramp towards the command at
``wheel_accel_mps2`` (instantaneous when ``None``), integrated in sub-steps of at most
``max_substep_s`` (and at most 2.5 cm of travel). A translation that would bring the
robot's footprint (``radius_m``) closer to a wall or a block than its radius, and closer
than it already is, is refused: the robot stops at the contact (found by bisection),
its wheels stall, and the world counts it as blocked (:attr:`SimWorld.blocked`,
:attr:`SimWorld.collisions`). Rotation in place is never blocked (a disc robot).
Collision checks use wall segments as numpy arrays, cached around the robot and
refreshed after it moved ``_CACHE_MARGIN_M``; nothing is computed while it stands.

Odometry integrates the wheels' measured travel, with optional noise: each wheel's
travel over a sub-step of length ``d`` gets Gaussian noise of standard deviation
``wheel_noise_m_per_sqrt_m * sqrt(d)`` (seeded). It starts at the true start pose.
Odometry is the robot's reported map pose (what the mission journals during a dwell):
a localisation jump (scenario ``localisation_jump``, :meth:`SimWorld.jump_localisation`)
shifts it by an offset while the true pose stays, until it is undone after its
``duration_s`` or :meth:`SimWorld.relocalise` is called (the sim navigator does that when
it sets off: the robot re-localises while driving).

``arrival_error_m``: the :class:`~drivers.sim.navigator.SimNavigator` stops at a random point
within this distance of each goal (uniform in the disc, seeded by ``seed``), as a real
robot stops anywhere within its arrival tolerance.

Battery: ``idle_w`` always, ``drive_w`` while the wheels turn (or while a
:class:`~drivers.sim.navigator.SimNavigator` moves the robot), ``lamp_w`` while the lamp is
energised; ``capacity_wh`` gives the fraction, volts are linear between ``empty_v``
and ``full_v``. An empty battery cuts power: lamp off, wheels stopped, every driver
unplugged, until :meth:`SimWorld.set_battery_fraction` gives it charge again.

What the sim drivers (:mod:`drivers.sim.devices`) do when a device is silent or
unplugged is in that module's doc.

The world is thread-safe (one lock): a watchdog thread may switch the lamp off while
the control loop steps the world.
"""

from __future__ import annotations

import enum
import heapq
import itertools
import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import MultiPolygon, Point, Polygon

from drivers.base import (
    Odometry,
)
from drivers.clock import SimClock
from drivers.errors import DriverConfigError, DriverError
from drivers.registry import ROLES
from drivers.sim.scenario import Event, Scenario, load_scenario

log = logging.getLogger(__name__)

#: Names of the safety inputs, as :meth:`SimWorld.set_input` takes them.
SAFETY_INPUTS: tuple[str, ...] = ("door_closed", "motion", "estop_pressed")

#: The wall cache around the robot is rebuilt after it moved this far (m).
_CACHE_MARGIN_M = 1.0
#: Longest travel (m) of one kinematic sub-step.
_MAX_SUBSTEP_TRAVEL_M = 0.025
#: Bisection steps to find the contact point of a refused translation.
_BISECT_STEPS = 6
_EPS = 1e-12
#: Events due within this much of now fire now (float sums of tick periods drift).
_TIME_EPS_S = 1e-9


class LinkState(enum.Enum):
    OK = "ok"
    SILENT = "silent"
    UNPLUGGED = "unplugged"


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


@dataclass(frozen=True)
class Pose:
    x_m: float
    y_m: float
    yaw_rad: float


@dataclass(frozen=True)
class FiredEvent:
    """A world event that happened: what, when (clock seconds) and why."""

    t_s: float
    kind: str
    detail: str
    source: str


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _require_positive(name: str, value: Any) -> None:
    if not (_is_number(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def _room_segments(room: Polygon | MultiPolygon) -> NDArray[np.float64]:
    """All wall segments of the room (every ring of every part) as (N, 4) ax, ay, bx, by."""
    rings: list[NDArray[np.float64]] = []
    parts = room.geoms if isinstance(room, MultiPolygon) else [room]
    for part in parts:
        rings.append(np.asarray(part.exterior.coords, dtype=float))
        rings.extend(np.asarray(r.coords, dtype=float) for r in part.interiors)
    segs = np.concatenate([np.hstack([r[:-1, :2], r[1:, :2]]) for r in rings if len(r) >= 2])
    keep = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) > 1e-12
    return np.ascontiguousarray(segs[keep])


class _Segments:
    """Wall segments prepared for point-distance queries."""

    __slots__ = ("ax", "ay", "dx", "dy", "inv_l2", "xmin", "xmax", "ymin", "ymax")

    def __init__(self, segs: NDArray[np.float64]) -> None:
        self.ax = segs[:, 0].copy()
        self.ay = segs[:, 1].copy()
        self.dx = segs[:, 2] - segs[:, 0]
        self.dy = segs[:, 3] - segs[:, 1]
        l2 = self.dx * self.dx + self.dy * self.dy
        self.inv_l2 = np.divide(1.0, l2, out=np.zeros_like(l2), where=l2 > 0)
        self.xmin = np.minimum(segs[:, 0], segs[:, 2])
        self.xmax = np.maximum(segs[:, 0], segs[:, 2])
        self.ymin = np.minimum(segs[:, 1], segs[:, 3])
        self.ymax = np.maximum(segs[:, 1], segs[:, 3])

    def __len__(self) -> int:
        return len(self.ax)

    def subset(self, mask: NDArray[np.bool_]) -> _Segments:
        out = object.__new__(_Segments)
        for name in self.__slots__:
            setattr(out, name, getattr(self, name)[mask])
        return out

    def dist_point(self, px: float, py: float) -> NDArray[np.float64]:
        rx = px - self.ax
        ry = py - self.ay
        t = (rx * self.dx + ry * self.dy) * self.inv_l2
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return np.sqrt(ex * ex + ey * ey)

    def min_dist(self, px: float, py: float) -> float:
        rx = px - self.ax
        ry = py - self.ay
        t = (rx * self.dx + ry * self.dy) * self.inv_l2
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return math.sqrt(float((ex * ex + ey * ey).min()))

    def dist_points(self, px: NDArray[np.float64], py: NDArray[np.float64]) -> NDArray[np.float64]:
        """(M, K) distances of M points to the K segments."""
        rx = px[:, None] - self.ax
        ry = py[:, None] - self.ay
        t = np.clip((rx * self.dx + ry * self.dy) * self.inv_l2, 0.0, 1.0)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return np.sqrt(ex * ex + ey * ey)


#: Dwell (s) a trigger may be short of its threshold and still fire: the float rounding
#: of a dry run's tick landed on it.
_DWELL_EPS_S = 1e-6


# ----------------------------------------------------------------------------------
class SimWorld:
    """The simulated room, robot and devices on a :class:`SimClock`.

    ``room`` is a shapely Polygon or MultiPolygon in map metres (None = open floor).
    ``start_pose`` is ``(x_m, y_m, yaw_rad)``; with a room and no start pose the robot
    starts at a representative point of the room eroded by its radius.
    ``scenario_t0_s`` is the clock time that scenario ``at_s`` values count from
    (default: the clock's time now).
    """

    def __init__(
        self,
        clock: SimClock,
        room: Polygon | MultiPolygon | None = None,
        *,
        start_pose: tuple[float, float, float] | None = None,
        robot: RobotSpec = RobotSpec(),
        battery: BatterySpec = BatterySpec(),
        battery_fraction: float = 1.0,
        wheel_noise_m_per_sqrt_m: float = 0.0,
        seed: int = 0,
        scenario: Scenario | None = None,
        scenario_t0_s: float | None = None,
        max_substep_s: float = 0.05,
        arrival_error_m: float = 0.0,
    ) -> None:
        if not isinstance(clock, SimClock):
            raise TypeError(f"SimWorld needs a SimClock, got {type(clock).__name__}")
        if not (_is_number(wheel_noise_m_per_sqrt_m) and wheel_noise_m_per_sqrt_m >= 0):
            raise ValueError(f"wheel_noise_m_per_sqrt_m must be a number >= 0, got {wheel_noise_m_per_sqrt_m!r}")
        if not (_is_number(battery_fraction) and 0.0 <= battery_fraction <= 1.0):
            raise ValueError(f"battery_fraction must be in [0, 1], got {battery_fraction!r}")
        _require_positive("max_substep_s", max_substep_s)
        if not (_is_number(arrival_error_m) and math.isfinite(arrival_error_m) and arrival_error_m >= 0):
            raise ValueError(f"arrival_error_m must be a number >= 0, got {arrival_error_m!r}")
        #: The sim navigator stops within this distance of its goal (see the module doc).
        self.arrival_error_m = float(arrival_error_m)
        self.seed = seed
        self.clock = clock
        self.robot = robot
        self.battery = battery
        self.room = room
        self._lock = threading.RLock()
        self._t = clock.now()
        self.t0_s = self._t

        # -- geometry
        if room is not None:
            if not isinstance(room, (Polygon, MultiPolygon)) or room.is_empty or not room.is_valid:
                raise ValueError("room must be a valid, non-empty shapely Polygon or MultiPolygon")
            self._walls: _Segments | None = _Segments(_room_segments(room))
        else:
            self._walls = None
        self._local = self._walls
        self._cache_xy = (math.inf, math.inf)
        self._ref = (0.0, 0.0, -math.inf)  # (x, y, clearance lower bound) of the last check
        self._blocks: dict[str, tuple[float, float, float]] = {}
        self._discs = np.zeros((0, 3))

        # -- robot state
        if start_pose is None:
            if room is None:
                start_pose = (0.0, 0.0, 0.0)
            else:
                free = room.buffer(-robot.radius_m)
                if free.is_empty:
                    raise ValueError(f"the room has no place for a robot of radius {robot.radius_m} m")
                p = free.representative_point()
                start_pose = (p.x, p.y, 0.0)
        x, y, yaw = (float(v) for v in start_pose)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ValueError(f"start pose must be finite, got {start_pose!r}")
        if room is not None:
            if not room.contains(Point(x, y)):
                raise ValueError(f"start pose ({x:g}, {y:g}) is outside the room")
            clearance = self._clearance_at(x, y)
            if clearance < robot.radius_m:
                raise ValueError(
                    f"start pose ({x:g}, {y:g}) is {clearance:.3f} m from a wall,"
                    f" closer than the robot radius {robot.radius_m:g} m"
                )
        self._x, self._y, self._yaw = x, y, yaw
        self._ox, self._oy, self._oyaw = x, y, yaw
        self._cmd = (0.0, 0.0)
        self._wheel = (0.0, 0.0)
        self._meas_wheel = (0.0, 0.0)
        self._enc_m = [0.0, 0.0]
        self._noise = float(wheel_noise_m_per_sqrt_m)
        self._rng = np.random.default_rng(seed)
        #: Localisation jumps in force: id -> (dx_m, dy_m, dyaw_rad) added to odometry.
        self._jumps: dict[int, tuple[float, float, float]] = {}
        self._jump_ids = itertools.count(1)
        travel_s = _MAX_SUBSTEP_TRAVEL_M / robot.max_wheel_speed_mps
        self._h_max = min(float(max_substep_s), travel_s)
        self._external_motion = False
        #: True while a commanded translation is refused by an obstacle.
        self.blocked = False
        self._stuck: tuple[float, float, float, float, float] | None = None
        #: Number of times the robot ran into something.
        self.collisions = 0
        #: What it ran into last (``"wall"`` or a block's name), if anything.
        self.blocked_by: str | None = None
        #: True distance travelled (m).
        self.distance_m = 0.0

        # -- devices
        self._lamp = False
        self._beacon = False
        self._inputs = {"door_closed": True, "motion": False, "estop_pressed": False}
        self._energy_wh = battery.capacity_wh * float(battery_fraction)
        self._power_lost = False
        self._links: dict[str, tuple[LinkState, str, int]] = {}
        self._link_tokens = itertools.count(1)
        #: Seconds the lamp was energised, and of those, seconds while the robot moved.
        self.lamp_on_s = 0.0
        self.lamp_on_moving_s = 0.0

        # -- events
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self.fired: list[FiredEvent] = []
        self._stops_xy: NDArray[np.float64] | None = None
        self._stop_blocks: list[Event] = []
        self._stop_index: int | None = None
        self._stops_seen: set[int] = set()
        self._dwell_waiting: list[Event] = []
        self._stop_waiting: list[Event] = []
        self._phase: str | None = None
        self._phase_gen = 0
        self._phase_waiting: list[Event] = []
        self._done: set[tuple[int, int]] = set()
        #: What the run showed of each stop and phase, to say why an event never fired:
        #: stop -> (most dwell reported, planned dwell); phase -> (times entered, longest s)
        self._dwell_seen: dict[int, tuple[float, float | None]] = {}
        self._phase_seen: dict[str, tuple[int, float]] = {}
        self._phase_since_s = 0.0
        #: Events that fired but could not take effect: (scenario id, index) -> why.
        self._no_effect: dict[tuple[int, int], str] = {}
        self._scenarios: list[tuple[int, Event]] = []
        self._scenario_ids = itertools.count()
        if scenario is not None:
            self.add_scenario(scenario, t0_s=scenario_t0_s)
        self.sync()

    # ------------------------------------------------------------------ settings
    @classmethod
    def from_settings(
        cls,
        clock: SimClock,
        room: Polygon | MultiPolygon | None,
        settings: Mapping[str, Any],
        *,
        file: str | None = None,
        section: str = "sim",
        scenario: Scenario | None = None,
    ) -> SimWorld:
        """Build a world from a config table (e.g. a mission's ``[sim]``); every bad
        key or value raises a one-line :class:`DriverConfigError` naming
        ``section.key``. ``scenario`` (a path, relative to ``file``'s folder) loads a
        scenario file unless one is passed in."""
        r = _TableReader(settings, file=file, section=section)
        num = r.number
        robot_kw = {
            "radius_m": num("robot_radius_m", 0.4, positive=True),
            "wheel_base_m": num("wheel_base_m", 0.5, positive=True),
            "max_wheel_speed_mps": num("max_wheel_speed_mps", 0.5, positive=True),
            "wheel_accel_mps2": num("wheel_accel_mps2", 2.0, positive=True),
        }
        bat = {
            "capacity_wh": num("battery_capacity_wh", 800.0, positive=True),
            "idle_w": num("battery_idle_w", 20.0, minimum=0.0),
            "drive_w": num("battery_drive_w", 60.0, minimum=0.0),
            "lamp_w": num("battery_lamp_w", 70.0, minimum=0.0),
            "full_v": num("battery_full_v", 25.6, positive=True),
            "empty_v": num("battery_empty_v", 21.0, positive=True),
        }
        if bat["full_v"] <= bat["empty_v"]:
            raise r.err("battery_full_v", "must be above battery_empty_v")
        fraction = num("battery_fraction", 1.0, minimum=0.0, maximum=1.0)
        noise = num("wheel_noise_m_per_sqrt_m", 0.0, minimum=0.0)
        seed = r.integer("seed", 0)
        arrival_error_m = num("arrival_error_m", 0.0, minimum=0.0)
        start = None
        if any(k in settings for k in ("start_x_m", "start_y_m", "start_yaw_rad")):
            start = (num("start_x_m", None), num("start_y_m", None), num("start_yaw_rad", 0.0))
        scenario_path = r.text("scenario")
        r.finish()
        if scenario is None and scenario_path is not None:
            base = Path(file).parent if file is not None else Path.cwd()
            scenario = load_scenario(base / scenario_path)
        try:
            return cls(
                clock,
                room,
                start_pose=start,
                robot=RobotSpec(**robot_kw),
                battery=BatterySpec(**bat),
                battery_fraction=fraction,
                wheel_noise_m_per_sqrt_m=noise,
                seed=seed,
                scenario=scenario,
                arrival_error_m=arrival_error_m,
            )
        except ValueError as err:
            field = "start_x_m" if "start pose" in str(err) else None
            raise DriverConfigError(str(err), file=file, field=f"{section}.{field}" if field else section) from err

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """The time the world has been integrated to."""
        return self._t

    def step(self, dt_s: float) -> float:
        """Advance the clock by ``dt_s`` and integrate the world up to it."""
        if not (math.isfinite(dt_s) and dt_s >= 0):
            raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
        with self._lock:
            self.clock.advance(dt_s)
            self._integrate(self.clock.now())
            return self._t

    def sync(self) -> None:
        """Integrate up to the clock's time (a no-op when already there) and fire due events."""
        with self._lock:
            self._integrate(self.clock.now())

    def next_event_s(self) -> float | None:
        """Clock time of the next scheduled world event (scripted event, a timed link
        or block change), or None. A dry run lands a tick exactly there."""
        with self._lock:
            return self._heap[0][0] if self._heap else None

    def _integrate(self, t_end: float) -> None:
        self._fire_due()
        while self._t < t_end:
            t_next = self._heap[0][0] if self._heap else math.inf
            seg_end = t_end if t_end < t_next else t_next
            if seg_end > self._t:
                self._advance(seg_end - self._t)
                self._t = seg_end
            self._fire_due()

    def _fire_due(self) -> None:
        heap = self._heap
        while heap and heap[0][0] <= self._t + _TIME_EPS_S:
            _, _, action = heapq.heappop(heap)
            action()

    def _schedule(self, t_s: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._heap, (t_s, next(self._seq), action))

    def _advance(self, dt: float) -> None:
        cl, cr = self._cmd
        wl, wr = self._wheel
        moving_s = 0.0
        if cl or cr or wl or wr:
            moving_s = self._move(dt)
        else:
            self._meas_wheel = (0.0, 0.0)
        drive_s = dt if self._external_motion else moving_s
        if self._lamp:
            self.lamp_on_s += dt
            self.lamp_on_moving_s += drive_s
        if not self._power_lost:
            b = self.battery
            used_wh = (b.idle_w * dt + b.drive_w * drive_s + (b.lamp_w * dt if self._lamp else 0.0)) / 3600.0
            self._energy_wh -= used_wh
            if self._energy_wh <= 0.0:
                self._energy_wh = 0.0
                self._lose_power()

    def _move(self, dt: float) -> float:
        """Integrate the wheels over ``dt``; returns the seconds the wheels turned."""
        cl, cr = self._cmd
        wl, wr = self._wheel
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
                mid = self._yaw + 0.5 * dyaw
                nx = self._x + ds * math.cos(mid)
                ny = self._y + ds * math.sin(mid)
                stuck = self.blocked and self._stuck == (self._x, self._y, self._yaw, cl, cr)
                if stuck or not self._free_move(self._x, self._y, nx, ny, radius):
                    # still pushing the same way from the same contact: nothing to compute
                    frac = 0.0 if stuck else self._contact_fraction(nx, ny, radius)
                    nx = self._x + frac * (nx - self._x)
                    ny = self._y + frac * (ny - self._y)
                    dyaw *= frac
                    if not self.blocked:
                        self.collisions += 1
                        self.blocked_by = self._nearest_obstacle(nx, ny)
                        log.info("sim: robot blocked by %s at (%.3f, %.3f)", self.blocked_by, nx, ny)
                    self.blocked = True
                    self._stuck = (nx, ny, self._yaw + dyaw, cl, cr)
                elif self.blocked:
                    self.blocked = False
                self.distance_m += abs(ds) * frac
                self._x, self._y = nx, ny
            self._yaw += dyaw
            dl = wl * h * frac
            dr = wr * h * frac
            if noise > 0.0:
                n = self._rng.standard_normal(2)
                dl += noise * math.sqrt(abs(dl)) * float(n[0])
                dr += noise * math.sqrt(abs(dr)) * float(n[1])
            self._enc_m[0] += dl
            self._enc_m[1] += dr
            dso = 0.5 * (dl + dr)
            dyo = (dr - dl) / base
            mo = self._oyaw + 0.5 * dyo
            self._ox += dso * math.cos(mo)
            self._oy += dso * math.sin(mo)
            self._oyaw += dyo
            ml, mr = dl / h, dr / h
            if frac < 1.0:
                wl = wr = 0.0  # the motors stall against the obstacle
            moved_s += h
            rem -= h
        self._wheel = (wl, wr)
        self._meas_wheel = (ml, mr)
        return moved_s

    # ------------------------------------------------------------------ collisions
    def _clearance_at(self, px: float, py: float) -> float:
        """A lower bound of the distance from a point to the nearest obstacle surface,
        exact when below the robot radius. Remembered as the reference for
        :meth:`_free_move`'s shortcut."""
        best = math.inf
        if self._walls is not None:
            cx, cy = self._cache_xy
            off = math.hypot(px - cx, py - cy)
            if off > _CACHE_MARGIN_M:
                self._rebuild_cache(px, py)
                off = 0.0
            best = self.robot.radius_m + _CACHE_MARGIN_M - off  # uncached walls are at least this far
            local = self._local
            if local is not None and len(local):
                best = min(best, local.min_dist(px, py))
        if len(self._discs):
            d = np.hypot(self._discs[:, 0] - px, self._discs[:, 1] - py) - self._discs[:, 2]
            best = min(best, float(d.min()))
        self._ref = (px, py, best)
        return best

    def _rebuild_cache(self, px: float, py: float) -> None:
        if self._walls is None:
            raise RuntimeError("no walls to cache (the world has no room)")
        reach = self.robot.radius_m + _CACHE_MARGIN_M
        near = self._walls.dist_point(px, py) < reach
        self._local = self._walls.subset(near)
        self._cache_xy = (px, py)

    def _free_move(self, x: float, y: float, nx: float, ny: float, radius: float, c_old: float | None = None) -> bool:
        rx, ry, rc = self._ref
        if rc - math.hypot(nx - rx, ny - ry) >= radius:
            return True  # the clearance known at the reference point suffices
        if c_old is None:
            c_old = self._clearance_at(x, y)
        c_new = self._clearance_at(nx, ny)
        if c_new >= radius:
            return True
        return c_new > c_old  # moving out of an overlap is allowed

    def _contact_fraction(self, nx: float, ny: float, radius: float) -> float:
        lo, hi = 0.0, 1.0
        x, y = self._x, self._y
        c_old = self._clearance_at(x, y)
        for _ in range(_BISECT_STEPS):
            mid = 0.5 * (lo + hi)
            if self._free_move(x, y, x + mid * (nx - x), y + mid * (ny - y), radius, c_old):
                lo = mid
            else:
                hi = mid
        return lo

    def clearance(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Distance from each point (M, 2) to the nearest wall or block surface.

        Exact up to ``robot.radius_m`` plus a margin; larger values may be capped at it.
        """
        pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        with self._lock:
            reach = self.robot.radius_m + _CACHE_MARGIN_M
            out = np.full(len(pts), reach)
            if self._walls is not None and len(pts):
                w = self._walls
                x0, y0 = pts.min(axis=0) - reach
                x1, y1 = pts.max(axis=0) + reach
                mask = (w.xmax >= x0) & (w.xmin <= x1) & (w.ymax >= y0) & (w.ymin <= y1)
                if mask.any():
                    out = np.minimum(out, w.subset(mask).dist_points(pts[:, 0], pts[:, 1]).min(axis=1))
            if len(self._discs) and len(pts):
                d = np.hypot(
                    pts[:, 0, None] - self._discs[:, 0], pts[:, 1, None] - self._discs[:, 1]
                ) - self._discs[:, 2]
                out = np.minimum(out, d.min(axis=1))
            return out

    def _nearest_obstacle(self, px: float, py: float) -> str:
        best, what = math.inf, "nothing"
        if self._walls is not None:
            d = float(self._walls.dist_point(px, py).min())
            best, what = d, "wall"
        for name, (bx, by, br) in self._blocks.items():
            d = math.hypot(bx - px, by - py) - br
            if d < best:
                best, what = d, f"block {name!r}"
        return what

    def mark_blocked(self, x_m: float, y_m: float) -> str:
        """Record a contact at (x, y) by motion the world does not integrate itself (the
        sim navigator's); returns what was hit."""
        with self._lock:
            what = self._nearest_obstacle(x_m, y_m)
            if not self.blocked:
                self.collisions += 1
            self.blocked = True
            self.blocked_by = what
            return what

    def nearest_obstacle(self, x_m: float, y_m: float) -> str:
        """``"wall"`` or ``"block 'name'"``: what is closest to a point."""
        with self._lock:
            return self._nearest_obstacle(x_m, y_m)

    # ------------------------------------------------------------------ robot
    def pose(self) -> Pose:
        """The robot's true pose (yaw wrapped to [-pi, pi])."""
        with self._lock:
            return Pose(self._x, self._y, _wrap(self._yaw))

    def odometry(self) -> Odometry:
        """The odometry the drive's encoders give (noisy when noise is configured), the
        robot's reported map pose: localisation jumps in force included."""
        with self._lock:
            ml, mr = self._meas_wheel
            jx, jy, jyaw = self._jump_sum()
            return Odometry(
                x_m=self._ox + jx,
                y_m=self._oy + jy,
                yaw_rad=_wrap(self._oyaw + jyaw),
                v_mps=0.5 * (ml + mr),
                w_radps=(mr - ml) / self.robot.wheel_base_m,
                t_s=self._t,
            )

    def encoder_travel_m(self) -> tuple[float, float]:
        with self._lock:
            return (self._enc_m[0], self._enc_m[1])

    def wheel_speeds(self) -> tuple[float, float]:
        """The wheels' actual speeds (m/s) now."""
        with self._lock:
            return self._wheel

    def commanded_wheels(self) -> tuple[float, float]:
        with self._lock:
            return self._cmd

    def command_wheels(self, left_mps: float, right_mps: float) -> None:
        """What the motor controller is told; ignored while the e-stop is pressed or
        the power is off."""
        with self._lock:
            self._integrate(self.clock.now())
            if self._inputs["estop_pressed"] or self._power_lost:
                self._cmd = (0.0, 0.0)
                return
            self._cmd = (float(left_mps), float(right_mps))
            if left_mps == 0.0 and right_mps == 0.0:
                self.blocked = False

    def teleport(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot at a pose (no collision check); odometry moves with it, keeping
        its accumulated error. Used by the :class:`~drivers.sim.navigator.SimNavigator`."""
        with self._lock:
            self._integrate(self.clock.now())
            # odom = E * true, with E the current odometry error transform
            e_yaw = self._oyaw - self._yaw
            c, s = math.cos(e_yaw), math.sin(e_yaw)
            ex = self._ox - (c * self._x - s * self._y)
            ey = self._oy - (s * self._x + c * self._y)
            step = math.hypot(x_m - self._x, y_m - self._y)
            if step > 0.0:
                self.blocked = False
            self.distance_m += step
            self._enc_m[0] += step
            self._enc_m[1] += step
            self._x, self._y, self._yaw = float(x_m), float(y_m), float(yaw_rad)
            self._ox = ex + c * self._x - s * self._y
            self._oy = ey + s * self._x + c * self._y
            self._oyaw = self._yaw + e_yaw

    # ------------------------------------------------------------------ localisation
    def _jump_sum(self) -> tuple[float, float, float]:
        if not self._jumps:
            return (0.0, 0.0, 0.0)
        v = np.sum(np.array(list(self._jumps.values())), axis=0)
        return (float(v[0]), float(v[1]), float(v[2]))

    def localisation_offset(self) -> tuple[float, float, float]:
        """``(dx_m, dy_m, dyaw_rad)``: how far the reported pose is jumped from the odometry."""
        with self._lock:
            return self._jump_sum()

    def jump_localisation(self, dx_m: float, dy_m: float = 0.0, dyaw_rad: float = 0.0, *,
                          duration_s: float | None = None, source: str = "api") -> None:
        """The reported map pose jumps by ``(dx_m, dy_m, dyaw_rad)``; the true pose stays.
        Undone after ``duration_s`` (None: until :meth:`relocalise`)."""
        for name, value in (("dx_m", dx_m), ("dy_m", dy_m), ("dyaw_rad", dyaw_rad)):
            if not (_is_number(value) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if duration_s is not None:
            _require_positive("duration_s", duration_s)
        with self._lock:
            self._integrate(self.clock.now())
            self._jump_now(float(dx_m), float(dy_m), float(dyaw_rad), duration_s,
                           f"by ({dx_m:g}, {dy_m:g}) m, {dyaw_rad:g} rad", source)

    def _jump_now(self, dx_m: float, dy_m: float, dyaw_rad: float, duration_s: float | None,
                  detail: str, source: str) -> None:
        jid = next(self._jump_ids)
        self._jumps[jid] = (dx_m, dy_m, dyaw_rad)
        self._record("localisation_jump", detail, source)
        if duration_s is not None:
            def end() -> None:
                if self._jumps.pop(jid, None) is not None:
                    self._record("relocalised", f"end of the jump {detail}", source)

            self._schedule(self._t + duration_s, end)

    def relocalise(self, *, source: str = "api") -> None:
        """Undo every localisation jump in force (the reported pose is the odometry again)."""
        with self._lock:
            if self._jumps:
                self._jumps.clear()
                self._record("relocalised", "every localisation jump undone", source)

    def set_external_motion(self, active: bool) -> None:
        """Count the robot as driving (battery drain) while something other than the
        wheels moves it (the sim navigator)."""
        with self._lock:
            self._integrate(self.clock.now())
            self._external_motion = bool(active)

    # ------------------------------------------------------------------ devices
    @property
    def lamp_energised(self) -> bool:
        with self._lock:
            return self._lamp

    def set_lamp(self, on: bool) -> None:
        with self._lock:
            self._integrate(self.clock.now())
            on = bool(on) and not self._power_lost
            if on != self._lamp:
                self._lamp = on
                log.debug("sim: lamp %s at %.3f", "energised" if on else "off", self._t)

    @property
    def beacon_on(self) -> bool:
        with self._lock:
            return self._beacon

    def set_beacon(self, on: bool) -> None:
        with self._lock:
            self._integrate(self.clock.now())
            self._beacon = bool(on) and not self._power_lost

    @property
    def door_closed(self) -> bool:
        return self._inputs["door_closed"]

    @property
    def motion(self) -> bool:
        return self._inputs["motion"]

    @property
    def estop_pressed(self) -> bool:
        return self._inputs["estop_pressed"]

    def inputs(self) -> dict[str, bool]:
        with self._lock:
            return dict(self._inputs)

    def set_input(self, name: str, value: bool, *, source: str = "api") -> None:
        """Set a physical safety input (``door_closed``, ``motion``, ``estop_pressed``)."""
        if name not in SAFETY_INPUTS:
            raise ValueError(f"unknown safety input {name!r} (one of {', '.join(SAFETY_INPUTS)})")
        with self._lock:
            self._integrate(self.clock.now())
            self._set_input_now(name, value)
            self._record("input", f"{name} = {bool(value)}", source)

    def _set_input_now(self, name: str, value: bool) -> None:
        self._inputs[name] = bool(value)
        if name == "estop_pressed" and value:
            self._cmd = (0.0, 0.0)  # motor power is cut

    # ------------------------------------------------------------------ battery
    def battery_fraction(self) -> float:
        with self._lock:
            return self._energy_wh / self.battery.capacity_wh

    def battery_volts(self) -> float:
        b = self.battery
        return b.empty_v + (b.full_v - b.empty_v) * self.battery_fraction()

    @property
    def power_lost(self) -> bool:
        return self._power_lost

    def set_battery_fraction(self, fraction: float, *, source: str = "api") -> None:
        if not (_is_number(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        with self._lock:
            self._integrate(self.clock.now())
            self._set_battery_now(float(fraction), source)

    def _set_battery_now(self, fraction: float, source: str) -> None:
        self._energy_wh = self.battery.capacity_wh * fraction
        self._record("battery_set", f"battery at {fraction:.1%}", source)
        if fraction == 0.0:
            self._lose_power()
        elif self._power_lost:
            self._power_lost = False
            self._record("power_restored", f"battery at {fraction:.1%}", source)

    def _lose_power(self) -> None:
        if self._power_lost:
            return
        self._power_lost = True
        self._lamp = False
        self._beacon = False
        self._cmd = (0.0, 0.0)
        self._record("power_lost", "battery empty: lamp off, motors off, every device gone", "battery")

    # ------------------------------------------------------------------ links
    def link(self, role: str) -> LinkState:
        """Whether the device in ``role`` answers (OK), is silent or is unplugged."""
        if self._power_lost:
            return LinkState.UNPLUGGED
        entry = self._links.get(role)
        return LinkState.OK if entry is None else entry[0]

    def link_reason(self, role: str) -> str:
        if self._power_lost:
            return "power lost (battery empty)"
        entry = self._links.get(role)
        return "ok" if entry is None else entry[1]

    def silence(self, role: str, duration_s: float | None = None, *, source: str = "api") -> None:
        """The device in ``role`` stops answering (for ``duration_s``, else until restored)."""
        self._set_link(role, LinkState.SILENT, duration_s, source)

    def unplug(self, role: str, duration_s: float | None = None, *, source: str = "api") -> None:
        """The device in ``role`` goes away (plugged back in after ``duration_s``, if given)."""
        self._set_link(role, LinkState.UNPLUGGED, duration_s, source)

    def restore(self, role: str, *, source: str = "api") -> None:
        """The device in ``role`` answers again (plugged back in: safe state)."""
        self._check_role(role)
        with self._lock:
            self._integrate(self.clock.now())
            if self._links.pop(role, None) is not None:
                self._record("driver_restored", role, source)

    def _check_role(self, role: str) -> None:
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")

    def _set_link(self, role: str, state: LinkState, duration_s: float | None, source: str) -> None:
        self._check_role(role)
        if duration_s is not None and not (_is_number(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        with self._lock:
            self._integrate(self.clock.now())
            self._set_link_now(role, state, duration_s, source)

    def _set_link_now(self, role: str, state: LinkState, duration_s: float | None, source: str) -> None:
        token = next(self._link_tokens)
        what = "silent" if state is LinkState.SILENT else "unplugged"
        reason = f"device {what}" + (f" for {duration_s:g} s" if duration_s else "")
        self._links[role] = (state, reason, token)
        if role == "drive":
            self._cmd = (0.0, 0.0)  # controller watchdog / power gone
        elif role == "lamp" and state is LinkState.UNPLUGGED:
            self._lamp = False  # the relay drops out
        elif role == "beacon" and state is LinkState.UNPLUGGED:
            self._beacon = False
        self._record(f"driver_{'silent' if state is LinkState.SILENT else 'unplug'}", reason, source)
        if duration_s is not None:

            def end() -> None:
                entry = self._links.get(role)
                if entry is not None and entry[2] == token:
                    del self._links[role]
                    self._record("driver_restored", role, source)

            self._schedule(self._t + duration_s, end)

    # ------------------------------------------------------------------ obstacles
    def add_block(self, x_m: float, y_m: float, radius_m: float, name: str = "block", *, source: str = "api") -> None:
        """A disc obstacle appears (a later block with the same name replaces it)."""
        if not (_is_number(x_m) and _is_number(y_m)):
            raise ValueError(f"block position must be finite, got ({x_m!r}, {y_m!r})")
        _require_positive("radius_m", radius_m)
        with self._lock:
            self._integrate(self.clock.now())
            self._add_block_now(float(x_m), float(y_m), float(radius_m), name, source)

    def _add_block_now(self, x_m: float, y_m: float, radius_m: float, name: str, source: str) -> None:
        self._blocks[name] = (x_m, y_m, radius_m)
        self._ref = (0.0, 0.0, -math.inf)
        self._discs = np.array(list(self._blocks.values()), dtype=float).reshape(-1, 3)
        self._record("block", f"{name} at ({x_m:.3f}, {y_m:.3f}) r={radius_m:g} m", source)

    def remove_block(self, name: str | None = None, *, source: str = "api") -> None:
        """Remove one block by name, or every block."""
        with self._lock:
            self._integrate(self.clock.now())
            self._remove_block_now(name, source)

    def _remove_block_now(self, name: str | None, source: str) -> None:
        if name is None:
            self._blocks.clear()
        else:
            self._blocks.pop(name, None)
        self._discs = np.array(list(self._blocks.values()), dtype=float).reshape(-1, 3)
        self._stuck = None  # the way may be free now
        self._ref = (0.0, 0.0, -math.inf)
        self._record("unblock", name or "all", source)

    def blocks(self) -> dict[str, tuple[float, float, float]]:
        with self._lock:
            return dict(self._blocks)

    # ------------------------------------------------------------------ scenario
    def add_scenario(self, scenario: Scenario, *, t0_s: float | None = None) -> None:
        """Schedule a scenario's events; ``at_s`` counts from ``t0_s`` (default now)."""
        with self._lock:
            sid = next(self._scenario_ids)
            origin = self._t if t0_s is None else float(t0_s)
            for event in scenario.events:
                self._scenarios.append((sid, event))
                trig = event.trigger
                if trig.at_s is not None:
                    self._schedule(origin + trig.at_s, self._once(sid, event))
                elif trig.at_stop is not None:
                    self._stop_waiting.append(event)
                    if trig.at_stop in self._stops_seen:
                        self._arm_stop(sid, event)
                else:
                    self._phase_waiting.append(event)

    def _once(self, sid: int, event: Event) -> Callable[[], None]:
        def action() -> None:
            if (sid, event.index) in self._done:
                return
            self._done.add((sid, event.index))
            self._apply(event, f"{event.label} ({event.trigger.describe()})")

        return action

    def _sid_of(self, event: Event) -> int:
        for sid, ev in self._scenarios:
            if ev is event:
                return sid
        raise KeyError(event)

    def _arm_stop(self, sid: int, event: Event) -> None:
        trig = event.trigger
        if trig.on_dwell:
            self._dwell_waiting.append(event)
        elif trig.after_s is not None:
            self._schedule(self._t + trig.after_s, self._once(sid, event))
        else:
            self._once(sid, event)()

    def set_stops(self, stops_xy: ArrayLike) -> None:
        """Tell the world the mission's stops (visiting order), for events naming a stop."""
        stops = np.asarray(stops_xy, dtype=float)
        if stops.ndim != 2 or stops.shape[1] != 2 or not np.isfinite(stops).all():
            raise ValueError(f"stops_xy must be finite (N, 2) coordinates, got shape {stops.shape}")
        with self._lock:
            self._integrate(self.clock.now())
            self._stops_xy = stops.copy()
            waiting, self._stop_blocks = self._stop_blocks, []
            for event in waiting:
                self._apply(event, f"{event.label} (deferred until the stops were known)")

    def notify(
        self, *, stop_index: int | None = None, dwell_elapsed_s: float | None = None, phase: str | None = None,
        dwell_planned_s: float | None = None,
    ) -> None:
        """The mission's progress: the stop it is working on (0-based, visiting order;
        travelling to it or dwelling at it), the dwell delivered there so far and the
        dwell planned there (for ``at_dwell_frac`` triggers), and the phase it is in
        (free names, e.g. ``"preflight"``, ``"countdown"``, ``"dwell"``).
        Events triggered by progress fire now."""
        with self._lock:
            self._integrate(self.clock.now())
            if stop_index is not None:
                if isinstance(stop_index, bool) or not isinstance(stop_index, int) or stop_index < 0:
                    raise ValueError(f"stop_index must be an integer >= 0, got {stop_index!r}")
                self._stop_index = stop_index
                if stop_index not in self._stops_seen:
                    self._stops_seen.add(stop_index)
                    for event in [e for e in self._stop_waiting if e.trigger.at_stop == stop_index]:
                        self._stop_waiting.remove(event)
                        self._arm_stop(self._sid_of(event), event)
            if dwell_elapsed_s is not None and self._stop_index is not None:
                seen, planned = self._dwell_seen.get(self._stop_index, (0.0, None))
                self._dwell_seen[self._stop_index] = (
                    max(seen, float(dwell_elapsed_s)), planned if dwell_planned_s is None else float(dwell_planned_s))
                for event in list(self._dwell_waiting):
                    trig = event.trigger
                    if trig.at_stop != self._stop_index:
                        continue
                    due = trig.dwell_threshold_s(dwell_planned_s)
                    # a dry run lands its tick on the threshold: allow the clock's float rounding
                    if due is None or dwell_elapsed_s < due - _DWELL_EPS_S:
                        continue
                    if trig.at_dwell_frac is not None and not dwell_elapsed_s > 0:
                        continue  # a fraction of a dwell fires in the dwell, never on the way there
                    self._dwell_waiting.remove(event)
                    self._once(self._sid_of(event), event)()
            if phase is not None and phase != self._phase:
                if self._phase is not None:
                    count, longest = self._phase_seen.get(self._phase, (0, 0.0))
                    self._phase_seen[self._phase] = (count, max(longest, self._t - self._phase_since_s))
                count, longest = self._phase_seen.get(phase, (0, 0.0))
                self._phase_seen[phase] = (count + 1, longest)
                self._phase_since_s = self._t
                self._phase = phase
                self._phase_gen += 1
                gen = self._phase_gen
                for event in list(self._phase_waiting):
                    if event.trigger.at_phase != phase:
                        continue
                    sid = self._sid_of(event)
                    if (sid, event.index) in self._done:
                        continue
                    if event.trigger.after_s is None:
                        self._once(sid, event)()
                    else:
                        self._schedule(self._t + event.trigger.after_s, self._phase_action(sid, event, gen))

    def _phase_action(self, sid: int, event: Event, gen: int) -> Callable[[], None]:
        once = self._once(sid, event)

        def action() -> None:
            if self._phase_gen == gen:
                once()

        return action

    def pending(self) -> list[Event]:
        """Scenario events that have not fired (yet)."""
        with self._lock:
            return [ev for sid, ev in self._scenarios if (sid, ev.index) not in self._done]

    def dwell_triggers_s(self, stop_index: int, planned_s: float | None) -> list[float]:
        """Delivered dwell at visit position ``stop_index`` (planned ``planned_s``) at which
        a pending event fires: a dry run lands a tick there."""
        with self._lock:
            out = []
            for event in self._dwell_waiting:
                if event.trigger.at_stop == stop_index:
                    due = event.trigger.dwell_threshold_s(planned_s)
                    if due is not None:
                        out.append(due)
            return out

    def unfired(self) -> list[tuple[Event, str]]:
        """Scenario events that never took effect, each with the reason (what the run
        showed of its trigger): not fired yet, or fired on a stop the plan does not have."""
        with self._lock:
            out = []
            n_stops = None if self._stops_xy is None else len(self._stops_xy)
            for sid, ev in self._scenarios:
                key = (sid, ev.index)
                if key in self._no_effect:
                    out.append((ev, self._no_effect[key]))
                elif key not in self._done:
                    out.append((ev, self._why_not(ev, n_stops)))
            return out

    def _why_not(self, event: Event, n_stops: int | None) -> str:
        trig = event.trigger
        if trig.at_s is not None:
            return f"due at {trig.at_s:g} s, the world ended at {self._t - self.t0_s:.0f} s"
        if trig.at_stop is not None:
            k = trig.at_stop
            if k not in self._stops_seen:
                if n_stops is not None and k >= n_stops:
                    return f"the plan has {n_stops} stops (0..{n_stops - 1}), no stop {k}"
                return f"the mission never worked on stop {k}"
            if trig.on_dwell:
                seen, planned = self._dwell_seen.get(k, (0.0, None))
                due = trig.dwell_threshold_s(planned)
                if due is None:
                    return f"the mission never reported stop {k}'s planned dwell (at_dwell_frac needs it)"
                if planned is not None and due >= planned:
                    return (f"stop {k} has {planned:.1f} s of dwell planned, the trigger needs {due:.1f} s"
                            " (at_dwell_frac fires on any plan)")
                return f"stop {k}'s dwell never reached {due:.1f} s (at most {seen:.1f} s reported)"
            return f"stop {k} was left before {trig.after_s:g} s"
        phase = trig.at_phase
        count, longest = self._phase_seen.get(phase or "", (0, 0.0))
        if phase == self._phase:
            longest = max(longest, self._t - self._phase_since_s)
        if count == 0:
            phases = ", ".join(sorted(self._phase_seen)) or "none"
            return f"the mission never entered phase {phase!r} (phases seen: {phases})"
        return f"phase {phase!r} was entered {count} time(s), never for {trig.after_s:g} s (at most {longest:.1f} s)"

    def _apply(self, event: Event, source: str) -> None:
        kind = event.kind
        dur = event.duration_s
        if kind in ("door_open", "door_close", "motion", "motion_clear", "estop_press", "estop_release"):
            name, value = {
                "door_open": ("door_closed", False),
                "door_close": ("door_closed", True),
                "motion": ("motion", True),
                "motion_clear": ("motion", False),
                "estop_press": ("estop_pressed", True),
                "estop_release": ("estop_pressed", False),
            }[kind]
            self._set_input_now(name, value)
            self._record(kind, event.describe(), source)
            if dur is not None:
                undo = {"door_open": "door_close", "motion": "motion_clear", "estop_press": "estop_release"}[kind]

                def end() -> None:
                    self._set_input_now(name, not value)
                    self._record(undo, f"end of {event.label}", source)

                self._schedule(self._t + dur, end)
        elif kind == "block":
            if event.radius_m is None or event.name is None:
                raise RuntimeError("a block event without radius_m or name (the scenario loader requires them)")
            if event.stop is not None:
                if self._stops_xy is None:
                    self._stop_blocks.append(event)
                    self._record("block_deferred", f"{event.describe()}: waits for the mission's stops", source)
                    return
                if event.stop >= len(self._stops_xy):
                    self._record(
                        "block_skipped", f"{event.describe()}: the plan has {len(self._stops_xy)} stops", source
                    )
                    for sid, ev in self._scenarios:
                        if ev is event:
                            self._no_effect[(sid, event.index)] = (
                                f"names stop {event.stop}, the plan has {len(self._stops_xy)} stops")
                    log.warning(
                        "sim: %s names stop %d but the plan has %d", event.label, event.stop, len(self._stops_xy)
                    )
                    return
                x, y = (float(v) for v in self._stops_xy[event.stop])
            else:
                if event.x_m is None or event.y_m is None:
                    raise RuntimeError("a block event with neither stop nor x_m, y_m (the loader requires one)")
                x, y = event.x_m, event.y_m
            self._add_block_now(x, y, event.radius_m, event.name, source)
            if dur is not None:
                block_name = event.name
                self._schedule(self._t + dur, lambda: self._remove_block_now(block_name, f"end of {event.label}"))
        elif kind == "unblock":
            self._remove_block_now(event.name, source)
        elif kind in ("driver_silent", "driver_unplug"):
            if event.role is None:
                raise RuntimeError("a driver event without a role (the scenario loader requires it)")
            state = LinkState.SILENT if kind == "driver_silent" else LinkState.UNPLUGGED
            self._set_link_now(event.role, state, dur, source)
        elif kind == "battery_set":
            if event.fraction is None:
                raise RuntimeError("a battery_set event without a fraction (the scenario loader requires it)")
            self._set_battery_now(event.fraction, source)
        elif kind == "localisation_jump":
            self._jump_now(event.dx_m or 0.0, event.dy_m or 0.0, event.dyaw_rad or 0.0, dur, event.describe(), source)
        else:  # pragma: no cover - parse_scenario admits only the kinds above
            raise DriverError(f"sim: unknown event kind {kind!r}")

    def _record(self, kind: str, detail: str, source: str) -> None:
        self.fired.append(FiredEvent(self._t, kind, detail, source))
        log.info("sim t=%.3f: %s: %s (%s)", self._t, kind, detail, source)


# ----------------------------------------------------------------------------------
class _TableReader:
    """Typed reads from a config table with ``section.key`` one-line errors."""

    def __init__(self, settings: Mapping[str, Any], *, file: str | None, section: str) -> None:
        self.settings = settings
        self.file = file
        self.section = section
        self.used: set[str] = set()

    def err(self, key: str, reason: str) -> DriverConfigError:
        field = f"{self.section}.{key}"
        if key in self.settings:
            return DriverConfigError(reason, file=self.file, field=field, value=self.settings[key])
        return DriverConfigError(reason, file=self.file, field=field)

    def number(
        self, key: str, default: float | None, *, positive: bool = False, minimum: float | None = None,
        maximum: float | None = None
    ) -> float:
        self.used.add(key)
        if key not in self.settings:
            if default is None:
                raise self.err(key, "missing")
            return default
        value = self.settings[key]
        if not _is_number(value):
            raise self.err(key, "must be a finite number")
        if positive and not value > 0:
            raise self.err(key, "must be > 0")
        if minimum is not None and value < minimum:
            raise self.err(key, f"must be >= {minimum:g}")
        if maximum is not None and value > maximum:
            raise self.err(key, f"must be <= {maximum:g}")
        return float(value)

    def integer(self, key: str, default: int) -> int:
        self.used.add(key)
        value = self.settings.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.err(key, "must be an integer")
        return value

    def text(self, key: str) -> str | None:
        self.used.add(key)
        if key not in self.settings:
            return None
        value = self.settings[key]
        if not isinstance(value, str) or not value:
            raise self.err(key, "must be a non-empty string")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.settings) - self.used)
        if unknown:
            raise self.err(unknown[0], "unknown setting")


__all__ = (
    "BatterySpec",
    "FiredEvent",
    "LinkState",
    "Pose",
    "RobotSpec",
    "SAFETY_INPUTS",
    "SimWorld",
)
