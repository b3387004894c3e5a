"""What the mission loop publishes to a user interface, and how the UI talks back.

The control loop never waits on the UI: after each tick (at most ``publish_hz``) it
replaces the latest :class:`MissionSnapshot`; the UI reads the latest one when it
redraws and sends commands with :meth:`MissionController.send` (a queue the loop
drains at its next tick). Snapshots are immutable plain data, safe to hand across
threads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol


@dataclass(frozen=True)
class DriverHealthView:
    name: str
    kind: str
    state: str  # "ok", "fault", "disconnected", "closed"
    reason: str = ""


@dataclass(frozen=True)
class StopView:
    x_m: float
    y_m: float
    planned_s: float
    delivered_s: float
    status: str  # pending, active, done, skipped

    @property
    def remaining_s(self) -> float:
        return max(0.0, self.planned_s - self.delivered_s)


@dataclass(frozen=True)
class MissionStatic:
    """What does not change during a run (sent once)."""

    name: str
    room_rings: tuple[tuple[tuple[float, float], ...], ...]  # exterior first, then holes
    legs: tuple[tuple[tuple[float, float], ...], ...]  # route polylines, visiting order
    dry_run: bool
    run_dir: str


@dataclass(frozen=True)
class MissionSnapshot:
    t_s: float  # mission clock
    wall_s: float
    seq: int  # increases with every published snapshot
    phase: str  # the running behaviour's name, e.g. "Dwell", "Countdown"
    outcome: str | None
    lamp_commanded: str  # "on" / "off"
    lamp_state: str  # "on" / "off" / "unknown"
    hazards: tuple[str, ...]
    door_closed: bool | None
    motion: bool | None
    estop_pressed: bool | None
    battery_fraction: float | None
    battery_volts: float | None
    drivers: tuple[DriverHealthView, ...]
    pose_xy_yaw: tuple[float, float, float]
    stops: tuple[StopView, ...]
    current_stop: int | None
    awaiting_confirmation: bool
    paused: bool
    tree_text: str  # py_trees' unicode rendering with statuses
    events: tuple[str, ...] = field(default_factory=tuple)  # most recent last

    @property
    def lamp_on(self) -> bool:
        return self.lamp_commanded == "on" or self.lamp_state == "on"

    @property
    def finished(self) -> bool:
        return self.outcome is not None


class MissionController(Protocol):
    """The UI's handle on a running mission (see :mod:`mission.runner`)."""

    static: MissionStatic

    def start(self) -> None:
        """Start the mission loop in its own thread (returns at once)."""

    def latest(self) -> MissionSnapshot | None:
        """The most recent snapshot (None before the first tick)."""

    def send(self, command: str) -> None:
        """Queue an operator command: "arm", "pause", "resume", "abort", "skip"."""

    def shutdown(self) -> None:
        """Stop the loop: lamp off, motors stopped, journal closed. Idempotent; safe to
        call from any thread, including when the UI crashes."""

    def finished(self) -> bool: ...
