"""The ``nav2`` navigator: each leg's goal goes to Nav2, which plans and drives; we follow
its status. :meth:`update` never blocks.

Which interface, and why (Nav2's bt_navigator, ``NavigateToPoseNavigator``):

* **With** ``nav2_msgs`` importable (a robot with Nav2 installed): the
  ``navigate_to_pose`` action (``nav2_msgs/action/NavigateToPose``) through
  ``rclpy.action.ActionClient``: the goal's own handle, its result status, its feedback,
  and cancelling exactly it. This is Nav2's primary interface.
* **Without** it (``nav2_msgs`` is not among the ROS 2 wheels of the registry, so CI has
  none): the interfaces of the same action whose types are standard, all served by
  bt_navigator. ``goal_pose`` (``geometry_msgs/PoseStamped``): bt_navigator subscribes it
  (``onGoalPoseReceived``, the topic RViz's "Nav2 Goal" tool publishes) and sends the pose
  as a NavigateToPose goal to its own action server; the action's status topic
  ``navigate_to_pose/_action/status`` (``action_msgs/GoalStatusArray``), where our goal
  is the first goal id that appears after we published (ids seen before are ignored);
  and the action's cancel service ``navigate_to_pose/_action/cancel_goal``
  (``action_msgs/srv/CancelGoal``) with that id. A topic goal cannot be told apart from a
  goal another client sent at the same instant; on a robot the mission is Nav2's only
  client while it runs.

Outcome -> :class:`~drivers.base.NavState`: SUCCEEDED -> ``SUCCEEDED``; ABORTED,
CANCELED (by anyone), no goal accepted within ``accept_timeout_s``, or still running after
the leg's time budget (``timeout_factor`` times its length over ``expected_speed_mps``,
plus ``min_timeout_s``; Nav2 going silent ends here) -> ``FAILED`` (with the goal
cancelled), which the tree treats as an unreachable stop. Every failure and :meth:`cancel`
also stop the motors (``drive.stop()``: a zero twist), and Nav2 is told to cancel. All
time is the injected clock's. The pose is the localisation's map pose.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from action_msgs.msg import GoalStatus, GoalStatusArray
from action_msgs.srv import CancelGoal
from geometry_msgs.msg import PoseStamped
from numpy.typing import ArrayLike

from drivers.base import DriveBase, Navigator, NavState, NavStatus, Odometry
from drivers.clock import Clock
from drivers.ros2.runtime import RELIABLE_QOS, Inbox, Ros2Runtime

log = logging.getLogger(__name__)

try:  # a robot's install has Nav2's messages; the registry's wheels do not
    from nav2_msgs.action import NavigateToPose

    HAVE_NAV2_MSGS = True
except ImportError:
    NavigateToPose = None
    HAVE_NAV2_MSGS = False

ACTION = "navigate_to_pose"
_ACTIVE = (GoalStatus.STATUS_ACCEPTED, GoalStatus.STATUS_EXECUTING, GoalStatus.STATUS_CANCELING)


@dataclass(frozen=True)
class Nav2Settings:
    action: str = ACTION
    goal_topic: str = "goal_pose"
    frame_id: str = "map"
    accept_timeout_s: float = 5.0
    expected_speed_mps: float = 0.2
    timeout_factor: float = 3.0
    min_timeout_s: float = 20.0
    #: "auto": the action when nav2_msgs imports, else the topics; "topic" forces the topics.
    interface: str = "auto"


def pose_stamped(x_m: float, y_m: float, yaw_rad: float, frame_id: str, stamp: Any = None) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    msg.pose.position.x, msg.pose.position.y = float(x_m), float(y_m)
    msg.pose.orientation.z, msg.pose.orientation.w = math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad)
    return msg


class Nav2Navigator(Navigator):
    """Legs through Nav2 (see the module doc)."""

    def __init__(self, runtime: Ros2Runtime, clock: Clock, drive: DriveBase, pose: Callable[[], Odometry | None],
                 settings: Nav2Settings | None = None) -> None:
        self.runtime = runtime
        self.clock = clock
        self.drive = drive
        self._pose = pose
        self.settings = s = settings if settings is not None else Nav2Settings()
        self.use_action = HAVE_NAV2_MSGS and s.interface == "auto"
        self._status = NavStatus(NavState.IDLE)
        self._opened = False
        self._goal: tuple[float, float, float] | None = None
        self._t0 = 0.0
        self._budget_s = 0.0
        self._known: set[bytes] = set()
        self._goal_id: bytes | None = None
        self._handle: Any = None
        self._handle_future: Any = None
        self._result_future: Any = None
        self._entities: list[Any] = []
        self._status_box: Inbox[GoalStatusArray] | None = None
        self._client: Any = None
        self._cancel: Any = None
        self._goal_pub: Any = None

    @property
    def interface(self) -> str:
        return "action" if self.use_action else "topics"

    # -- lifecycle ----------------------------------------------------------------
    def open(self) -> None:
        if self._opened:
            return
        node = self.runtime.acquire()
        s = self.settings
        if self.use_action:
            from rclpy.action.client import ActionClient

            self._client = ActionClient(node, NavigateToPose, s.action)
        else:
            self._goal_pub = node.create_publisher(PoseStamped, s.goal_topic, RELIABLE_QOS)
            self._status_box, sub = self.runtime.inbox(GoalStatusArray, f"{s.action}/_action/status", self.clock,
                                                       RELIABLE_QOS)
            self._cancel = node.create_client(CancelGoal, f"{s.action}/_action/cancel_goal")
            self._entities = [self._goal_pub, sub, self._cancel]
        self._opened = True
        log.info("nav2 navigator: through the %s of %s", self.interface, s.action)

    def close(self) -> None:
        if not self._opened:
            return
        try:
            self.cancel()
        finally:
            if self.use_action:
                self._client.destroy()
            self.runtime.destroy(*self._entities)
            self._entities = []
            self._opened = False
            self.runtime.release()

    def topics(self) -> dict[str, Inbox[Any] | None]:
        if self.use_action:
            return {f"{self.settings.action} (action)": None}
        return {f"{self.settings.action}/_action/status": self._status_box, self.settings.goal_topic: None}

    def pose(self) -> Odometry:
        pose = self._pose()
        return pose if pose is not None else self.drive.odometry()

    # -- Navigator ----------------------------------------------------------------
    def start(self, path_xy: ArrayLike, *, goal_heading_rad: float | None = None) -> None:
        """Send the path's last point (and heading: the given one, else the last segment's)
        to Nav2 as the goal; Nav2 plans its own way there."""
        self.open()
        pts = np.asarray(path_xy, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"path_xy must be finite (N, 2) coordinates with N >= 1, got shape {pts.shape}")
        here = self.pose()
        gx, gy = float(pts[-1, 0]), float(pts[-1, 1])
        if goal_heading_rad is None:
            ax, ay = (pts[-2] if len(pts) > 1 else (here.x_m, here.y_m))
            goal_heading_rad = math.atan2(gy - float(ay), gx - float(ax)) if math.hypot(gx - ax, gy - ay) > 1e-6 \
                else here.yaw_rad
        if self._status.state is NavState.RUNNING:
            self._cancel_goal()
        length = float(np.hypot(*np.diff(np.vstack([[here.x_m, here.y_m], pts]), axis=0).T).sum())
        s = self.settings
        self._budget_s = s.min_timeout_s + s.timeout_factor * length / s.expected_speed_mps
        self._t0 = self.clock.now()
        self._goal = (gx, gy, float(goal_heading_rad))
        self._goal_id = None
        self._handle = self._result_future = None
        stamp = self.runtime.node.get_clock().now().to_msg()
        msg = pose_stamped(gx, gy, float(goal_heading_rad), s.frame_id, stamp)
        if self.use_action:
            goal = NavigateToPose.Goal()
            goal.pose = msg
            self._handle_future = self._client.send_goal_async(goal)
        else:
            box = self._status_box
            if box is not None:  # every goal already known is not ours
                got = box.latest()
                if got.msg is not None:
                    self._known = {bytes(st.goal_info.goal_id.uuid) for st in got.msg.status_list}
            self._goal_pub.publish(msg)
        self._status = NavStatus(NavState.RUNNING, "goal sent to Nav2", length, here)
        log.info("nav2: goal (%.2f, %.2f, %.2f rad), %.2f m, budget %.0f s", gx, gy, goal_heading_rad, length,
                 self._budget_s)

    def update(self) -> NavStatus:
        if self._status.state is not NavState.RUNNING or self._goal is None:
            return self._status
        now = self.clock.now()
        pose = self.pose()
        gx, gy, _ = self._goal
        remaining = math.hypot(gx - pose.x_m, gy - pose.y_m)
        status, why = self._goal_status()
        elapsed = now - self._t0
        if status is None:
            if elapsed > self.settings.accept_timeout_s:
                return self._fail(f"Nav2 accepted no goal within {self.settings.accept_timeout_s:g} s", pose)
        elif status == GoalStatus.STATUS_SUCCEEDED:
            self._status = NavStatus(NavState.SUCCEEDED, f"Nav2 succeeded, {remaining:.3f} m from the goal", 0.0, pose)
            log.info("nav2: %s", self._status.reason)
            return self._status
        elif status in (GoalStatus.STATUS_ABORTED, GoalStatus.STATUS_CANCELED, GoalStatus.STATUS_UNKNOWN):
            return self._fail(why, pose, cancel=False)
        if elapsed > self._budget_s:
            return self._fail(f"Nav2 goal still running after {elapsed:.0f} s (budget {self._budget_s:.0f} s)", pose)
        self._status = NavStatus(NavState.RUNNING, "Nav2 driving" if status is not None else "waiting for Nav2",
                                 remaining, pose)
        return self._status

    def cancel(self) -> None:
        """Stop the motors and cancel the goal at Nav2."""
        self.drive.stop()
        if self._status.state is NavState.RUNNING:
            self._cancel_goal()
            self._status = NavStatus(NavState.IDLE, "cancelled", self._status.remaining_m, self._status.pose)
            log.info("nav2: cancelled")

    # -- internals ----------------------------------------------------------------
    def _goal_status(self) -> tuple[int | None, str]:
        """Our goal's status (None: not accepted yet) and words for a failure."""
        names = {GoalStatus.STATUS_ABORTED: "Nav2 aborted the goal", GoalStatus.STATUS_CANCELED:
                 "the goal was cancelled at Nav2", GoalStatus.STATUS_UNKNOWN: "Nav2 lost the goal"}
        if self.use_action:
            if self._handle is None:
                fut = self._handle_future
                if fut is None or not fut.done():
                    return None, ""
                self._handle = fut.result()
                if not self._handle.accepted:
                    return GoalStatus.STATUS_ABORTED, "Nav2 rejected the goal"
                self._result_future = self._handle.get_result_async()
            res = self._result_future
            if res is not None and res.done():
                code = int(res.result().status)
                return code, names.get(code, f"Nav2 ended the goal with status {code}")
            return GoalStatus.STATUS_EXECUTING, ""
        box = self._status_box
        got = box.latest() if box is not None else None
        if got is None or got.msg is None:
            return None, ""
        for st in got.msg.status_list:
            gid = bytes(st.goal_info.goal_id.uuid)
            if self._goal_id is None and gid not in self._known:
                self._goal_id = gid
            if gid == self._goal_id:
                code = int(st.status)
                return code, names.get(code, f"Nav2 ended the goal with status {code}")
        if self._goal_id is not None:  # ours is no longer listed: Nav2 forgot it
            return GoalStatus.STATUS_UNKNOWN, names[GoalStatus.STATUS_UNKNOWN]
        return None, ""

    def _cancel_goal(self) -> None:
        """Ask Nav2 to cancel our goal (asynchronous; never raises)."""
        try:
            if self.use_action:
                if self._handle is not None:
                    self._handle.cancel_goal_async()
                return
            req = CancelGoal.Request()
            if self._goal_id is not None:
                req.goal_info.goal_id.uuid = list(self._goal_id)
            else:  # not yet seen: cancel every goal (zero id and stamp), as `ros2 action` does
                req.goal_info.goal_id.uuid = [0] * 16
            self._cancel.call_async(req)
        except Exception:
            log.warning("nav2: could not cancel the goal", exc_info=True)

    def _fail(self, reason: str, pose: Odometry, *, cancel: bool = True) -> NavStatus:
        if cancel:
            self._cancel_goal()
        self.drive.stop()
        self._status = NavStatus(NavState.FAILED, reason, self._status.remaining_m, pose)
        log.warning("nav2: %s", reason)
        return self._status
