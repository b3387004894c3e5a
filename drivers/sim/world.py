"""The simulated robot: the :class:`SimWorld`.

The world is a room polygon (map metres; its walls and holes are obstacles) with a
disc robot on two wheels, a lamp relay, a beacon, the safety inputs (door interlock,
motion sensor, e-stop), a battery and scripted events (:mod:`drivers.sim.scenario`). It
runs on the injected :class:`drivers.clock.SimClock`: :meth:`SimWorld.step` advances
the clock and integrates everything up to the new time; :meth:`SimWorld.sync` catches
the world up with a clock someone else advanced. Drivers never advance the clock; they
call ``sync`` before every read or command, so commands take effect from "now".
:meth:`SimWorld.next_wakeup` tells a dry run when the world next needs a step.

The world keeps the time, the event queue, the devices' state and the public API; its
parts are in their own modules: the robot's motion and odometry
(:mod:`drivers.sim.kinematics`), walls and blocks (:mod:`drivers.sim.obstacles`), the
battery (:mod:`drivers.sim.battery`), links going away and localisation jumps
(:mod:`drivers.sim.faults`) and the scenario player (:mod:`drivers.sim.player`). What
the sim drivers (:mod:`drivers.sim.devices`) do when a device is silent or unplugged is
in that module's doc.

``arrival_error_m``: the :class:`~drivers.sim.navigator.SimNavigator` stops at a random point
within this distance of each goal (uniform in the disc, seeded by ``seed``), as a real
robot stops anywhere within its arrival tolerance.

The world is thread-safe (one lock): a watchdog thread may switch the lamp off while
the control loop steps the world.

(This module is over 600 lines: the world's public API, some 55 methods that drivers,
navigator, runner and tests call, stays in one class, each method taking the lock and
catching up with the clock before it delegates to a part; ``from_settings`` is about 60.)
"""

from __future__ import annotations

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

from drivers.base import Odometry
from drivers.clock import SimClock
from drivers.errors import DriverConfigError
from drivers.registry import DRIVER_WORDS, ROLES
from drivers.settings import parse
from drivers.sim.battery import BatterySpec, Charge
from drivers.sim.checks import _is_number, _require_positive
from drivers.sim.faults import Jumps, Links, LinkState, check_role
from drivers.sim.kinematics import Body, Pose, RobotSpec, _wrap
from drivers.sim.obstacles import Obstacles
from drivers.sim.player import ScenarioPlayer
from drivers.sim.scenario import Event, Scenario, load_scenario
from drivers.sim.settings import STANDALONE, SimSettings

log = logging.getLogger(__name__)

#: Names of the safety inputs, as :meth:`SimWorld.set_input` takes them.
SAFETY_INPUTS: tuple[str, ...] = ("door_closed", "motion", "estop_pressed")

#: Events due within this much of now fire now (float sums of tick periods drift).
_TIME_EPS_S = 1e-9


def _or(value: float | None, key: str) -> float:
    """A ``[sim]`` key that defaults to another section's: its value, else the default
    of a world built from the table alone."""
    return STANDALONE[key] if value is None else value


@dataclass(frozen=True)
class FiredEvent:
    """A world event that happened: what, when (clock seconds) and why."""

    t_s: float
    kind: str
    detail: str
    source: str


