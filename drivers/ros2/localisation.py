"""The robot's map pose from ROS 2 localisation: ``geometry_msgs/PoseWithCovarianceStamped``
on ``amcl_pose`` (AMCL's, and slam_toolbox's in localisation mode, topic configurable).

:class:`Ros2Localisation` keeps the latest pose and its position standard deviation
``sqrt(max(var_x, var_y))`` (from the covariance's diagonal). It is the map-pose source
of a mission on ROS:

* for :class:`~drivers.navigator.DiffDriveNavigator` (pure pursuit on odometry), each new
  pose re-declares the navigator's map <- odom transform (:meth:`follow`), so between
  localisation updates the pose is odometry carried from the last fix;
* for the ``nav2`` navigator and for the dwell poses the journal records, :meth:`pose`.

The covariance gate (:meth:`gate`): dwell is not credited while the position's standard
deviation exceeds the localisation error the plan assumed (``robot.localisation_error_m``),
or while the pose is older than ``stale_after_s`` or none came; the reason is what the
journal says (``localisation_gate`` events, see :class:`trees.tour.Dwell`).
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped

from drivers.base import Navigator, NavStatus, Odometry
from drivers.clock import Clock
from drivers.ros2.drive import yaw_of
from drivers.ros2.runtime import RELIABLE_QOS, Inbox, Ros2Runtime

DEFAULT_TOPIC = "amcl_pose"


def pose_of(msg: PoseWithCovarianceStamped, t_s: float) -> tuple[Odometry, float]:
    """The map pose and the position's standard deviation (m) of a message."""
    p = msg.pose.pose
    q = p.orientation
    cov = msg.pose.covariance
    var = max(float(cov[0]), float(cov[7]), 0.0)
    return Odometry(x_m=float(p.position.x), y_m=float(p.position.y), yaw_rad=yaw_of(q.x, q.y, q.z, q.w),
                    t_s=t_s), math.sqrt(var)


class Ros2Localisation:
    """The latest localisation fix (see the module doc). :meth:`open` / :meth:`close`."""

    def __init__(self, clock: Clock, runtime: Ros2Runtime, *, topic: str = DEFAULT_TOPIC,
                 max_std_m: float | None = None, stale_after_s: float = 2.0) -> None:
        self.clock = clock
        self.runtime = runtime
        self.topic = topic
        self.max_std_m = max_std_m
        self.stale_after_s = float(stale_after_s)
        self._box: Inbox[PoseWithCovarianceStamped] | None = None
        self._sub: Any = None
        self._followed = 0

    def open(self) -> None:
        if self._box is not None:
            return
        self.runtime.acquire()
        self._box, self._sub = self.runtime.inbox(PoseWithCovarianceStamped, self.topic, self.clock, RELIABLE_QOS)

    def close(self) -> None:
        if self._box is None:
            return
        self.runtime.destroy(self._sub)
        self._box = self._sub = None
        self.runtime.release()

    def topics(self) -> dict[str, Inbox[Any] | None]:
        return {self.topic: self._box}

    def fix(self) -> tuple[Odometry, float, int] | None:
        """The latest pose, its position std dev (m) and the message count; None before the first."""
        box = self._box
        if box is None:
            return None
        got = box.latest()
        if got.msg is None or got.t_s is None:
            return None
        pose, std = pose_of(got.msg, got.t_s)
        return pose, std, got.count

    def pose(self) -> Odometry | None:
        fix = self.fix()
        return None if fix is None else fix[0]

    def gate(self) -> str | None:
        """Why dwell must not be credited now (None: the pose can be trusted)."""
        fix = self.fix()
        if fix is None:
            return f"no localisation on {self.topic}"
        pose, std, _ = fix
        age = self.clock.now() - pose.t_s
        if age > self.stale_after_s:
            return f"localisation on {self.topic} stale ({age:.2f} s old)"
        if self.max_std_m is not None and std > self.max_std_m:
            return (f"localisation uncertain: position std dev {std:.3f} m exceeds robot.localisation_error_m"
                    f" {self.max_std_m:g} m")
        return None

    def follow(self, navigator: Any) -> Odometry:
        """Re-declare ``navigator``'s map transform (``localise``) at each new fix; its map pose."""
        fix = self.fix()
        if fix is not None and fix[2] != self._followed:
            self._followed = fix[2]
            pose = fix[0]
            navigator.localise(pose.x_m, pose.y_m, pose.yaw_rad)
        result: Odometry = navigator.pose()
        return result


class LocalisedNavigator(Navigator):
    """A :class:`~drivers.navigator.DiffDriveNavigator` (or any navigator with
    ``localise`` and ``pose``) whose map transform follows the localisation: every
    :meth:`start` and :meth:`update` first re-declares it from the newest fix."""

    def __init__(self, inner: Any, localisation: Ros2Localisation) -> None:
        self.inner = inner
        self.localisation = localisation

    def pose(self) -> Odometry:
        return self.localisation.follow(self.inner)

    def start(self, path_xy: Any, *, goal_heading_rad: float | None = None) -> None:
        self.localisation.follow(self.inner)
        self.inner.start(path_xy, goal_heading_rad=goal_heading_rad)

    def update(self) -> NavStatus:
        self.localisation.follow(self.inner)
        status: NavStatus = self.inner.update()
        return status

    def cancel(self) -> None:
        self.inner.cancel()
