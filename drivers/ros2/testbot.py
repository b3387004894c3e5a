"""The test robot node: the sim world (:class:`~drivers.sim.world.SimWorld`) behind the
topics a ROS 2 robot offers, for the ros2 tests, the benchmark and the fixture mission.

It serves, on its own rclpy context (so it can share a process with the mission's
runtime):

* ``cmd_vel`` (Twist) in, driving the sim wheels; a base watchdog stops the wheels when no
  command came for ``cmd_vel_timeout_s`` of wall time (as diff_drive_controller's ``cmd_vel_timeout``);
* ``odom`` (Odometry) out at ``rate_hz``: the wheel odometry;
* ``amcl_pose`` (PoseWithCovarianceStamped) out: the true pose plus a drift growing at
  ``amcl_drift_mps`` metres per second of sim time, Gaussian noise ``amcl_noise_m``,
  any jump (:meth:`jump_localisation`), with covariance ``amcl_std_m ** 2``;
* the safety inputs (Bool, ``safety/door_closed``, ``safety/motion``, ``safety/estop``) at
  ``safety_hz`` and at once on a change; ``lamp/command`` in, ``lamp/state`` out;
* a Nav2-like goal interface: ``goal_pose`` (PoseStamped) in, the action's status topic
  ``navigate_to_pose/_action/status`` (GoalStatusArray) out and its cancel service
  ``navigate_to_pose/_action/cancel_goal`` (CancelGoal). ``nav_mode``: ``succeed`` (the bot
  drives the sim robot straight to the goal at ``nav_speed_mps``, turns to its heading,
  SUCCEEDED), ``abort`` (ABORTED after ``abort_after_s``), ``silent`` (accepted, EXECUTING,
  then nothing);
* ``map`` (OccupancyGrid, transient local) when given a grid;
* ``/clock`` (rosgraph_msgs/Clock) when ``publish_clock``: sim time, ``speed`` sim seconds
  per wall second, for a mission on ROS time (:class:`drivers.ros2.simtime.RosClock`).

Time: the world runs on a :class:`~drivers.clock.SimClock` that a stepping thread advances
by ``speed`` times the wall time elapsed, in steps of ``1 / rate_hz`` wall seconds.

Run it alone, for a mission file's room and start pose: ``python -m sim_fixtures.ros2_robot
MISSION.toml`` (see the README's ROS section).
"""

from __future__ import annotations

import logging
import math
import random
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np
from action_msgs.msg import GoalInfo, GoalStatus, GoalStatusArray
from action_msgs.srv import CancelGoal
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock as ClockMsg
from shapely.geometry import MultiPolygon, Polygon
from std_msgs.msg import Bool as BoolMsg

from drivers.clock import SimClock
from drivers.ros2.drive import yaw_of
from drivers.ros2.runtime import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, Ros2Runtime
from drivers.sim.world import SimWorld

log = logging.getLogger(__name__)

NAV_MODES = ("succeed", "abort", "silent")


@dataclass
class TestBotSettings:
    __test__ = False  # not a pytest class

    start_pose: tuple[float, float, float] = (1.0, 1.0, 0.0)
    rate_hz: float = 50.0
    #: Sim seconds per wall second.
    speed: float = 1.0
    publish_clock: bool = False
    cmd_vel_timeout_s: float = 0.5
    safety_hz: float = 50.0
    amcl_hz: float = 50.0
    amcl_std_m: float = 0.02
    amcl_noise_m: float = 0.0
    amcl_drift_mps: float = 0.0
    nav_mode: str = "succeed"
    nav_speed_mps: float = 0.3
    nav_turn_radps: float = 1.0
    abort_after_s: float = 0.5
    seed: int = 0
    namespace: str = ""


def _stamp(msg: Any, t_s: float) -> None:
    sec = math.floor(t_s)
    msg.sec = int(sec)
    msg.nanosec = int(round((t_s - sec) * 1e9)) % 1_000_000_000


def _quat(yaw: float) -> tuple[float, float]:
    return math.sin(0.5 * yaw), math.cos(0.5 * yaw)


