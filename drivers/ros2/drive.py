"""``drive.ros2``: a base driven through ROS 2: ``geometry_msgs/Twist`` on ``cmd_vel``,
odometry from ``nav_msgs/Odometry`` on ``odom``.

Wheel speeds asked of :class:`~drivers.base.DriveBase` become a body twist
(``v = (l + r) / 2``, ``w = (r - l) / wheel_base_m``), published at once; :meth:`stop`,
:meth:`close` and every safe-state path publish a zero twist. Odometry is the latest
``odom`` message (pose and body twist), stamped with its receipt time on the injected
clock. Health: the driver is ``FAULT`` while odometry is older than ``odom_timeout_s``
(or none came within that time of opening): stale odometry is unsafe, and the tree's
hazard rule then switches the lamp off and stops the motors.

The base's own watchdog (ROS side): a commanded twist is sent once per command, so the
base must stop by itself when ``cmd_vel`` goes quiet (ros2_control's diff_drive_controller
``cmd_vel_timeout``, default 0.5 s; most vendor bridges have the same). This driver
republishes the last twist every ``period_s`` from :meth:`poll` while it is non-zero, so a
base with such a timeout keeps moving only while the mission loop runs: if this process
hangs or dies, the base stops after its timeout. A base with no such watchdog must not be
driven by this driver.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Annotated, Any

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry as OdometryMsg
from pydantic import Field

from drivers.base import SILENT_PERIODS, DriveBase, Odometry
from drivers.clock import Clock
from drivers.errors import DriverDisconnected
from drivers.registry import DriverContext, driver_settings
from drivers.ros2.runtime import RELIABLE_QOS, SENSOR_QOS, Inbox, Ros2Runtime, Topic, runtime_for
from drivers.settings import Expect, PositiveFloat, Settings, positive

log = logging.getLogger(__name__)

Seconds = Annotated[float, Expect("a positive number of seconds", positive)]


class Ros2DriveSettings(Settings):
    """``[drivers.drive]`` of ``kind = "ros2"``."""

    period_s: Seconds = Field(default=0.05, description="the control period (s); the twist is repeated at it")
    cmd_vel_topic: Topic = Field(default="cmd_vel", description="geometry_msgs/Twist out")
    odom_topic: Topic = Field(default="odom", description="nav_msgs/Odometry in")
    odom_timeout_s: Seconds = Field(default=0.5, description="odometry older than this is stale: the drive faults")
    wheel_base_m: PositiveFloat = Field(default=0.5, description="distance between the wheels (m)")
    max_wheel_speed_mps: PositiveFloat = Field(default=0.5, description="wheel speed limit (m/s)")


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The yaw (rad) of a quaternion."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def odometry_of(msg: OdometryMsg, t_s: float) -> Odometry:
    p = msg.pose.pose
    q = p.orientation
    return Odometry(x_m=float(p.position.x), y_m=float(p.position.y), yaw_rad=yaw_of(q.x, q.y, q.z, q.w),
                    v_mps=float(msg.twist.twist.linear.x), w_radps=float(msg.twist.twist.angular.z), t_s=t_s)


def twist(v_mps: float, w_radps: float) -> Twist:
    msg = Twist()
    msg.linear.x = float(v_mps)
    msg.angular.z = float(w_radps)
    return msg


class Ros2Drive(DriveBase):
    """A differential-drive base behind ``cmd_vel`` / ``odom`` (see the module doc)."""

    kind = "ros2"

    def __init__(self, name: str, clock: Clock, runtime: Ros2Runtime,
                 settings: Ros2DriveSettings | None = None) -> None:
        s = settings if settings is not None else Ros2DriveSettings()
        # the base class's silence rule (SILENT_PERIODS of period_s) is the odometry timeout
        super().__init__(name, clock, period_s=s.odom_timeout_s / SILENT_PERIODS, wheel_base_m=s.wheel_base_m,
                         max_wheel_speed_mps=s.max_wheel_speed_mps)
        self.cmd_period_s = s.period_s
        self.settings = s
        self.runtime = runtime
        self._pub: Any = None
        self._sub: Any = None
        self._odom: Inbox[OdometryMsg] | None = None
        self._twist = (0.0, 0.0)
        self._last_sent_s = -math.inf
        self._seen_count = 0

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> Ros2Drive:
        s = driver_settings(Ros2DriveSettings, role, settings, context)
        return cls(role, context.clock, runtime_for(context.shared), s)

    # -- topics ---------------------------------------------------------------------
    def topics(self) -> dict[str, Inbox[Any] | None]:
        """What ``uvc drivers check`` shows: topic -> inbox (None: a topic we publish)."""
        return {self.settings.odom_topic: self._odom, self.settings.cmd_vel_topic: None}

    @property
    def odom_inbox(self) -> Inbox[OdometryMsg] | None:
        return self._odom

    # -- hooks ----------------------------------------------------------------------
    def _open(self) -> None:
        node = self.runtime.acquire()
        try:
            self._pub = node.create_publisher(Twist, self.settings.cmd_vel_topic, RELIABLE_QOS)
            self._odom, self._sub = self.runtime.inbox(OdometryMsg, self.settings.odom_topic, self.clock, SENSOR_QOS)
        except BaseException:
            self.runtime.release()
            raise
        self._seen_count = 0
        self._send(0.0, 0.0)  # zero speed first, as after any connect

    def _close(self) -> None:
        try:
            self._send(0.0, 0.0)
        finally:
            self.runtime.destroy(self._pub, self._sub)
            self._pub = self._sub = None
            self.runtime.release()

    def _poll(self) -> None:
        box = self._odom
        if box is None:
            return
        got = box.latest()
        if got.count != self._seen_count and got.t_s is not None \
                and self.clock.now() - got.t_s <= self.settings.odom_timeout_s:
            self._seen_count = got.count
            self._seen()
        # keep a moving base's cmd_vel watchdog fed while the loop runs (see the module doc)
        if self._twist != (0.0, 0.0) and self.clock.now() - self._last_sent_s >= self.cmd_period_s:
            self._send(*self._twist)

    def _send(self, v_mps: float, w_radps: float) -> None:
        pub = self._pub
        if pub is None:
            raise DriverDisconnected(f"{self.name}: no cmd_vel publisher (driver not open)")
        pub.publish(twist(v_mps, w_radps))
        self._twist = (v_mps, w_radps)
        self._last_sent_s = self.clock.now()

    def _set_wheels(self, left_mps: float, right_mps: float) -> None:
        self._send(0.5 * (left_mps + right_mps), (right_mps - left_mps) / self.wheel_base_m)

    def _stop(self) -> None:
        self._send(0.0, 0.0)

    def _odometry(self) -> Odometry:
        box = self._odom
        got = box.latest() if box is not None else None
        if got is None or got.msg is None or got.t_s is None:
            return Odometry(t_s=self.clock.now())
        return odometry_of(got.msg, got.t_s)

    def _device_fault(self) -> str | None:
        box = self._odom
        if box is None:
            return None
        now = self.clock.now()
        timeout = self.settings.odom_timeout_s
        got = box.latest()
        topic = self.settings.odom_topic
        if got.t_s is None:
            opened = self._opened_at_s if self._opened_at_s is not None else now
            return f"no odometry on {topic} for {now - opened:.2f} s" if now - opened > timeout else None
        age = now - got.t_s
        return f"odometry on {topic} stale ({age:.2f} s old, timeout {timeout:g} s)" if age > timeout else None
