"""``safety.ros2``: door, motion and e-stop from ``std_msgs/Bool`` topics.

Each input has a topic and a polarity: ``door_closed_when`` is the message value that
means the door is shut, ``motion_when`` the value that means motion is seen,
``estop_pressed_when`` the value that means the e-stop is pressed. A reading's time is
its message's receipt time on the injected clock, so the tree's hazard rule sees its age
(``safety.max_input_age_s``). An input with no message yet reads ``None`` (unknown: a
hazard). The driver is ``FAULT`` while any input is older than ``stale_after_s``
(publishers of safety inputs are expected to publish periodically, not only on change):
stale inputs are unsafe.

The e-stop is seen by the tick that follows its message (the inbox is read by
:meth:`poll`, which the tree's sensors behaviour calls first thing in every tick, and that
same tick switches the lamp off: at the mission's 20 Hz, 49 ms at the 95th percentile
from the e-stop message to the lamp-off message, ``benchmarks/bench_ros2.py``).
``on_estop`` hooks, run on the executor thread as a pressed message arrives, let a caller
act sooner than the next tick (nothing in the mission uses them yet).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Annotated, Any

from pydantic import Field
from std_msgs.msg import Bool as BoolMsg

from drivers.base import SafetyInputs, SafetyReading
from drivers.clock import Clock
from drivers.registry import DriverContext, driver_settings
from drivers.ros2.runtime import RELIABLE_QOS, Inbox, Ros2Runtime, Topic, runtime_for
from drivers.settings import Bool, Expect, Settings, positive

Seconds = Annotated[float, Expect("a positive number of seconds", positive)]


class Ros2SafetySettings(Settings):
    """``[drivers.safety]`` of ``kind = "ros2"``."""

    period_s: Seconds = Field(default=0.1, description="the poll period (s)")
    door_topic: Topic = Field(default="safety/door_closed", description="std_msgs/Bool: the door")
    door_closed_when: Bool = Field(default=True, description="the value that means the door is shut")
    motion_topic: Topic = Field(default="safety/motion", description="std_msgs/Bool: the motion sensor")
    motion_when: Bool = Field(default=True, description="the value that means motion is seen")
    estop_topic: Topic = Field(default="safety/estop", description="std_msgs/Bool: the e-stop")
    estop_pressed_when: Bool = Field(default=True, description="the value that means the e-stop is pressed")
    stale_after_s: Seconds = Field(default=1.0, description="an input older than this is stale: the driver faults")


class Ros2Safety(SafetyInputs):
    """Safety inputs from three ``std_msgs/Bool`` topics (see the module doc)."""

    kind = "ros2"

    def __init__(self, name: str, clock: Clock, runtime: Ros2Runtime, settings: Ros2SafetySettings | None = None
                 ) -> None:
        s = settings if settings is not None else Ros2SafetySettings()
        super().__init__(name, clock, period_s=s.stale_after_s / 3.0)
        self.settings = s
        self.runtime = runtime
        self._boxes: dict[str, Inbox[BoolMsg]] = {}
        self._subs: list[Any] = []
        self._seen_counts: dict[str, int] = {}
        #: Called on the executor thread when an e-stop-pressed message arrives.
        self.on_estop: list[Callable[[], None]] = []

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> Ros2Safety:
        s = driver_settings(Ros2SafetySettings, role, settings, context)
        return cls(role, context.clock, runtime_for(context.shared), s)

    def _inputs(self) -> dict[str, str]:
        s = self.settings
        return {"door": s.door_topic, "motion": s.motion_topic, "estop": s.estop_topic}

    def topics(self) -> dict[str, Inbox[Any] | None]:
        return {topic: self._boxes.get(label) for label, topic in self._inputs().items()}

    def _open(self) -> None:
        self.runtime.acquire()
        try:
            for label, topic in self._inputs().items():
                box, sub = self.runtime.inbox(BoolMsg, topic, self.clock, RELIABLE_QOS)
                self._boxes[label] = box
                self._subs.append(sub)
            self._boxes["estop"].on_message.append(self._estop_message)
        except BaseException:
            self.runtime.destroy(*self._subs)
            self.runtime.release()
            raise
        self._seen_counts = {}

    def _estop_message(self, msg: BoolMsg) -> None:
        if bool(msg.data) == self.settings.estop_pressed_when:
            for hook in list(self.on_estop):
                hook()

    def _close(self) -> None:
        self.runtime.destroy(*self._subs)
        self._subs = []
        self._boxes = {}
        self.runtime.release()

    def _poll(self) -> None:
        # seen: every input has a message no older than stale_after_s
        now = self.clock.now()
        fresh = True
        for label, box in self._boxes.items():
            got = box.latest()
            if got.t_s is None or now - got.t_s > self.settings.stale_after_s:
                fresh = False
            self._seen_counts[label] = got.count
        if fresh and self._boxes:
            self._seen()

    def _value(self, label: str, when: bool) -> tuple[bool | None, float | None]:
        box = self._boxes.get(label)
        if box is None:
            return None, None
        got = box.latest()
        if got.msg is None:
            return None, None
        return bool(got.msg.data) == when, got.t_s

    def _reading(self) -> SafetyReading:
        s = self.settings
        door, door_s = self._value("door", s.door_closed_when)
        motion, motion_s = self._value("motion", s.motion_when)
        estop, estop_s = self._value("estop", s.estop_pressed_when)
        return SafetyReading(door_closed=door, door_read_s=door_s, motion=motion, motion_read_s=motion_s,
                             estop_pressed=estop, estop_read_s=estop_s)

    def _device_fault(self) -> str | None:
        now = self.clock.now()
        stale: list[str] = []
        for label, topic in self._inputs().items():
            box = self._boxes.get(label)
            if box is None:
                continue
            age = box.age_s()
            opened = self._opened_at_s if self._opened_at_s is not None else now
            if age is None:
                if now - opened > self.settings.stale_after_s:
                    stale.append(f"{label} ({topic}): no message for {now - opened:.2f} s")
            elif age > self.settings.stale_after_s:
                stale.append(f"{label} ({topic}): {age:.2f} s old")
        return ("stale input: " + ", ".join(stale)) if stale else None
