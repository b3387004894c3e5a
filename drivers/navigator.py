"""Navigators: drive to a goal along a given path.

:class:`DiffDriveNavigator` works over any :class:`~drivers.base.DriveBase` with pure
pursuit on odometry. The path (map metres) is a polyline; a vertex where the heading
has turned by more than ``corner_angle_rad`` since the last corner is a *corner*
(accumulated, so a chain of small turns round a rounded wall corner counts too).
Between corners the robot steers with the pure-pursuit curvature
``kappa = 2 sin(alpha) / d`` towards the point ``lookahead_m`` ahead of its projection
on the path; near a corner that point lies on the extension of the segment into the
corner, so the robot runs along the segment's line into it instead of cutting across
(the walls are on the inside of corners). Speed is limited by ``max_speed_mps``, by
``max_turn_radps / |kappa|``, by the heading error, and by a braking profile
``v^2 = 2 a s`` to a stop at the next corner; a corner is passed within
``corner_tolerance_m`` (or once the robot is beyond it along its segment), and there the
robot turns in place onto the next segment (to within ``rotate_exit_rad``). It also
turns in place at the start, and whenever the lookahead point is more than
``rotate_threshold_rad`` off its heading. Commands are rate-limited by ``accel_mps2``
and ``turn_accel_radps2``. It arrives when within ``arrival_tolerance_m`` of the goal
(then, if a goal heading is given, turns in place to within ``heading_tolerance_rad``)
and stops the motors. Tracking error on the HRI-lab routes is under 2 cm, so a route
planned for the footprint plus 2 cm clears the walls.

It fails, stopping the motors, with a reason when:

* the goal got no closer by ``progress_min_m`` (heading: ``progress_min_rad``) for
  ``progress_timeout_s`` ("no progress ...");
* it commanded motion but odometry moved less than ``stall_min_m`` and turned less
  than ``stall_min_rad`` for ``stall_timeout_s`` ("stalled ...": a blocked path, a
  stuck wheel);
* the drive's health is not OK or a command raised ("drive ...").

Odometry is mapped into the map frame by a fixed transform, identity unless
:meth:`DiffDriveNavigator.localise` sets it. All time comes from the injected clock;
:meth:`update` never blocks.

The dry run's navigator, which places the sim robot instead of driving it, is
:class:`drivers.sim.navigator.SimNavigator`.
"""

from __future__ import annotations

import bisect
import logging
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.base import DriveBase, Navigator, NavState, NavStatus, Odometry
from drivers.clock import Clock
from drivers.errors import DriverError
from drivers.pursuit import PursuitSettings as PursuitSettings  # re-exported: the settings of DiffDriveNavigator

log = logging.getLogger(__name__)

