"""Benchmark of the sim world and the navigators: sim-seconds per wall-second.

A control loop like the mission's: every tick it updates the navigator (which polls
the drive), polls the lamp, safety and battery drivers and steps the world by the tick
period. Phases, in the HRI lab room (``sim_fixtures/maps/hri_lab_polygon.geojson``):

* ``drive, pure pursuit, 20 Hz``: :class:`DiffDriveNavigator` over :class:`SimDrive`
  along shortest paths through 12 stops (paths from the test helper's visibility graph);
* ``dwell, lamp on, 20 Hz``: one hour at a stop with the lamp on;
* ``drive, sim navigator, 1 Hz`` and ``dwell, lamp on, 1 Hz``: the same with the
  teleporting :class:`SimNavigator` and a 1 s tick (a fast dry run);
* ``world.step only, idle, 20 Hz``: the world's own cost per tick.

    python benchmarks/bench_sim.py
"""

from __future__ import annotations

import functools
import json
import logging
import sys
import time
from collections.abc import Callable
from itertools import pairwise
from pathlib import Path

import numpy as np
from shapely.geometry import Point, shape

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from drivers.base import Navigator, NavState  # noqa: E402
from drivers.clock import SimClock  # noqa: E402
from drivers.navigator import DiffDriveNavigator  # noqa: E402
from drivers.sim.devices import sim_drivers  # noqa: E402
from drivers.sim.navigator import SimNavigator  # noqa: E402
from drivers.sim.world import SimWorld  # noqa: E402
from tests.test_navigator import PathMaker  # noqa: E402

log = logging.getLogger(__name__)


def _room() -> object:
    data = json.loads((REPO / "sim_fixtures/maps/hri_lab_polygon.geojson").read_text())
    return shape(data["features"][0]["geometry"])


def _stops(free: object, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = free.bounds  # type: ignore[attr-defined]
    out: list[np.ndarray] = []
    while len(out) < n:
        p = rng.uniform([x0, y0], [x1, y1])
        if free.contains(Point(p)):  # type: ignore[attr-defined]
            out.append(p)
    return out


class Rig:
    def __init__(self, room: object, start: np.ndarray) -> None:
        self.world = SimWorld(SimClock(), room, start_pose=(float(start[0]), float(start[1]), 0.0))  # type: ignore[arg-type]
        self.drivers = sim_drivers(self.world)
        for d in self.drivers.values():
            d.open()

    def tick(self, dt_s: float, nav: Navigator | None) -> NavState | None:
        state = nav.update().state if nav is not None else None
        self.drivers["lamp"].poll()
        self.drivers["safety"].poll()
        self.drivers["battery"].poll()
        self.world.step(dt_s)
        return state


def _timed(fn: Callable[[], int]) -> tuple[float, int]:
    t0 = time.perf_counter()
    ticks = fn()
    return time.perf_counter() - t0, ticks


def main() -> None:
    logging.basicConfig(level=logging.WARNING)
    room = _room()
    maker = PathMaker(room)  # type: ignore[arg-type]
    stops = _stops(maker.free, 12, seed=3)
    paths: list[np.ndarray] = []
    for a, b in pairwise(stops):
        paths.append(maker.path(a, b))
    rows: list[tuple[str, float, float, int]] = []

    def drive_phase(make_nav: Callable[[Rig], Navigator], dt_s: float, rig: Rig) -> int:
        nav = make_nav(rig)
        ticks = 0
        for path in paths:
            nav.start(path)
            while rig.tick(dt_s, nav) is NavState.RUNNING:
                ticks += 1
            if nav.update().state is not NavState.SUCCEEDED:
                raise SystemExit(f"navigation failed: {nav.update()}")
        return ticks

    def dwell_phase(dt_s: float, rig: Rig) -> int:
        rig.drivers["lamp"].on()
        n = round(3600.0 / dt_s)
        for _ in range(n):
            rig.tick(dt_s, None)
        rig.drivers["lamp"].off()
        return n

    for label, dt_s, make_nav in (
        ("drive, pure pursuit, 20 Hz", 0.05, lambda r: DiffDriveNavigator(r.drivers["drive"])),  # type: ignore[arg-type]
        ("drive, sim navigator, 1 Hz", 1.0, lambda r: SimNavigator(r.world)),
    ):
        rig = Rig(room, stops[0])
        t0 = rig.world.clock.now()
        wall, ticks = _timed(functools.partial(drive_phase, make_nav, dt_s, rig))
        rows.append((label, rig.world.clock.now() - t0, wall, ticks))
        if rig.world.collisions:
            raise SystemExit(f"{label}: {rig.world.collisions} collisions")
        hz = "20 Hz" if dt_s < 1 else "1 Hz"
        t0 = rig.world.clock.now()
        wall, ticks = _timed(functools.partial(dwell_phase, dt_s, rig))
        rows.append((f"dwell, lamp on, {hz}", rig.world.clock.now() - t0, wall, ticks))

    world = SimWorld(SimClock(), room, start_pose=(float(stops[0][0]), float(stops[0][1]), 0.0))  # type: ignore[arg-type]

    def idle() -> int:
        for _ in range(72000):
            world.step(0.05)
        return 72000

    wall, ticks = _timed(idle)
    rows.append(("world.step only, idle, 20 Hz", 3600.0, wall, ticks))

    print(f"{'phase':32} {'sim s':>9} {'wall s':>8} {'sim/wall':>10} {'ticks':>7} {'us/tick':>8}")
    for label, sim_s, wall_s, ticks in rows:
        per_tick_us = 1e6 * wall_s / max(ticks, 1)
        print(f"{label:32} {sim_s:9.1f} {wall_s:8.3f} {sim_s / wall_s:10.0f} {ticks:7d} {per_tick_us:8.1f}")


if __name__ == "__main__":
    main()
