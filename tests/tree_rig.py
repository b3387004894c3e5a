"""A test rig for the mission tree: sim world + sim drivers + navigator + SimClock.

:func:`make_rig` builds a :class:`~trees.context.MissionContext` on a
:class:`~drivers.sim.world.SimWorld` of a small room (a 6 x 4 m rectangle with one square
pillar), opens one sim driver per role, gives the mission a hand-made
:class:`~trees.context.MissionPlan` of three stops whose legs are geodesic paths in the
reachable region (``room.buffer(-REGION_MARGIN_M)``), and builds the tree with
:func:`trees.build.create_root` inside a :class:`~trees.runtime.MissionTicker`.

:meth:`TreeRig.tick` steps the world (and so the sim clock) by a fixed ``dt_s`` and
ticks the tree once, then records what a test asserts on: the statuses, the tip, the
lamp (commanded and energised), the beacon, the motor commands, the delivered dwell
per stop and the hazards. ``dt_s`` defaults to 1/16 s, exact in binary, so that
every clock reading is an exact multiple of it and dwell sums are exact.

The lamp is a :class:`RecordingLamp`: every ``on`` / ``off`` sent to the device is
logged with the tick it happened in and the physical safety inputs at that moment.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any

import numpy as np
import py_trees
import pytest
from py_trees.common import Status
from shapely.geometry import Polygon, box

from drivers.base import LampState, Navigator
from drivers.clock import SimClock
from drivers.navigator import DiffDriveNavigator, PursuitSettings
from drivers.sim.devices import SimBattery, SimBeacon, SimDrive, SimLamp, SimSafety
from drivers.sim.navigator import SimNavigator
from drivers.sim.world import RobotSpec, SimWorld
from planning.route.geodesic import GeodesicGraph
from planning.route.planner import MotionLimits, travel_time_s
from trees.build import create_root
from trees.context import Drivers, MissionContext, MissionPlan, Operator, SafetyPolicy
from trees.progress import MissionProgress, StopProgress
from trees.runtime import MissionTicker

log = logging.getLogger(__name__)

#: The tick period of the rig (s): exact in binary.
DT_S = 1.0 / 16.0
ROOM: Polygon = Polygon(
    [(0.0, 0.0), (6.0, 0.0), (6.0, 4.0), (0.0, 4.0)],
    holes=[list(box(2.8, 1.8, 3.2, 2.2).exterior.coords)],
)
ROBOT_RADIUS_M = 0.4
#: The reachable region is the room eroded by this (robot radius plus a margin).
REGION_MARGIN_M = 0.45
START_XY = (1.0, 1.0)
#: Stops in visiting order: the leg from the first to the second and the way home
#: from the last go round the pillar.
STOPS_XY: tuple[tuple[float, float], ...] = ((1.5, 3.0), (4.5, 1.0), (4.5, 3.0))
DWELL_S: tuple[float, ...] = (4.0, 6.0, 5.0)

#: Short arming times (multiples of DT_S) so a whole mission takes a few thousand ticks.
FAST_POLICY = SafetyPolicy(
    clear_time_s=2.0,
    countdown_s=1.0,
    warmup_s=1.0,
    max_continuous_on_s=4 * 3600.0,
    cooldown_s=3.0,
    unattended=True,
)


@pytest.fixture(autouse=True)
def clean_blackboard() -> Iterator[None]:
    """Every test starts (and ends) with an empty py_trees blackboard, no activity stream."""
    py_trees.blackboard.Blackboard.clear()
    py_trees.blackboard.Blackboard.disable_activity_stream()
    yield
    py_trees.blackboard.Blackboard.clear()
    py_trees.blackboard.Blackboard.disable_activity_stream()


@dataclass(frozen=True)
class LampCommand:
    """One command sent to the lamp device."""

    tick: int  # the rig tick it was sent in (0 before the first tick)
    t_s: float
    on: bool
    inputs: dict[str, bool]  # the world's physical safety inputs at that moment


class RecordingLamp(SimLamp):
    """A sim lamp that logs every command sent to the device."""

    def __init__(self, name: str, world: SimWorld, **kwargs: Any) -> None:
        super().__init__(name, world, **kwargs)
        self.commands: list[LampCommand] = []
        self.tick_index = 0

    def _log(self, on: bool) -> None:
        self.commands.append(LampCommand(self.tick_index, self.clock.now(), on, self.world.inputs()))

    def _on(self) -> None:
        self._log(True)
        super()._on()

    def _off(self) -> None:
        self._log(False)
        super()._off()


class RecordingSink:
    """A :class:`~trees.progress.ProgressSink` that keeps every event in memory."""

    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def record(self, event: str, fields: dict[str, Any], *, durable: bool) -> None:
        self.events.append((event, dict(fields)))

    def of(self, event: str) -> list[dict[str, Any]]:
        return [f for e, f in self.events if e == event]


@dataclass(frozen=True)
class TickRecord:
    """What one tick left behind."""

    index: int
    t_s: float
    status: Status
    tip: str | None
    lamp_commanded: LampState
    lamp_energised: bool
    beacon_on: bool
    wheels: tuple[float, float]
    delivered_s: tuple[float, ...]
    hazards: tuple[str, ...]
    outcome: str | None


class GeodesicPaths:
    """``path_to`` for the mission: shortest paths in the reachable region."""

    def __init__(self, region: Any) -> None:
        self.region = region
        self.graph = GeodesicGraph(region)
        self.calls = 0

    def __call__(self, a: tuple[float, float], b: tuple[float, float]) -> np.ndarray | None:
        self.calls += 1
        dist = self.graph.distances(np.array([a, b], dtype=float))
        if not np.isfinite(dist[0, 1]):
            return None
        return self.graph.path(0, 1)


@dataclass
class TreeRig:
    clock: SimClock
    world: SimWorld
    lamp: RecordingLamp
    drivers: Drivers
    ctx: MissionContext
    root: py_trees.composites.Parallel
    ticker: MissionTicker
    sink: RecordingSink
    dt_s: float
    plan: MissionPlan
    paths: GeodesicPaths
    history: list[TickRecord] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._bb = py_trees.blackboard.Client(name="tree rig")
        self._bb.register_key(key="hazards", access=py_trees.common.Access.READ)

    # -- ticking -------------------------------------------------------------------
    def tick(self, *, step: bool = True) -> TickRecord:
        """Step the world by ``dt_s`` (unless ``step`` is False), then tick the tree once."""
        if step:
            self.world.step(self.dt_s)
        self.lamp.tick_index = len(self.history) + 1
        self.ticker.tick()
        record = self._record()
        self.history.append(record)
        return record

    def tick_n(self, n: int) -> list[TickRecord]:
        return [self.tick() for _ in range(n)]

    def tick_until(self, cond: Callable[[TreeRig], bool], *, max_ticks: int = 20000, what: str = "") -> TickRecord:
        """Tick until ``cond(rig)`` holds after a tick; fail the test after ``max_ticks``."""
        for _ in range(max_ticks):
            record = self.tick()
            if cond(self):
                return record
        raise AssertionError(
            f"not reached in {max_ticks} ticks: {what or cond!r}; tip {self.tip()!r}, t {self.clock.now():.3f} s,"
            f" outcome {self.progress.outcome!r}, events {self.ctx.events[-5:]}"
        )

    def tick_until_tip(self, name: str, *, max_ticks: int = 20000) -> TickRecord:
        return self.tick_until(lambda r: r.tip() == name, max_ticks=max_ticks, what=f"tip {name!r}")

    def run_to_end(self, *, max_ticks: int = 50000) -> TickRecord:
        return self.tick_until(lambda r: r.ticker.done(), max_ticks=max_ticks, what="the end of the mission")

    def _record(self) -> TickRecord:
        return TickRecord(
            index=len(self.history) + 1,
            t_s=self.clock.now(),
            status=self.ticker.status,
            tip=self.tip(),
            lamp_commanded=self.lamp.commanded(),
            lamp_energised=self.world.lamp_energised,
            beacon_on=self.world.beacon_on,
            wheels=self.world.commanded_wheels(),
            delivered_s=tuple(s.delivered_s for s in self.progress.stops),
            hazards=tuple(self.hazards()),
            outcome=self.progress.outcome,
        )

    # -- queries -------------------------------------------------------------------
    @property
    def progress(self) -> MissionProgress:
        return self.ctx.progress

    def tip(self) -> str | None:
        tip = self.ticker.tree.tip()
        return None if tip is None else tip.name

    def hazards(self) -> list[str]:
        """The hazards the sensors behaviour published in the last tick."""
        try:
            return list(self._bb.hazards)
        except KeyError:  # not ticked yet
            return []

    def delivered(self) -> list[float]:
        return [s.delivered_s for s in self.progress.stops]

    def lamp_on(self) -> bool:
        return self.world.lamp_energised

    def node(self, name: str) -> py_trees.behaviour.Behaviour:
        """The (first) tree node called ``name``."""
        for node in self.root.iterate():
            if node.name == name:
                return node
        raise KeyError(name)

    def lamp_on_commands(self) -> list[LampCommand]:
        return [c for c in self.lamp.commands if c.on]

    def close(self) -> None:
        self.ticker.shutdown()
        for driver in self.drivers.all():
            driver.close()

    def __enter__(self) -> TreeRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_plan(stops_xy: tuple[tuple[float, float], ...] = STOPS_XY, dwell_s: tuple[float, ...] = DWELL_S,
              start_xy: tuple[float, float] = START_XY) -> tuple[MissionPlan, GeodesicPaths]:
    """A hand-made plan: the stops in the given order, legs = geodesic paths between them."""
    region = ROOM.buffer(-REGION_MARGIN_M)
    paths = GeodesicPaths(region)
    stops = np.asarray(stops_xy, dtype=float)
    points = [start_xy, *[(float(x), float(y)) for x, y in stops]]
    legs: list[np.ndarray] = []
    for a, b in pairwise(points):
        leg = paths(a, b)
        if leg is None:
            raise ValueError(f"rig plan: no path from {a} to {b}")
        legs.append(leg)
    travel_s = sum(travel_time_s(leg, MotionLimits()) for leg in legs)
    plan = MissionPlan(
        plan_hash="rig-plan",
        stops_xy=stops,
        dwell_s=np.asarray(dwell_s, dtype=float),
        legs=legs,
        room=ROOM,
        reachable=region,
        extra={"travel_s": travel_s},
    )
    return plan, paths


def make_rig(
    *,
    policy: SafetyPolicy = FAST_POLICY,
    navigator: str = "sim",
    unattended: bool | None = None,
    dt_s: float = DT_S,
    stops_xy: tuple[tuple[float, float], ...] = STOPS_XY,
    dwell_s: tuple[float, ...] = DWELL_S,
    battery_fraction: float = 1.0,
    compensate: Callable[[MissionProgress, MissionPlan], list[tuple[float, float, float]]] | None = None,
    nav_retries: int = 2,
    max_hold_s: float = math.inf,
    lamp_period_s: float = 0.1,
) -> TreeRig:
    """Build and open everything; the tree has not been ticked yet."""
    clock = SimClock()
    world = SimWorld(
        clock,
        ROOM,
        start_pose=(START_XY[0], START_XY[1], 0.0),
        robot=RobotSpec(radius_m=ROBOT_RADIUS_M, wheel_accel_mps2=None),
        battery_fraction=battery_fraction,
    )
    lamp = RecordingLamp("lamp", world, period_s=lamp_period_s)
    drivers = Drivers(
        drive=SimDrive("drive", world),
        lamp=lamp,
        safety=SimSafety("safety", world),
        battery=SimBattery("battery", world),
        beacon=SimBeacon("beacon", world),
    )
    for driver in drivers.all():
        driver.open()
    plan, paths = make_plan(stops_xy, dwell_s)
    world.set_stops(plan.stops_xy)
    nav: Navigator
    if navigator == "sim":
        nav = SimNavigator(world, speed_mps=0.5, turn_rate_radps=2.0)
    elif navigator == "diff":
        nav = DiffDriveNavigator(drivers.drive, clock, PursuitSettings(poll_drive=False))
    else:
        raise ValueError(f"navigator must be 'sim' or 'diff', got {navigator!r}")
    sink = RecordingSink()
    progress = MissionProgress(
        run_id="rig",
        plan_hash=plan.plan_hash,
        stops=[
            StopProgress(index=i, x_m=float(x), y_m=float(y), planned_s=float(t))
            for i, ((x, y), t) in enumerate(zip(plan.stops_xy, plan.dwell_s, strict=True))
        ],
        sink=sink,
    )
    operator = Operator(unattended=policy.unattended if unattended is None else unattended)
    ctx = MissionContext(
        clock=clock,
        drivers=drivers,
        policy=policy,
        progress=progress,
        operator=operator,
        plan=plan,
        navigator=nav,
        path_to=paths,
        compensate=compensate,
        dock_xy=START_XY,
        start_xy=START_XY,
        nav_retries=nav_retries,
        tick_period_s=dt_s,
    )
    root = create_root(ctx, max_hold_s=max_hold_s)
    ticker = MissionTicker(root, ctx)
    return TreeRig(clock, world, lamp, drivers, ctx, root, ticker, sink, dt_s, plan, paths)


def first(records: list[TickRecord], cond: Callable[[TickRecord], bool]) -> TickRecord | None:
    return next((r for r in records if cond(r)), None)