_DUPLICATE_M = 1e-6


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def _as_path(path_xy: ArrayLike) -> NDArray[np.float64]:
    try:
        pts = np.asarray(path_xy, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"path_xy must be (N, 2) coordinates: {err}") from err
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise ValueError(f"path_xy must be (N, 2) coordinates with N >= 1, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("path_xy has non-finite coordinates")
    return pts


def _dedupe(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.hypot(*(pts[1:] - pts[:-1]).T) > _DUPLICATE_M
    return pts[keep]


# ----------------------------------------------------------------------------------
class DiffDriveNavigator(Navigator):
    """Pure pursuit on odometry over any differential-drive base (see the module doc)."""

    def __init__(self, drive: DriveBase, clock: Clock | None = None, settings: PursuitSettings | None = None) -> None:
        self.drive = drive
        self.clock = clock if clock is not None else drive.clock
        self.settings = settings if settings is not None else PursuitSettings()
        self._tf = (0.0, 0.0, 0.0)  # map <- odom: x, y, yaw
        self._status = NavStatus(NavState.IDLE)
        self._path: NDArray[np.float64] | None = None

    # -- frames -----------------------------------------------------------------
    def localise(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Declare the robot's map pose now; odometry is mapped into the map frame by the
        transform this sets."""
        odo = self.drive.odometry()
        tyaw = yaw_rad - odo.yaw_rad
        c, s = math.cos(tyaw), math.sin(tyaw)
        self._tf = (x_m - (c * odo.x_m - s * odo.y_m), y_m - (s * odo.x_m + c * odo.y_m), tyaw)

    def pose(self) -> Odometry:
        """The robot's pose in the map frame, from the drive's odometry."""
        odo = self.drive.odometry()
        tx, ty, tyaw = self._tf
        if tx == 0.0 and ty == 0.0 and tyaw == 0.0:
            return odo
        c, s = math.cos(tyaw), math.sin(tyaw)
        return Odometry(
            x_m=tx + c * odo.x_m - s * odo.y_m,
            y_m=ty + s * odo.x_m + c * odo.y_m,
            yaw_rad=_wrap(odo.yaw_rad + tyaw),
            v_mps=odo.v_mps,
            w_radps=odo.w_radps,
            t_s=odo.t_s,
        )

    @property
    def status(self) -> NavStatus:
        return self._status

    # -- Navigator ----------------------------------------------------------------
    def start(self, path_xy: ArrayLike, *, goal_heading_rad: float | None = None) -> None:
        """Start driving along ``path_xy`` (N, 2) to its last point. The robot's position
        is prepended when it is farther than the arrival tolerance from the first point."""
        pts = _as_path(path_xy)
        if goal_heading_rad is not None and not math.isfinite(goal_heading_rad):
            raise ValueError(f"goal_heading_rad must be finite, got {goal_heading_rad!r}")
        st = self.settings
        if st.poll_drive:
            self.drive.poll()
        pose = self.pose()
        here = np.array([[pose.x_m, pose.y_m]])
        if math.hypot(pts[0, 0] - pose.x_m, pts[0, 1] - pose.y_m) > st.arrival_tolerance_m:
            pts = np.vstack([here, pts])
        pts = _dedupe(pts)
        if len(pts) == 1:
            pts = np.vstack([here, pts]) if math.hypot(*(pts[0] - here[0])) > _DUPLICATE_M else np.vstack([pts, pts])
        self._path = pts
        seg = pts[1:] - pts[:-1]
        self._seg = seg
        self._len = np.hypot(seg[:, 0], seg[:, 1])
        self._len2 = np.maximum(self._len**2, 1e-18)
        self._cum = np.concatenate([[0.0], np.cumsum(self._len)])
        heading = np.arctan2(seg[:, 1], seg[:, 0])
        n = len(pts)
        # corners: where the heading has turned by more than corner_angle_rad since the
        # last corner (accumulated, so a chain of small turns round an arc counts too)
        corners: list[int] = []
        ref = float(heading[0])
        for i in range(1, n - 1):
            if abs(_wrap(float(heading[i]) - ref)) > st.corner_angle_rad:
                corners.append(i)
                ref = float(heading[i])
        corners.append(n - 1)
        self._at_corner = True  # face the first segment in place before driving
        self._corners = corners
        self._pts = [(float(a), float(b)) for a, b in pts]
        self._segs = [(float(a), float(b)) for a, b in seg]
        self._len2 = [float(v) for v in self._len2]
        self._lenl = [float(v) for v in self._len]
        self._cuml = [float(v) for v in self._cum]
        self._ci = 0
        self._segi = 0
        self._goal_heading = goal_heading_rad
        self._aligning = False
        self._rotating = False
        self._v = 0.0
        self._w = 0.0
        now = self.clock.now()
        self._last_t = now
        self._best = math.inf
        self._best_t = now
        self._stall_ref = (pose.x_m, pose.y_m, pose.yaw_rad, now)
        self._status = NavStatus(NavState.RUNNING, "started", float(self._cum[-1]), pose)
        log.info("navigator: start, %d vertices, %.2f m, %d corners", n, self._cum[-1], len(corners) - 1)

    def cancel(self) -> None:
        """Stop the motors and forget the goal."""
        self.drive.stop()
        if self._status.state is NavState.RUNNING:
            self._status = NavStatus(NavState.IDLE, "cancelled", self._status.remaining_m, self._status.pose)
            log.info("navigator: cancelled")

    def update(self) -> NavStatus:
        if self._status.state is not NavState.RUNNING or self._path is None:
            return self._status
        st = self.settings
        now = self.clock.now()
        dt = max(0.0, now - self._last_t)
        self._last_t = now
        if st.poll_drive:
            self.drive.poll()
        health = self.drive.health()
        if not health.ok:
            return self._fail(f"drive {health.state.value}: {health.reason}", self.pose())
        pose = self.pose()

        if self._aligning:
            if self._goal_heading is None:
                raise RuntimeError("aligning without a goal heading")
            err = _wrap(self._goal_heading - pose.yaw_rad)
            metric = abs(err)
            if metric <= st.heading_tolerance_rad:
                return self._succeed(pose, f"arrived and aligned ({math.degrees(err):+.1f} deg)")
            v_t, w_t = 0.0, self._rotate_rate(err)
            remaining = 0.0
            min_gain = st.progress_min_rad
        else:
            seg, t_c, proj = self._track(pose.x_m, pose.y_m)
            goal = self._pts[-1]
            d_goal = math.hypot(goal[0] - pose.x_m, goal[1] - pose.y_m)
            s_proj = self._cuml[seg] + t_c * self._lenl[seg]
            lateral = math.hypot(proj[0] - pose.x_m, proj[1] - pose.y_m)
            remaining = self._cuml[-1] - s_proj + lateral
            c = self._corners[self._ci]
            if c == len(self._path) - 1 and d_goal <= st.arrival_tolerance_m:
                if self._goal_heading is None:
                    return self._succeed(pose, f"arrived {d_goal:.3f} m from the goal")
                self._aligning = True
                self._best = math.inf
                self._best_t = now
                log.info("navigator: at the goal (%.3f m), aligning", d_goal)
                return self._running(pose, 0.0)
            metric = remaining
            min_gain = st.progress_min_m
            v_t, w_t = self._pursue(pose, seg, s_proj, c)

        # progress and stall supervision
        if metric < self._best - min_gain:
            self._best = metric
            self._best_t = now
        elif now - self._best_t > st.progress_timeout_s:
            unit = "rad" if self._aligning else "m"
            return self._fail(
                f"no progress: {metric:.2f} {unit} to go, not {min_gain:g} {unit} closer in {now - self._best_t:.1f} s",
                pose,
            )
        rx, ry, ryaw, rt = self._stall_ref
        moved = math.hypot(pose.x_m - rx, pose.y_m - ry)
        turned = abs(_wrap(pose.yaw_rad - ryaw))
        commanding = abs(self._v) > 1e-3 or abs(self._w) > 1e-3
        if not commanding or moved > st.stall_min_m or turned > st.stall_min_rad:
            self._stall_ref = (pose.x_m, pose.y_m, pose.yaw_rad, now)
        elif now - rt > st.stall_timeout_s:
            return self._fail(
                f"stalled: commanded {self._v:.2f} m/s, {self._w:.2f} rad/s but moved {moved:.3f} m, "
                f"turned {turned:.3f} rad in {now - rt:.1f} s",
                pose,
            )

        # rate limits
        dv = st.accel_mps2 * dt
        dw = st.turn_accel_radps2 * dt
        self._v += max(-dv, min(dv, v_t - self._v))
        self._w += max(-dw, min(dw, w_t - self._w))
        try:
            self.drive.set_body_velocity(self._v, self._w)
        except DriverError as err:
            return self._fail(f"drive command failed: {err}", pose)
        return self._running(pose, remaining)

    def _running(self, pose: Odometry, remaining_m: float) -> NavStatus:
        phase = "aligning" if self._aligning else ("turning" if self._rotating else "driving")
        self._status = NavStatus(NavState.RUNNING, phase, remaining_m, pose)
        return self._status

    # -- internals ------------------------------------------------------------------
    def _track(self, x: float, y: float) -> tuple[int, float, tuple[float, float]]:
        """Project the robot on the path between the current segment and the next
        corner, passing corners it reached; returns segment, parameter, point.
        (Plain Python: a handful of segments per call, cheaper than numpy.)"""
        st = self.settings
        pts = self._pts
        last = len(pts) - 1
        while True:
            c = self._corners[self._ci]
            best = (math.inf, self._segi, 0.0, 0.0, 0.0, 0.0)
            for k in range(self._segi, c):
                ax, ay = pts[k]
                dx, dy = self._segs[k]
                t = ((x - ax) * dx + (y - ay) * dy) / self._len2[k]
                tc = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                qx, qy = ax + tc * dx, ay + tc * dy
                d2 = (qx - x) ** 2 + (qy - y) ** 2
                if d2 < best[0]:
                    best = (d2, k, t, tc, qx, qy)
            _, seg, t, tc, qx, qy = best
            if c < last:
                cx, cy = pts[c]
                near = math.hypot(cx - x, cy - y) <= st.corner_tolerance_m
                beyond = seg == c - 1 and t >= 1.0
                if near or beyond:
                    self._ci += 1
                    self._segi = c
                    self._at_corner = True  # turn onto the next segment in place
                    continue
            self._segi = seg
            return seg, tc, (qx, qy)

    def _point_at(self, s: float, lo: int, hi: int) -> tuple[float, float]:
        k = bisect.bisect_right(self._cuml, s) - 1
        k = max(lo, min(hi - 1, k))
        length = self._lenl[k]
        u = (s - self._cuml[k]) / length if length > 0 else 0.0
        u = min(max(u, 0.0), 1.0)
        ax, ay = self._pts[k]
        dx, dy = self._segs[k]
        return ax + u * dx, ay + u * dy

    def _rotate_rate(self, err: float) -> float:
        st = self.settings
        rate = min(st.max_turn_radps, math.sqrt(st.turn_accel_radps2 * abs(err)))
        return math.copysign(max(st.min_turn_radps, rate), err)

    def _pursue(self, pose: Odometry, seg: int, s_proj: float, c: int) -> tuple[float, float]:
        """Target body velocity (v, w) towards the lookahead point."""
        st = self.settings
        s_corner = self._cuml[c]
        s_look = s_proj + st.lookahead_m
        if s_look <= s_corner:
            tx, ty = self._point_at(s_look, seg, c)
        elif c == len(self._pts) - 1 and s_proj >= s_corner - 1e-9:
            tx, ty = self._pts[c]  # past the goal: turn back to it
        else:
            # beyond the corner: a point on the extension of the segment into it, so
            # the robot runs along that segment's line into the corner, not across
            ux, uy = self._segs[c - 1]
            length = self._lenl[c - 1]
            cx, cy = self._pts[c]
            extra = (s_look - s_corner) / length
            tx, ty = cx + extra * ux, cy + extra * uy
        dx, dy = tx - pose.x_m, ty - pose.y_m
        cy, sy = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        xr = cy * dx + sy * dy
        yr = -sy * dx + cy * dy
        dist = math.hypot(xr, yr)
        if dist < 1e-9:
            return 0.0, 0.0
        alpha = math.atan2(yr, xr)
        if self._rotating or self._at_corner:
            self._rotating = abs(alpha) > st.rotate_exit_rad
            self._at_corner = False
        else:
            self._rotating = abs(alpha) > st.rotate_threshold_rad
        if self._rotating:
            return 0.0, self._rotate_rate(alpha)
        kappa = 2.0 * yr / (dist * dist)
        to_corner = max(0.0, s_corner - s_proj)
        v = min(st.max_speed_mps, math.sqrt(2.0 * st.accel_mps2 * to_corner))
        v = min(v, st.max_speed_mps * (1.0 - abs(alpha) / st.rotate_threshold_rad))  # slow while off heading
        if kappa != 0.0:
            v = min(v, st.max_turn_radps / abs(kappa))
        v = max(v, st.min_speed_mps)
        return v, v * kappa

    def _succeed(self, pose: Odometry, reason: str) -> NavStatus:
        self._halt()
        self._status = NavStatus(NavState.SUCCEEDED, reason, 0.0, pose)
        log.info("navigator: %s", reason)
        return self._status

    def _fail(self, reason: str, pose: Odometry) -> NavStatus:
        self._halt()
        self._status = NavStatus(NavState.FAILED, reason, self._status.remaining_m, pose)
        log.warning("navigator: failed: %s", reason)
        return self._status

    def _halt(self) -> None:
        self._v = self._w = 0.0
        try:
            self.drive.stop()
        except DriverError as err:  # stop() is documented safe; a backend may still fail
            log.warning("navigator: stop failed: %s", err)
