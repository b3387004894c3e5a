"""``lamp.ros2``: a lamp switched by another node: ``std_msgs/Bool`` commands out on
``command_topic`` (``true`` = on), the lamp's state (``std_msgs/Bool``, ``true`` = lit)
in on ``state_topic``.

The command is published at once and repeated every ``period_s`` from :meth:`poll`, so
the lamp node can run a watchdog of its own (switch off when commands stop: the mission
process hung or died). The read-back is the last state message; it reads ``UNKNOWN``
while none came or the last is older than ``state_timeout_s`` (then the driver is
``FAULT`` too: the tree's hazard rule keeps the lamp off). :meth:`off` publishes ``false``
at once whatever else happens (also on close).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import Field
from std_msgs.msg import Bool as BoolMsg

from drivers.base import Lamp, LampState
from drivers.clock import Clock
from drivers.errors import DriverDisconnected
from drivers.registry import DriverContext, driver_settings
from drivers.ros2.runtime import RELIABLE_QOS, Inbox, Ros2Runtime, Topic, runtime_for
from drivers.settings import Expect, Settings, non_negative, positive

Seconds = Annotated[float, Expect("a positive number of seconds", positive)]


class Ros2LampSettings(Settings):
    """``[drivers.lamp]`` of ``kind = "ros2"``."""

    period_s: Seconds = Field(default=0.1, description="the command is repeated at this period (s)")
    command_topic: Topic = Field(default="lamp/command", description="std_msgs/Bool out: true = on")
    state_topic: Topic = Field(default="lamp/state", description="std_msgs/Bool in: true = lit")
    state_timeout_s: Seconds = Field(default=1.0, description="a state older than this is stale: unknown, fault")
    lamp_hours: Annotated[float, Expect("a number >= 0", non_negative)] = Field(
        default=0.0, description="the lamp's hours at the start"
    )


def bool_msg(value: bool) -> BoolMsg:
    msg = BoolMsg()
    msg.data = bool(value)
    return msg


class Ros2Lamp(Lamp):
    """A lamp behind a command topic and a state topic (see the module doc)."""

    kind = "ros2"

    def __init__(self, name: str, clock: Clock, runtime: Ros2Runtime, settings: Ros2LampSettings | None = None) -> None:
        s = settings if settings is not None else Ros2LampSettings()
        super().__init__(name, clock, period_s=s.state_timeout_s / 3.0, lamp_hours=s.lamp_hours)
        self.settings = s
        self.runtime = runtime
        self._pub: Any = None
        self._sub: Any = None
        self._state: Inbox[BoolMsg] | None = None
        self._last_sent_s = -math.inf
        self._seen_count = 0

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> Ros2Lamp:
        s = driver_settings(Ros2LampSettings, role, settings, context)
        return cls(role, context.clock, runtime_for(context.shared), s)

    def topics(self) -> dict[str, Inbox[Any] | None]:
        return {self.settings.state_topic: self._state, self.settings.command_topic: None}

    def _open(self) -> None:
        node = self.runtime.acquire()
        try:
            self._pub = node.create_publisher(BoolMsg, self.settings.command_topic, RELIABLE_QOS)
            self._state, self._sub = self.runtime.inbox(BoolMsg, self.settings.state_topic, self.clock, RELIABLE_QOS)
        except BaseException:
            self.runtime.release()
            raise
        self._seen_count = 0
        self._send(False)

    def _close(self) -> None:
        try:
            self._send(False)
        finally:
            self.runtime.destroy(self._pub, self._sub)
            self._pub = self._sub = None
            self.runtime.release()

    def _send(self, on: bool) -> None:
        pub = self._pub
        if pub is None:
            raise DriverDisconnected(f"{self.name}: no lamp command publisher (driver not open)")
        pub.publish(bool_msg(on))
        self._last_sent_s = self.clock.now()

    def _on(self) -> None:
        self._send(True)

    def _off(self) -> None:
        self._send(False)

    def _poll(self) -> None:
        box = self._state
        if box is not None:
            got = box.latest()
            if got.count != self._seen_count and got.t_s is not None \
                    and self.clock.now() - got.t_s <= self.settings.state_timeout_s:
                self._seen_count = got.count
                self._seen()
        if self.clock.now() - self._last_sent_s >= self.settings.period_s:
            self._send(self.commanded() is LampState.ON)

    def _read_back(self) -> LampState:
        box = self._state
        if box is None:
            return LampState.UNKNOWN
        got = box.latest()
        if got.msg is None or got.t_s is None or self.clock.now() - got.t_s > self.settings.state_timeout_s:
            return LampState.UNKNOWN
        return LampState.ON if got.msg.data else LampState.OFF

    def _device_fault(self) -> str | None:
        box = self._state
        if box is None:
            return None
        now = self.clock.now()
        age = box.age_s()
        timeout = self.settings.state_timeout_s
        if age is None:
            opened = self._opened_at_s if self._opened_at_s is not None else now
            return f"no lamp state on {self.settings.state_topic} for {now - opened:.2f} s" \
                if now - opened > timeout else None
        return f"lamp state on {self.settings.state_topic} stale ({age:.2f} s old)" if age > timeout else None
