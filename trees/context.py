"""What a mission tree's behaviours share besides the blackboard.

Driver handles do not live on the blackboard: they are passed in a :class:`Drivers`
bundle. Decisions read the blackboard (written by the sensors behaviour); actions
use the drivers and record progress through :class:`~trees.progress.MissionProgress`.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.base import Battery, Beacon, DriveBase, Driver, Lamp, Navigator, Odometry, SafetyInputs
from drivers.clock import Clock
from trees.faultlog import RepeatLog
from trees.progress import MissionProgress

log = logging.getLogger(__name__)


@dataclass
class Drivers:
    drive: DriveBase
    lamp: Lamp
    safety: SafetyInputs
    battery: Battery | None = None
    beacon: Beacon | None = None
    #: Failures of the safe-state commands, logged once per change of state with a
    #: count (they repeat every tick while a device is gone); see trees.faultlog.
    faults: RepeatLog = field(default_factory=lambda: RepeatLog(log), repr=False, compare=False)

    def all(self) -> list[Driver]:
        return [d for d in (self.lamp, self.safety, self.drive, self.battery, self.beacon) if d is not None]

    def safe_state(self) -> None:
        """Lamp off and motors stopped, whatever else fails. Never raises."""
        for name, action in (("lamp off", self.lamp.off), ("motor stop", self.drive.stop)):
            try:
                action()
            except Exception as err:  # keep going: the other half must still happen
                self.faults.failed(name, err)
            else:
                self.faults.succeeded(name)
        self.set_beacon(False)

    def set_beacon(self, on: bool) -> None:
        """Beacon on / off where there is one. Never raises: a failed beacon shows in its
        health, which the sensors behaviour turns into a hazard."""
        if self.beacon is None:
            return
        name = "beacon on" if on else "beacon off"
        try:
            self.beacon.set(on)
        except Exception as err:
            self.faults.failed(name, err)
        else:
            self.faults.succeeded(name)


@dataclass(frozen=True)
class SafetyPolicy:
    """Arming and lamp rules (seconds of the mission clock)."""

    clear_time_s: float = 30.0
    countdown_s: float = 10.0
    warmup_s: float = 60.0
    max_continuous_on_s: float = 4 * 3600.0
    cooldown_s: float = 300.0
    unattended: bool = False
    credit_unconfirmed: bool = False
    battery_low_fraction: float = 0.10
    battery_reserve_fraction: float = 0.15
    battery_wh: float = 600.0
    #: The robot's whole power draw on a mission (W), for the battery estimate.
    robot_draw_w: float = 80.0
    hours_limit: float = 9000.0
    #: Safety inputs older than this many of the safety driver's periods are stale.
    stale_periods: float = 3.0


#: Operator commands (console keys; the headless policy stands in for ``arm``).
ARM = "arm"  # operator confirms the room is clear and the door shut
PAUSE = "pause"
RESUME = "resume"
ABORT = "abort"
SKIP = "skip"


class Operator:
    """Commands from a person (console) to the mission loop, through a queue.

    ``confirmed`` is set by an ``arm`` command received while the mission awaits
    confirmation (``awaiting_confirmation``) and consumed by that one arming; an ``arm``
    at any other time is ignored (it was not an answer to this arming's question), and
    a confirmation not used when the arming is pre-empted is dropped. The unattended
    policy confirms by itself where the mission config allows it.
    """

    def __init__(self, *, unattended: bool = False) -> None:
        self.unattended = unattended
        self._queue: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.confirmed = False
        self.paused = False
        self.abort_requested = False
        self.skip_requested = False
        self.awaiting_confirmation = False
        self._lock = threading.Lock()

    def send(self, command: str) -> None:
        if command not in (ARM, PAUSE, RESUME, ABORT, SKIP):
            raise ValueError(f"unknown operator command {command!r}")
        self._queue.put(command)

    def drain(self) -> None:
        """Apply queued commands (called by the sensors behaviour at the start of a tick)."""
        while True:
            try:
                command = self._queue.get_nowait()
            except queue.Empty:
                return
            with self._lock:
                if command == ARM:
                    if self.awaiting_confirmation:
                        self.confirmed = True
                    else:
                        log.warning("operator 'arm' ignored: the mission is not waiting for a confirmation")
                elif command == PAUSE:
                    self.paused = True
                elif command == RESUME:
                    self.paused = False
                elif command == ABORT:
                    self.abort_requested = True
                elif command == SKIP:
                    self.skip_requested = True

    def take_confirmation(self) -> bool:
        """True once per arming when the operator (or the unattended policy) confirmed."""
        with self._lock:
            if self.unattended:
                return True
            if self.confirmed:
                self.confirmed = False
                return True
            return False

    def end_awaiting(self) -> None:
        """The arming step that asked for confirmation ended: drop an unused one."""
        with self._lock:
            self.awaiting_confirmation = False
            self.confirmed = False

    def take_skip(self) -> bool:
        with self._lock:
            if self.skip_requested:
                self.skip_requested = False
                return True
            return False


@dataclass
class MissionPlan:
    """The plan as the mission drives it: stops in visiting order with their dwell."""

    plan_hash: str
    stops_xy: np.ndarray  # (n, 2) in visiting order
    dwell_s: np.ndarray  # (n,)
    legs: list[np.ndarray]  # path to each stop, in visiting order
    room: Any = None  # shapely Polygon
    reachable: Any = None  # shapely (Multi)Polygon
    extra: dict[str, Any] = field(default_factory=dict)
    not_doseable: Any = None  # shapely geometry: the room the plan does not dose (not claimed), or None


class Wakeups:
    """Times at which some behaviour next needs a tick (the dry-run skips to them)."""

    def __init__(self) -> None:
        self._times: list[float] = []

    def at(self, t_s: float) -> None:
        if math.isfinite(t_s):
            self._times.append(t_s)

    def pop_earliest(self) -> float | None:
        if not self._times:
            return None
        t = min(self._times)
        self._times.clear()
        return t


@dataclass
class MissionContext:
    """Everything behaviours need that is not a blackboard value."""

    clock: Clock
    drivers: Drivers
    policy: SafetyPolicy
    progress: MissionProgress
    operator: Operator
    plan: MissionPlan | None = None
    #: Builds a navigator for the drive base (diff-drive on hardware, sim in dry runs).
    navigator: Navigator | None = None
    #: A geodesic path from a point to a point inside the reachable region, or None.
    path_to: Callable[[tuple[float, float], tuple[float, float]], np.ndarray | None] | None = None
    #: Runs the planner (may take seconds: called from a worker thread).
    make_plan: Callable[[], MissionPlan] | None = None
    #: Re-plans extra stops for skipped area (worker thread), see trees.tour.Compensate:
    #: a list of ``(x, y, dwell_s)``, or an object with ``stops`` (that list) and
    #: ``to_json()`` (the summary journalled with them, e.g.
    #: :class:`planning.dose.compensate.CompensationPlan`).
    compensate: Callable[[MissionProgress, MissionPlan], Any] | None = None
    #: The dwell (s) the battery can still give when the compensation pass is planned
    #: (set by :class:`trees.tour.Compensate` before it calls ``compensate``; None: no
    #: battery reading). The compensation budget takes it into account.
    battery_reach_s: float | None = None
    #: Writes the report when the mission ends (mission layer).
    on_finished: Callable[[MissionProgress], None] | None = None
    dock_xy: tuple[float, float] | None = None
    start_xy: tuple[float, float] | None = None
    arrival_tolerance_m: float = 0.1
    #: A stop whose journalled dwell pose lies farther than this from its planned point
    #: dwelt outside its disc: the compensation pass covers what it left short. None:
    #: not checked (only skipped stops trigger compensation).
    position_error_m: float | None = None
    nav_retries: int = 2
    wakeups: Wakeups = field(default_factory=Wakeups)
    #: Human-readable event log for the console (bounded).
    events: list[str] = field(default_factory=list)
    #: What the robot is doing now (written by the action behaviours, read by the
    #: sensors behaviour for lamp-time accounting and by the console).
    driving: bool = False
    warming: bool = False
    at_stop: int | None = None
    #: A behaviour waits on a worker thread (planner) this tick: a dry run must not
    #: skip mission time ahead meanwhile (set each tick; the loop clears it).
    waiting_on_worker: bool = False
    #: No lamp until this time after the maximum continuous on-time was reached.
    cooldown_until_s: float = -math.inf
    #: True while :class:`~trees.lamp.KeepLampOn` holds the lamp on (set when it switched
    #: it on, cleared when it switched it off).
    lamp_held: bool = False
    #: Why the lamp is not on though the tree holds it on: set by the sensors behaviour
    #: when it stopped being commanded on behind the tree's back (the watchdog switched
    #: it off, the device lost its state), or by KeepLampOn when switching it on failed.
    #: A hazard for one tick (then arming starts over); that interval is not credited.
    lamp_lost: str | None = None
    #: Discs ``(x, y, radius_m)`` the robot's centre must keep out of: obstacles met
    #: on the way (not in the map). ``path_to`` plans around them.
    avoid_discs: list[tuple[float, float, float]] = field(default_factory=list)
    #: The tick period (s) of the loop: the lamp watchdog's unit.
    tick_period_s: float = 0.05
    #: The robot's pose in the map frame (journalled during dwells); None: the drive's
    #: odometry (the sim, or a base whose odometry is the map frame). On hardware the
    #: runner passes the navigator's ``pose`` (odometry through its localisation).
    pose_source: Callable[[], Odometry] | None = None
    #: Why dwell must not be credited now although the lamp is on at the stop (None: it
    #: may be), e.g. a localisation too uncertain for the plan's position error
    #: (:meth:`drivers.ros2.localisation.Ros2Localisation.gate`); None: no such gate.
    credit_gate: Callable[[], str | None] | None = None

    def __post_init__(self) -> None:
        # repeated safe-state failures are timed on the mission clock (sim seconds in a dry run)
        self.drivers.faults.now = self.clock.now

    def map_pose(self) -> Odometry:
        """The robot's map pose now (see ``pose_source``)."""
        return self.pose_source() if self.pose_source is not None else self.drivers.drive.odometry()

    def note(self, text: str) -> None:
        line = f"[{self.clock.now():10.1f}] {text}"
        log.info(text)
        self.events.append(line)
        if len(self.events) > 500:
            del self.events[:100]
