"""The sim navigator: drives the sim robot to a goal along a given path by placing it.

:class:`SimNavigator` moves the sim robot along the path at a set speed by placing it
(teleporting kinematics, for fast dry runs at any update rate); it fails when the
robot's footprint would touch a wall or a block, when the e-stop is pressed, or when
the drive is gone. Like a real robot it does not stop exactly on the goal: it ends at a
random point within ``arrival_error_m`` of it (uniform in the disc, drawn from a
generator seeded by the world's ``seed`` and the goal, so a dry run is reproducible), on a
last short straight step from the goal that keeps the footprint clear of walls and blocks (a point
whose step would touch is redrawn, up to :data:`ARRIVAL_DRAWS` times, else the goal
itself). When it sets off it re-localises the sim robot (undoes localisation jumps).

It works on the :class:`~drivers.sim.world.SimWorld` directly, not through the drive
driver; the mission uses it in a dry run, and :class:`~drivers.navigator.DiffDriveNavigator`
(pure pursuit on odometry) on the robot.
"""

from __future__ import annotations

import logging
import math
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.base import Navigator, NavState, NavStatus, Odometry
from drivers.navigator import _DUPLICATE_M, _as_path, _dedupe, _wrap
from drivers.sim.faults import LinkState
from drivers.sim.world import SimWorld

log = logging.getLogger(__name__)

#: Draws of the sim navigator's arrival point before it settles for the goal itself.
ARRIVAL_DRAWS = 16
#: Spacing (m) of the clearance check along the last step to the arrival point.
_ARRIVAL_STEP_M = 0.01