class TestBot:
    """A sim robot behind ROS 2 topics (see the module doc). :meth:`start`, :meth:`stop`."""

    __test__ = False  # not a pytest class

    def __init__(self, settings: TestBotSettings | None = None, *, room: Polygon | MultiPolygon | None = None,
                 grid_msg: OccupancyGridMsg | None = None) -> None:
        self.settings = s = settings if settings is not None else TestBotSettings()
        if s.nav_mode not in NAV_MODES:
            raise ValueError(f"nav_mode must be one of {', '.join(NAV_MODES)}, got {s.nav_mode!r}")
        self.clock = SimClock()
        self.world = SimWorld(self.clock, room, start_pose=s.start_pose)
        self.runtime = Ros2Runtime("uvc_testbot", namespace=s.namespace)
        self.grid_msg = grid_msg
        self._rng = random.Random(s.seed)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_cmd_s = -math.inf
        self._jump = (0.0, 0.0)
        self._drift_dir = self._rng.uniform(-math.pi, math.pi)
        #: topics the bot stops publishing (tests: "odom" goes silent)
        self.silenced: set[str] = set()
        self.lamp_commands: list[tuple[float, bool]] = []  #: (wall monotonic s, value)
        self.cmd_vel: list[tuple[float, float, float]] = []  #: (wall s, v, w)
        self.goals: list[tuple[float, float, float]] = []
        self.cancels = 0
        self._goal: dict[str, Any] | None = None
        self._statuses: list[GoalStatus] = []
        self._last_safety_s = -math.inf
        self._last_amcl_s = -math.inf
        self.odom_published = 0

    # -- lifecycle ----------------------------------------------------------------
    def start(self) -> TestBot:
        node = self.runtime.acquire()
        self.node = node
        self._p_odom = node.create_publisher(OdometryMsg, "odom", SENSOR_QOS)
        self._p_amcl = node.create_publisher(PoseWithCovarianceStamped, "amcl_pose", RELIABLE_QOS)
        self._p_safety = {name: node.create_publisher(BoolMsg, topic, RELIABLE_QOS) for name, topic in
                          (("door_closed", "safety/door_closed"), ("motion", "safety/motion"),
                           ("estop_pressed", "safety/estop"))}
        self._p_lamp = node.create_publisher(BoolMsg, "lamp/state", RELIABLE_QOS)
        self._p_status = node.create_publisher(GoalStatusArray, "navigate_to_pose/_action/status", RELIABLE_QOS)
        self._p_clock = node.create_publisher(ClockMsg, "/clock", RELIABLE_QOS) if self.settings.publish_clock \
            else None
        self._p_map = node.create_publisher(OccupancyGridMsg, "map", LATCHED_QOS)
        node.create_subscription(Twist, "cmd_vel", self._on_cmd_vel, RELIABLE_QOS)
        node.create_subscription(BoolMsg, "lamp/command", self._on_lamp, RELIABLE_QOS)
        node.create_subscription(PoseStamped, "goal_pose", self._on_goal, RELIABLE_QOS)
        node.create_service(CancelGoal, "navigate_to_pose/_action/cancel_goal", self._on_cancel)
        if self.grid_msg is not None:
            self._p_map.publish(self.grid_msg)
        self._stop.clear()
        self._publish_all(force=True)
        self._thread = threading.Thread(target=self._run, name="testbot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.runtime.release()

    def __enter__(self) -> TestBot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- controls for tests ----------------------------------------------------------
    def set_input(self, name: str, value: bool) -> None:
        """A physical safety input (``door_closed``, ``motion``, ``estop_pressed``), published at once."""
        with self._lock:
            self.world.set_input(name, value)
            self._publish_safety()

    def jump_localisation(self, dx_m: float, dy_m: float = 0.0, *, std_m: float | None = None) -> None:
        """The reported map pose jumps (and its covariance grows to ``std_m`` if given)."""
        with self._lock:
            self._jump = (self._jump[0] + dx_m, self._jump[1] + dy_m)
            if std_m is not None:
                self.settings.amcl_std_m = std_m
            self._publish_amcl()

    def relocalise(self, std_m: float) -> None:
        with self._lock:
            self._jump = (0.0, 0.0)
            self.settings.amcl_std_m = std_m
            self._publish_amcl()

    def sim_time_s(self) -> float:
        return self.clock.now()

    # -- callbacks (executor thread) ------------------------------------------------
    def _on_cmd_vel(self, msg: Twist) -> None:
        v, w = float(msg.linear.x), float(msg.angular.z)
        with self._lock:
            self.cmd_vel.append((time.monotonic(), v, w))
            del self.cmd_vel[:-1000]
            self._last_cmd_s = time.monotonic()
            half = 0.5 * self.world.robot.wheel_base_m
            self.world.command_wheels(v - w * half, v + w * half)

    def _on_lamp(self, msg: BoolMsg) -> None:
        with self._lock:
            self.lamp_commands.append((time.monotonic(), bool(msg.data)))
            del self.lamp_commands[:-1000]
            self.world.set_lamp(bool(msg.data))
            self._publish_lamp()

    def _on_goal(self, msg: PoseStamped) -> None:
        q = msg.pose.orientation
        goal = (float(msg.pose.position.x), float(msg.pose.position.y), yaw_of(q.x, q.y, q.z, q.w))
        with self._lock:
            self.goals.append(goal)
            if self._goal is not None and self._goal["status"] in (GoalStatus.STATUS_ACCEPTED,
                                                                     GoalStatus.STATUS_EXECUTING):
                self._set_status(GoalStatus.STATUS_ABORTED)  # preempted, as a new goal_pose does in Nav2
            self._goal = {"id": uuid.uuid4().bytes, "xyyaw": goal, "t0": self.clock.now(),
                          "status": GoalStatus.STATUS_EXECUTING, "stamp_s": self.clock.now()}
            self._set_status(GoalStatus.STATUS_EXECUTING)

    def _on_cancel(self, request: CancelGoal.Request, response: CancelGoal.Response) -> CancelGoal.Response:
        with self._lock:
            self.cancels += 1
            goal = self._goal
            want = bytes(request.goal_info.goal_id.uuid)
            match = goal is not None and (want == bytes(16) or want == goal["id"])
            if goal is not None and match and goal["status"] in (GoalStatus.STATUS_ACCEPTED,
                                                                   GoalStatus.STATUS_EXECUTING):
                self.world.command_wheels(0.0, 0.0)
                info = GoalInfo()
                info.goal_id.uuid = list(goal["id"])
                response.goals_canceling = [info]
                response.return_code = CancelGoal.Response.ERROR_NONE
                self._set_status(GoalStatus.STATUS_CANCELED)
            else:
                response.return_code = CancelGoal.Response.ERROR_UNKNOWN_GOAL_ID
        return response

    def _set_status(self, status: int) -> None:
        goal = self._goal
        if goal is None:
            return
        goal["status"] = status
        st = GoalStatus()
        st.goal_info.goal_id.uuid = list(goal["id"])
        _stamp(st.goal_info.stamp, goal["stamp_s"])
        st.status = status
        msg = GoalStatusArray()
        msg.status_list = [st]
        self._p_status.publish(msg)

    # -- the stepping thread ----------------------------------------------------------
    def _run(self) -> None:
        s = self.settings
        period = 1.0 / s.rate_hz
        last = time.monotonic()
        while not self._stop.wait(max(0.0, last + period - time.monotonic())):
            now_wall = time.monotonic()
            dt = (now_wall - last) * s.speed
            last = now_wall
            try:
                with self._lock:
                    self.world.step(dt)
                    self._navigate(dt)
                    if time.monotonic() - self._last_cmd_s > s.cmd_vel_timeout_s:
                        self.world.command_wheels(0.0, 0.0)  # the base's own cmd_vel watchdog
                    self._publish_all()
            except Exception:
                log.exception("testbot step failed")

    def _navigate(self, dt: float) -> None:
        goal = self._goal
        if goal is None or goal["status"] != GoalStatus.STATUS_EXECUTING:
            return
        s = self.settings
        if s.nav_mode == "silent":
            return
        if s.nav_mode == "abort":
            if self.clock.now() - goal["t0"] >= s.abort_after_s:
                self._set_status(GoalStatus.STATUS_ABORTED)
            return
        gx, gy, gyaw = goal["xyyaw"]
        p = self.world.pose()
        dx, dy = gx - p.x_m, gy - p.y_m
        d = math.hypot(dx, dy)
        step = s.nav_speed_mps * dt
        if d > 1e-3:
            f = min(1.0, step / d)
            yaw = math.atan2(dy, dx)
            self.world.set_external_motion(True)
            self.world.teleport(p.x_m + f * dx, p.y_m + f * dy, yaw)
            return
        err = math.atan2(math.sin(gyaw - p.yaw_rad), math.cos(gyaw - p.yaw_rad))
        turn = s.nav_turn_radps * dt
        if abs(err) > 1e-3:
            self.world.teleport(gx, gy, p.yaw_rad + max(-turn, min(turn, err)))
            return
        self.world.set_external_motion(False)
        self._set_status(GoalStatus.STATUS_SUCCEEDED)

    # -- publishing ----------------------------------------------------------------
    def _publish_all(self, *, force: bool = False) -> None:
        now = self.clock.now()
        if self._p_clock is not None and "/clock" not in self.silenced:
            msg = ClockMsg()
            _stamp(msg.clock, now)
            self._p_clock.publish(msg)
        self._publish_odom()
        s = self.settings
        # safety and amcl on wall-clock rates (sim time may run fast)
        wall = time.monotonic()
        if force or wall - self._last_safety_s >= 1.0 / s.safety_hz:
            self._publish_safety()
            self._publish_lamp()
        if force or wall - self._last_amcl_s >= 1.0 / s.amcl_hz:
            self._publish_amcl()

    def _publish_odom(self) -> None:
        if "odom" in self.silenced:
            return
        odo = self.world.odometry()
        jdx, jdy, _ = self.world.localisation_offset()
        msg = OdometryMsg()
        _stamp(msg.header.stamp, self.clock.now())
        msg.header.frame_id = "odom"
        msg.child_frame_id = "base_link"
        msg.pose.pose.position.x = odo.x_m - jdx
        msg.pose.pose.position.y = odo.y_m - jdy
        qz, qw = _quat(odo.yaw_rad)
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, qw
        msg.twist.twist.linear.x = odo.v_mps
        msg.twist.twist.angular.z = odo.w_radps
        self._p_odom.publish(msg)
        self.odom_published += 1

    def _publish_amcl(self) -> None:
        self._last_amcl_s = time.monotonic()
        if "amcl_pose" in self.silenced:
            return
        s = self.settings
        p = self.world.pose()
        drift = s.amcl_drift_mps * self.clock.now()
        x = p.x_m + self._jump[0] + drift * math.cos(self._drift_dir) + self._rng.gauss(0.0, s.amcl_noise_m)
        y = p.y_m + self._jump[1] + drift * math.sin(self._drift_dir) + self._rng.gauss(0.0, s.amcl_noise_m)
        msg = PoseWithCovarianceStamped()
        _stamp(msg.header.stamp, self.clock.now())
        msg.header.frame_id = "map"
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        qz, qw = _quat(p.yaw_rad)
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = qz, qw
        cov = np.zeros(36)
        cov[0] = cov[7] = s.amcl_std_m ** 2
        cov[35] = 0.01
        msg.pose.covariance = cov.tolist()
        self._p_amcl.publish(msg)

    def _publish_safety(self) -> None:
        self._last_safety_s = time.monotonic()
        inputs = self.world.inputs()
        for name, pub in self._p_safety.items():
            if name in self.silenced:
                continue
            msg = BoolMsg()
            msg.data = bool(inputs[name])
            pub.publish(msg)

    def _publish_lamp(self) -> None:
        if "lamp/state" in self.silenced:
            return
        msg = BoolMsg()
        msg.data = bool(self.world.lamp_energised)
        self._p_lamp.publish(msg)