def _start_pose(
    room: Polygon | MultiPolygon | None, robot: RobotSpec, start_pose: tuple[float, float, float] | None,
    obstacles: Obstacles,
) -> tuple[float, float, float]:
    """The robot's start pose, checked: with a room and no pose, a representative point
    of the room eroded by the robot's radius."""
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
        clearance = obstacles.clearance_at(x, y)
        if clearance < robot.radius_m:
            raise ValueError(
                f"start pose ({x:g}, {y:g}) is {clearance:.3f} m from a wall,"
                f" closer than the robot radius {robot.radius_m:g} m"
            )
    return x, y, yaw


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
        self._obstacles = Obstacles(room, robot.radius_m)
        pose = _start_pose(room, robot, start_pose, self._obstacles)
        self._body = Body(robot, self._obstacles, pose, noise_m_per_sqrt_m=wheel_noise_m_per_sqrt_m, seed=seed,
                          max_substep_s=max_substep_s)
        self._jumps = Jumps()
        self._external_motion = False
        # -- devices
        self._lamp = False
        self._beacon = False
        self._inputs = {"door_closed": True, "motion": False, "estop_pressed": False}
        self._charge = Charge(battery, battery_fraction)
        self._links = Links()
        #: Seconds the lamp was energised, and of those, seconds while the robot moved.
        self.lamp_on_s = 0.0
        self.lamp_on_moving_s = 0.0
        # -- events
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self.fired: list[FiredEvent] = []
        self._player = ScenarioPlayer(self)
        if scenario is not None:
            self.add_scenario(scenario, t0_s=scenario_t0_s)
        self.sync()

    # ------------------------------------------------------------------ settings
    @classmethod
    def from_settings(
        cls,
        clock: SimClock,
        room: Polygon | MultiPolygon | None,
        settings: Mapping[str, Any] | SimSettings,
        *,
        file: str | None = None,
        section: str = "sim",
        scenario: Scenario | None = None,
    ) -> SimWorld:
        """Build a world from a config table (e.g. a mission's ``[sim]``); every bad
        key or value raises a one-line :class:`DriverConfigError` naming
        ``section.key``. ``scenario`` (a path, relative to ``file``'s folder) loads a
        scenario file unless one is passed in."""
        s = settings if isinstance(settings, SimSettings) else parse(
            SimSettings, settings, error=DriverConfigError, file=file, prefix=section, words=DRIVER_WORDS
        )
        robot = RobotSpec(
            radius_m=_or(s.robot_radius_m, "robot_radius_m"), wheel_base_m=s.wheel_base_m,
            max_wheel_speed_mps=s.max_wheel_speed_mps, wheel_accel_mps2=s.wheel_accel_mps2,
        )
        battery = BatterySpec(
            capacity_wh=_or(s.battery_capacity_wh, "battery_capacity_wh"), idle_w=s.battery_idle_w,
            drive_w=s.battery_drive_w, lamp_w=s.battery_lamp_w, full_v=s.battery_full_v, empty_v=s.battery_empty_v,
        )
        start = None
        if s.start_x_m is not None or s.start_y_m is not None or s.start_yaw_rad is not None:
            # the pose is a pair (a dry run fills both from start.pose)
            if s.start_x_m is None or s.start_y_m is None:
                key = "start_x_m" if s.start_x_m is None else "start_y_m"
                raise DriverConfigError("missing", file=file, field=f"{section}.{key}")
            start = (s.start_x_m, s.start_y_m, 0.0 if s.start_yaw_rad is None else s.start_yaw_rad)
        scenario_path = s.scenario
        if scenario is None and scenario_path is not None:
            base = Path(file).parent if file is not None else Path.cwd()
            scenario = load_scenario(base / scenario_path)
        try:
            return cls(
                clock,
                room,
                start_pose=start,
                robot=robot,
                battery=battery,
                battery_fraction=s.battery_fraction,
                wheel_noise_m_per_sqrt_m=s.wheel_noise_m_per_sqrt_m,
                seed=s.seed,
                scenario=scenario,
                arrival_error_m=_or(s.arrival_error_m, "arrival_error_m"),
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

    def next_wakeup(
        self, *, poll_period_s: float, stop_index: int | None = None, dwell_planned_s: float | None = None,
        dwell_delivered_s: float = 0.0,
    ) -> float | None:
        """Clock time a dry run should step the world to next, or None (nothing due):
        the next scheduled world event (:meth:`next_event_s`); ``poll_period_s`` from now
        while a device is silent or gone (step at the control period, as a robot would
        poll, so its fault shows after the same number of periods); and, while the
        mission dwells at visit position ``stop_index`` with ``dwell_delivered_s`` of
        ``dwell_planned_s`` delivered, the time its dwell reaches a pending event's
        trigger (:meth:`dwell_triggers_s`)."""
        with self._lock:
            times = []
            if self._heap:
                times.append(self._heap[0][0])
            now = self.clock.now()
            if any(self.link(role) is not LinkState.OK for role in ROLES):
                times.append(now + poll_period_s)
            if stop_index is not None:
                for due_s in self._player.dwell_triggers_s(stop_index, dwell_planned_s):
                    if due_s > dwell_delivered_s:
                        times.append(now + due_s - dwell_delivered_s)
            return min(times) if times else None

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
        moving_s = self._body.advance(dt)
        drive_s = dt if self._external_motion else moving_s
        if self._lamp:
            self.lamp_on_s += dt
            self.lamp_on_moving_s += drive_s
        if self._charge.drain(dt, drive_s, self._lamp):
            self._lose_power()

    # ------------------------------------------------------------------ collisions
    @property
    def blocked(self) -> bool:
        """True while a commanded translation is refused by an obstacle."""
        return self._body.blocked

    @property
    def collisions(self) -> int:
        """Number of times the robot ran into something."""
        return self._body.collisions

    @property
    def blocked_by(self) -> str | None:
        """What it ran into last (``"wall"`` or a block's name), if anything."""
        return self._body.blocked_by

    @property
    def distance_m(self) -> float:
        """True distance travelled (m)."""
        return self._body.distance_m

    def clearance(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Distance from each point (M, 2) to the nearest wall or block surface.

        Exact up to ``robot.radius_m`` plus a margin; larger values may be capped at it.
        """
        with self._lock:
            return self._obstacles.clearance(points_xy)

    def mark_blocked(self, x_m: float, y_m: float) -> str:
        """Record a contact at (x, y) by motion the world does not integrate itself (the
        sim navigator's); returns what was hit."""
        with self._lock:
            what = self._obstacles.nearest(x_m, y_m)
            self._body.mark_blocked(what)
            return what

    def nearest_obstacle(self, x_m: float, y_m: float) -> str:
        """``"wall"`` or ``"block 'name'"``: what is closest to a point."""
        with self._lock:
            return self._obstacles.nearest(x_m, y_m)

    # ------------------------------------------------------------------ robot
    def pose(self) -> Pose:
        """The robot's true pose (yaw wrapped to [-pi, pi])."""
        with self._lock:
            b = self._body
            return Pose(b.x, b.y, _wrap(b.yaw))

    def odometry(self) -> Odometry:
        """The odometry the drive's encoders give (noisy when noise is configured), the
        robot's reported map pose: localisation jumps in force included."""
        with self._lock:
            return self._body.odometry(self._t, self._jumps.offset())

    def encoder_travel_m(self) -> tuple[float, float]:
        with self._lock:
            enc = self._body.enc_m
            return (enc[0], enc[1])

    def wheel_speeds(self) -> tuple[float, float]:
        """The wheels' actual speeds (m/s) now."""
        with self._lock:
            return self._body.wheel

    def commanded_wheels(self) -> tuple[float, float]:
        with self._lock:
            return self._body.cmd

    def command_wheels(self, left_mps: float, right_mps: float) -> None:
        """What the motor controller is told; ignored while the e-stop is pressed or
        the power is off."""
        with self._lock:
            self._integrate(self.clock.now())
            if self._inputs["estop_pressed"] or self._charge.power_lost:
                self._body.cmd = (0.0, 0.0)
                return
            self._body.command(left_mps, right_mps)

    def teleport(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot at a pose (no collision check); odometry moves with it, keeping
        its accumulated error. Used by the :class:`~drivers.sim.navigator.SimNavigator`."""
        with self._lock:
            self._integrate(self.clock.now())
            self._body.teleport(x_m, y_m, yaw_rad)

    def set_external_motion(self, active: bool) -> None:
        """Count the robot as driving (battery drain) while something other than the
        wheels moves it (the sim navigator)."""
        with self._lock:
            self._integrate(self.clock.now())
            self._external_motion = bool(active)

    # ------------------------------------------------------------------ localisation
    def localisation_offset(self) -> tuple[float, float, float]:
        """``(dx_m, dy_m, dyaw_rad)``: how far the reported pose is jumped from the odometry."""
        with self._lock:
            return self._jumps.offset()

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
        jid = self._jumps.add(dx_m, dy_m, dyaw_rad)
        self._record("localisation_jump", detail, source)
        if duration_s is not None:
            def end() -> None:
                if self._jumps.end(jid):
                    self._record("relocalised", f"end of the jump {detail}", source)

            self._schedule(self._t + duration_s, end)

    def relocalise(self, *, source: str = "api") -> None:
        """Undo every localisation jump in force (the reported pose is the odometry again)."""
        with self._lock:
            if self._jumps.clear():
                self._record("relocalised", "every localisation jump undone", source)

    # ------------------------------------------------------------------ devices
    @property
    def lamp_energised(self) -> bool:
        with self._lock:
            return self._lamp

    def set_lamp(self, on: bool) -> None:
        with self._lock:
            self._integrate(self.clock.now())
            on = bool(on) and not self._charge.power_lost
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
            self._beacon = bool(on) and not self._charge.power_lost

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
            self._body.cmd = (0.0, 0.0)  # motor power is cut

    # ------------------------------------------------------------------ battery
    def battery_fraction(self) -> float:
        with self._lock:
            return self._charge.fraction()

    def battery_volts(self) -> float:
        with self._lock:
            return self._charge.volts()

    @property
    def power_lost(self) -> bool:
        return self._charge.power_lost

    def set_battery_fraction(self, fraction: float, *, source: str = "api") -> None:
        if not (_is_number(fraction) and 0.0 <= fraction <= 1.0):
            raise ValueError(f"fraction must be in [0, 1], got {fraction!r}")
        with self._lock:
            self._integrate(self.clock.now())
            self._set_battery_now(float(fraction), source)

    def _set_battery_now(self, fraction: float, source: str) -> None:
        self._charge.set_fraction(fraction)
        self._record("battery_set", f"battery at {fraction:.1%}", source)
        if fraction == 0.0:
            self._lose_power()
        elif self._charge.power_lost:
            self._charge.power_lost = False
            self._record("power_restored", f"battery at {fraction:.1%}", source)

    def _lose_power(self) -> None:
        if self._charge.power_lost:
            return
        self._charge.power_lost = True
        self._lamp = False
        self._beacon = False
        self._body.cmd = (0.0, 0.0)
        self._record("power_lost", "battery empty: lamp off, motors off, every device gone", "battery")

    # ------------------------------------------------------------------ links
    def link(self, role: str) -> LinkState:
        """Whether the device in ``role`` answers (OK), is silent or is unplugged."""
        if self._charge.power_lost:
            return LinkState.UNPLUGGED
        return self._links.state(role)

    def link_reason(self, role: str) -> str:
        if self._charge.power_lost:
            return "power lost (battery empty)"
        return self._links.reason(role)

    def silence(self, role: str, duration_s: float | None = None, *, source: str = "api") -> None:
        """The device in ``role`` stops answering (for ``duration_s``, else until restored)."""
        self._set_link(role, LinkState.SILENT, duration_s, source)

    def unplug(self, role: str, duration_s: float | None = None, *, source: str = "api") -> None:
        """The device in ``role`` goes away (plugged back in after ``duration_s``, if given)."""
        self._set_link(role, LinkState.UNPLUGGED, duration_s, source)

    def restore(self, role: str, *, source: str = "api") -> None:
        """The device in ``role`` answers again (plugged back in: safe state)."""
        check_role(role)
        with self._lock:
            self._integrate(self.clock.now())
            if self._links.restore(role):
                self._record("driver_restored", role, source)

    def _set_link(self, role: str, state: LinkState, duration_s: float | None, source: str) -> None:
        check_role(role)
        if duration_s is not None and not (_is_number(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        with self._lock:
            self._integrate(self.clock.now())
            self._set_link_now(role, state, duration_s, source)

    def _set_link_now(self, role: str, state: LinkState, duration_s: float | None, source: str) -> None:
        token, reason = self._links.take_down(role, state, duration_s)
        if role == "drive":
            self._body.cmd = (0.0, 0.0)  # controller watchdog / power gone
        elif role == "lamp" and state is LinkState.UNPLUGGED:
            self._lamp = False  # the relay drops out
        elif role == "beacon" and state is LinkState.UNPLUGGED:
            self._beacon = False
        self._record(f"driver_{'silent' if state is LinkState.SILENT else 'unplug'}", reason, source)
        if duration_s is not None:

            def end() -> None:
                if self._links.end(role, token):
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
        self._obstacles.add_block(x_m, y_m, radius_m, name)
        self._record("block", f"{name} at ({x_m:.3f}, {y_m:.3f}) r={radius_m:g} m", source)

    def remove_block(self, name: str | None = None, *, source: str = "api") -> None:
        """Remove one block by name, or every block."""
        with self._lock:
            self._integrate(self.clock.now())
            self._remove_block_now(name, source)

    def _remove_block_now(self, name: str | None, source: str) -> None:
        self._obstacles.remove_block(name)
        self._body.unstick()  # the way may be free now
        self._record("unblock", name or "all", source)

    def blocks(self) -> dict[str, tuple[float, float, float]]:
        with self._lock:
            return self._obstacles.blocks()

    # ------------------------------------------------------------------ scenario
    def add_scenario(self, scenario: Scenario, *, t0_s: float | None = None) -> None:
        """Schedule a scenario's events; ``at_s`` counts from ``t0_s`` (default now)."""
        with self._lock:
            self._player.add(scenario, t0_s)

    def set_stops(self, stops_xy: ArrayLike) -> None:
        """Tell the world the mission's stops (visiting order), for events naming a stop."""
        stops = np.asarray(stops_xy, dtype=float)
        if stops.ndim != 2 or stops.shape[1] != 2 or not np.isfinite(stops).all():
            raise ValueError(f"stops_xy must be finite (N, 2) coordinates, got shape {stops.shape}")
        with self._lock:
            self._integrate(self.clock.now())
            self._player.set_stops(stops)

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
            self._player.notify(stop_index, dwell_elapsed_s, phase, dwell_planned_s)

    def pending(self) -> list[Event]:
        """Scenario events that have not fired (yet)."""
        with self._lock:
            return self._player.pending()

    def dwell_triggers_s(self, stop_index: int, planned_s: float | None) -> list[float]:
        """Delivered dwell at visit position ``stop_index`` (planned ``planned_s``) at which
        a pending event fires: a dry run lands a tick there."""
        with self._lock:
            return self._player.dwell_triggers_s(stop_index, planned_s)

    def unfired(self) -> list[tuple[Event, str]]:
        """Scenario events that never took effect, each with the reason (what the run
        showed of its trigger): not fired yet, or fired on a stop the plan does not have."""
        with self._lock:
            return self._player.unfired()

    def _record(self, kind: str, detail: str, source: str) -> None:
        self.fired.append(FiredEvent(self._t, kind, detail, source))
        log.info("sim t=%.3f: %s: %s (%s)", self._t, kind, detail, source)


__all__ = (
    "BatterySpec",
    "FiredEvent",
    "LinkState",
    "Pose",
    "RobotSpec",
    "SAFETY_INPUTS",
    "SimWorld",
)
