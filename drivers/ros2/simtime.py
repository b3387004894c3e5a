"""ROS time as the mission's injected clock (``[ros2] use_sim_time = true``).

In simulation (Gazebo, or the test robot node, :mod:`drivers.ros2.testbot`) the simulator
publishes ``/clock`` (``rosgraph_msgs/Clock``) and every node runs on it (``use_sim_time``).
:class:`RosClock` is a :class:`~drivers.clock.Clock` reading the latest ``/clock``: the
mission's dwell, timeouts and heartbeats follow the simulation, so a simulator running
faster than real time runs a whole mission (hours of dwell) in seconds of wall time, with
the same code as on a robot. Why this and not lock-step: the mission loop keeps its real
pacing (ticks every wall period, the lamp watchdog on wall time) and only the mission's
notion of time changes, exactly as for any ROS node with ``use_sim_time``.

The clock never runs backwards (a simulator restart is held at the last time seen).
:meth:`RosClock.now` waits, the first time, up to ``wait_s`` of wall time for a ``/clock``
message and raises :class:`~drivers.errors.DriverConfigError` if none comes.
:meth:`RosClock.sleep` waits for ROS time to advance (at most ``duration_s`` times
``max_wall_factor`` of wall time, so a stopped simulator cannot hang a caller).
"""

from __future__ import annotations

import threading
from typing import Any

from rosgraph_msgs.msg import Clock as ClockMsg

from drivers.errors import DriverConfigError
from drivers.ros2.runtime import RELIABLE_QOS, Ros2Runtime


class RosClock:
    """The latest ``/clock`` as a :class:`~drivers.clock.Clock` (see the module doc)."""

    def __init__(self, runtime: Ros2Runtime, *, topic: str = "/clock", wait_s: float = 10.0,
                 max_wall_factor: float = 2.0, config_file: str | None = None) -> None:
        self.config_file = config_file
        self.runtime = runtime
        self.topic = topic
        self.wait_s = float(wait_s)
        self.max_wall_factor = float(max_wall_factor)
        self._cond = threading.Condition()
        self._t: float | None = None
        self._sub: Any = None
        self._count = 0
        self._gave_up = False

    def open(self) -> None:
        if self._sub is not None:
            return
        node = self.runtime.acquire()
        self._sub = node.create_subscription(ClockMsg, self.topic, self._on_clock, RELIABLE_QOS)

    def close(self) -> None:
        if self._sub is None:
            return
        self.runtime.destroy(self._sub)
        self._sub = None
        self.runtime.release()

    @property
    def messages(self) -> int:
        return self._count

    def _on_clock(self, msg: ClockMsg) -> None:
        t = float(msg.clock.sec) + 1e-9 * float(msg.clock.nanosec)
        with self._cond:
            self._count += 1
            if self._t is None or t > self._t:
                self._t = t
            self._cond.notify_all()

    def wait_ready(self) -> None:
        """Wait (once, up to ``wait_s`` of wall time) for the first ``/clock``; raise the
        one-line :class:`DriverConfigError` if none came (then every :meth:`now` raises it
        at once)."""
        with self._cond:
            if self._t is None and not self._gave_up:
                self.open()
                self._cond.wait_for(lambda: self._t is not None, timeout=self.wait_s)
                self._gave_up = self._t is None
            if self._t is None:
                raise DriverConfigError(
                    f"no {self.runtime.resolve(self.topic)} message within {self.wait_s:g} s: use_sim_time needs a"
                    " simulator publishing it (or set ros2.use_sim_time = false)", file=self.config_file,
                    field="ros2.use_sim_time", value=True)

    def now(self) -> float:
        with self._cond:
            if self._t is None:
                self.wait_ready()
            if self._t is None:
                raise RuntimeError("no ROS time")
            return self._t

    def sleep(self, duration_s: float) -> None:
        if duration_s <= 0:
            return
        target = self.now() + duration_s
        with self._cond:
            self._cond.wait_for(lambda: self._t is not None and self._t >= target,
                                timeout=duration_s * self.max_wall_factor)