class SimNavigator(Navigator):
    """Moves the sim robot along the path at ``speed_mps`` (turning in place at
    ``turn_rate_radps`` at vertices, instantly when None) by placing it where it would
    be now; checks the swept footprint every ``sample_m`` against walls and blocks."""

    def __init__(
        self,
        world: SimWorld,
        *,
        speed_mps: float = 0.3,
        turn_rate_radps: float | None = 1.0,
        sample_m: float = 0.05,
        arrival_error_m: float | None = None,
        seed: int | None = None,
    ) -> None:
        for name, value in (("speed_mps", speed_mps), ("sample_m", sample_m)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if arrival_error_m is None:
            arrival_error_m = world.arrival_error_m
        if not (isinstance(arrival_error_m, (int, float)) and math.isfinite(arrival_error_m) and arrival_error_m >= 0):
            raise ValueError(f"arrival_error_m must be a number >= 0, got {arrival_error_m!r}")
        self.arrival_error_m = float(arrival_error_m)
        self.seed = int(world.seed if seed is None else seed)
        #: Offset (dx, dy) of the last arrival point from its goal.
        self.last_arrival_offset: tuple[float, float] = (0.0, 0.0)
        if turn_rate_radps is not None and not (math.isfinite(turn_rate_radps) and turn_rate_radps > 0):
            raise ValueError(f"turn_rate_radps must be a positive number or None, got {turn_rate_radps!r}")
        self.world = world
        self.clock = world.clock
        self.speed_mps = float(speed_mps)
        self.turn_rate_radps = turn_rate_radps
        self.sample_m = float(sample_m)
        self._status = NavStatus(NavState.IDLE)
        self._knots: NDArray[np.float64] | None = None

    @property
    def status(self) -> NavStatus:
        return self._status

    def _pose(self) -> Odometry:
        p = self.world.pose()
        return Odometry(p.x_m, p.y_m, p.yaw_rad, 0.0, 0.0, self.clock.now())

    def start(self, path_xy: ArrayLike, *, goal_heading_rad: float | None = None) -> None:
        pts = _as_path(path_xy)
        if goal_heading_rad is not None and not math.isfinite(goal_heading_rad):
            raise ValueError(f"goal_heading_rad must be finite, got {goal_heading_rad!r}")
        self.world.sync()
        jumped = any(v != 0.0 for v in self.world.localisation_offset())
        self.world.relocalise(source="sim navigator set off")
        p = self.world.pose()
        if jumped:
            pts = self._from_true_pose(pts, (p.x_m, p.y_m))
        pts = _dedupe(np.vstack([[p.x_m, p.y_m], pts]))
        end = self._arrival_point(pts[-1])
        if end is not None:
            pts = np.vstack([pts, end[None]])
        # knots: t, x, y, yaw (unwrapped); rotation knots keep the position
        t, yaw = 0.0, p.yaw_rad
        knots = [(t, p.x_m, p.y_m, yaw)]
        turn = self.turn_rate_radps

        def rotate_to(heading: float) -> None:
            nonlocal t, yaw
            delta = _wrap(heading - yaw)
            if abs(delta) > 1e-12:
                t += abs(delta) / turn if turn is not None else 0.0
                yaw += delta
                knots.append((t, knots[-1][1], knots[-1][2], yaw))

        for a, b in pairwise(pts):
            rotate_to(math.atan2(b[1] - a[1], b[0] - a[0]))
            t += math.hypot(*(b - a)) / self.speed_mps
            knots.append((t, float(b[0]), float(b[1]), yaw))
        if goal_heading_rad is not None:
            rotate_to(goal_heading_rad)
        self._knots = np.array(knots)
        seg = np.hypot(np.diff(self._knots[:, 1]), np.diff(self._knots[:, 2]))
        self._s = np.concatenate([[0.0], np.cumsum(seg)])
        self._t0 = self.clock.now()
        self._done_t = 0.0
        self.world.set_external_motion(True)
        self._status = NavStatus(NavState.RUNNING, "started", float(self._s[-1]), self._pose())
        log.info("sim navigator: start, %.2f m, %.1f s", self._s[-1], t)

    def _from_true_pose(self, pts: NDArray[np.float64], here: tuple[float, float]) -> NDArray[np.float64]:
        """The path was planned from a jumped (wrong) pose; the robot, re-localised, is at
        ``here``: join the path at its first point reachable from here by a straight step
        clear of walls and blocks (else keep it whole)."""
        radius = self.world.robot.radius_m
        start = np.asarray(here, dtype=np.float64)
        for k in range(1, len(pts)):
            n = max(2, int(math.ceil(float(np.hypot(*(pts[k] - start))) / _ARRIVAL_STEP_M)) + 1)
            step = start[None] + np.linspace(0.0, 1.0, n)[:, None] * (pts[k] - start)[None]
            if float(self.world.clearance(step).min()) >= radius:
                return pts[k:]
        return pts

    def _arrival_point(self, goal: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Where the robot really stops: uniform in the disc of ``arrival_error_m``
        around ``goal``, reached from it by a straight step clear of walls and blocks
        (None: the goal itself)."""
        self.last_arrival_offset = (0.0, 0.0)
        r_max = self.arrival_error_m
        if r_max <= 0:
            return None
        radius = self.world.robot.radius_m
        if float(self.world.clearance([goal])[0]) < radius:
            return None  # the goal itself touches: no step from it that could not
        # drawn from the seed and the goal (to the micrometre), not from a stream: the
        # same goal gets the same arrival point however many legs (interruptions,
        # retries, a resumed run) came before, so a dry run is reproducible
        key = [int(round(float(v) * 1e6)) % 2**32 for v in goal]
        rng = np.random.default_rng([self.seed % 2**32, 0x5A11, *key])
        for _ in range(ARRIVAL_DRAWS):
            u, theta = rng.random(2)
            r = r_max * math.sqrt(float(u))
            if r <= _DUPLICATE_M:
                return None
            off = np.array([r * math.cos(2 * math.pi * theta), r * math.sin(2 * math.pi * theta)])
            n = max(2, int(math.ceil(r / _ARRIVAL_STEP_M)) + 1)
            step = goal[None] + np.linspace(0.0, 1.0, n)[:, None] * off[None]
            if float(self.world.clearance(step).min()) >= radius:
                self.last_arrival_offset = (float(off[0]), float(off[1]))
                arrival: NDArray[np.float64] = goal + off
                return arrival
        log.debug("sim navigator: no clear arrival point within %.3f m of (%.2f, %.2f)", r_max, *goal)
        return None

    def cancel(self) -> None:
        if self._status.state is NavState.RUNNING:
            self.world.set_external_motion(False)
            self._status = NavStatus(NavState.IDLE, "cancelled", self._status.remaining_m, self._pose())

    def _at(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        if self._knots is None:
            raise RuntimeError("no trajectory (start() makes one)")
        k = self._knots
        return (
            np.interp(t, k[:, 0], k[:, 1]), np.interp(t, k[:, 0], k[:, 2]), np.interp(t, k[:, 0], k[:, 3]),
            np.interp(t, k[:, 0], self._s)
        )

    def update(self) -> NavStatus:
        if self._status.state is not NavState.RUNNING or self._knots is None:
            return self._status
        world = self.world
        world.sync()
        if world.link("drive") is not LinkState.OK:
            return self._fail(f"drive {world.link('drive').value}: {world.link_reason('drive')}")
        if world.estop_pressed:
            return self._fail("drive fault: e-stop pressed (motor power cut)")
        t_end = float(self._knots[-1, 0])
        t_now = min(self.clock.now() - self._t0, t_end)
        t_prev = self._done_t
        if t_now > t_prev:
            dt_sample = self.sample_m / self.speed_mps
            ts = np.append(np.arange(t_prev + dt_sample, t_now, dt_sample), t_now)
            xs, ys, yaws, ss = self._at(ts)
            here = world.pose()
            clear = world.clearance(np.column_stack([np.r_[here.x_m, xs], np.r_[here.y_m, ys]]))
            radius = world.robot.radius_m
            # the first sample that would touch, moving closer (backing out of an overlap is fine)
            touching = np.flatnonzero((clear[1:] < radius) & (clear[1:] < clear[:-1]))
            bad = int(touching[0]) if len(touching) else None
            if bad is not None:
                # bisect in time between the last free sample and the first touching one
                lo = float(ts[bad - 1]) if bad > 0 else t_prev
                hi = float(ts[bad])
                for _ in range(8):
                    mid = 0.5 * (lo + hi)
                    mx, my, _, _ = self._at(np.array([mid]))
                    if float(world.clearance([[mx[0], my[0]]])[0]) >= radius:
                        lo = mid
                    else:
                        hi = mid
                if lo > t_prev:
                    fx, fy, fyaw, _ = self._at(np.array([lo]))
                    world.teleport(float(fx[0]), float(fy[0]), float(fyaw[0]))
                    self._done_t = lo
                what = world.mark_blocked(float(xs[bad]), float(ys[bad]))
                return self._fail(f"path blocked at ({xs[bad]:.2f}, {ys[bad]:.2f}) by {what}")
            world.teleport(float(xs[-1]), float(ys[-1]), float(yaws[-1]))
            self._done_t = t_now
            remaining = float(self._s[-1] - ss[-1])
        else:
            remaining = self._status.remaining_m
        if t_now >= t_end:
            world.set_external_motion(False)
            self._status = NavStatus(NavState.SUCCEEDED, "arrived", 0.0, self._pose())
            return self._status
        self._status = NavStatus(NavState.RUNNING, "driving", remaining, self._pose())
        return self._status

    def _fail(self, reason: str) -> NavStatus:
        self.world.set_external_motion(False)
        self._status = NavStatus(NavState.FAILED, reason, self._status.remaining_m, self._pose())
        log.warning("sim navigator: failed: %s", reason)
        return self._status
