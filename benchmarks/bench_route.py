"""Benchmark of the route planner: visibility graph, geodesic matrix, tour, paths.

Scenes (fixed seeds):

* ``furnished``: a 20 x 15 m room with 20 pieces of furniture (rectangles and round
  tables, at least 1 m apart) eroded by a robot radius of 0.4 m, so the reachable
  region has 20 holes with rounded corners; 300 random stops in it.
* ``hri_lab``: the fixture room ``sim_fixtures/maps/hri_lab_polygon.geojson`` eroded
  by 0.4 m; 300 random stops.

Stages: ``build`` (GeodesicGraph), ``matrix`` (distances of start + stops), ``tour``
(plan_tour), ``paths`` (one shortest path and its travel time per leg), their sum, and
``plan_route`` end to end. Times are the best of ``--repeat`` runs. The acceptance
budget is 2 s for tour and paths on the furnished room (graph and matrix included);
the exit code is 1 if it is exceeded. Every leg is checked inside the region.

    python benchmarks/bench_route.py [--repeat 3] [--stops 300]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np
import shapely
from shapely.geometry import LineString, Point, box

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planning.route.geodesic import GeodesicGraph  # noqa: E402
from planning.route.planner import MotionLimits, plan_route, travel_time_s  # noqa: E402
from planning.route.stop_order import plan_tour  # noqa: E402

BUDGET_S = 2.0
ROBOT_RADIUS_M = 0.4
T = TypeVar("T")


def furnished_room(seed: int = 2020, n_holes: int = 20) -> shapely.Polygon:
    rng = np.random.default_rng(seed)
    room = box(0.0, 0.0, 20.0, 15.0)
    inner = room.buffer(-0.9)
    holes: list[shapely.Geometry] = []
    while len(holes) < n_holes:
        x, y = rng.uniform(1.0, 19.0), rng.uniform(1.0, 14.0)
        if rng.random() < 0.5:
            w, h = rng.uniform(0.4, 2.0), rng.uniform(0.4, 1.2)
            hole = box(x - w / 2, y - h / 2, x + w / 2, y + h / 2)
        else:
            hole = Point(x, y).buffer(rng.uniform(0.2, 0.5), quad_segs=8)
        if inner.contains(hole) and all(hole.distance(o) >= 1.0 for o in holes):
            holes.append(hole)
    return room.difference(shapely.union_all(holes)).buffer(-ROBOT_RADIUS_M)


def hri_lab() -> shapely.Polygon:
    path = REPO / "sim_fixtures" / "maps" / "hri_lab_polygon.geojson"
    feature = json.loads(path.read_text())["features"][0]
    return shapely.geometry.shape(feature["geometry"]).buffer(-ROBOT_RADIUS_M)


def random_points(region: shapely.Geometry, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = region.bounds
    out = np.zeros((0, 2))
    while len(out) < n:
        c = rng.uniform((x0, y0), (x1, y1), size=(4 * n, 2))
        out = np.vstack((out, c[shapely.contains_xy(region, c[:, 0], c[:, 1])]))
    return out[:n]


def best_of(repeat: int, fn: Callable[[], T]) -> tuple[float, T]:
    best = float("inf")
    result: T | None = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    assert result is not None
    return best, result


def run_scene(name: str, region: shapely.Geometry, n_stops: int, repeat: int) -> dict[str, float]:
    pts = random_points(region, n_stops + 1, seed=7)
    start, stops = pts[0], pts[1:]
    limits = MotionLimits()

    t_build, graph = best_of(repeat, lambda: GeodesicGraph(region))
    t_matrix, dist = best_of(repeat, lambda: graph.distances(pts))
    t_tour, tour = best_of(repeat, lambda: plan_tour(dist, start=0))

    def paths() -> list[np.ndarray]:
        out = []
        heading = None
        for a, b in zip([0, *tour.order[:-1]], tour.order, strict=True):
            path = graph.path(a, b)
            travel_time_s(path, limits, initial_heading_rad=heading)
            step = path[-1] - path[-2]
            heading = float(np.arctan2(step[1], step[0]))
            out.append(path)
        return out

    t_paths, legs = best_of(repeat, paths)
    t_route, route = best_of(repeat, lambda: plan_route(region, stops, start))

    closed = region.buffer(1e-9)
    outside = sum(not closed.covers(LineString(p)) for p in legs if len(p) >= 2)
    outside += sum(not closed.covers(LineString(leg.path_xy)) for leg in route.legs if leg.length_m > 0)
    polys = [region] if isinstance(region, shapely.Polygon) else list(region.geoms)
    n_holes = sum(len(p.interiors) for p in polys)
    n_vertices = sum(len(r.coords) - 1 for p in polys for r in (p.exterior, *p.interiors))

    total = t_build + t_matrix + t_tour + t_paths
    print(f"\n{name}: {n_holes} holes, {n_vertices} vertices, {len(graph.node_xy)} reflex nodes, "
          f"{n_stops} stops")
    print(f"  {'stage':<12}{'time (s)':>10}")
    for stage, t in (
        ("build", t_build),
        ("matrix", t_matrix),
        ("tour", t_tour),
        ("paths", t_paths),
        ("total", total),
        ("plan_route", t_route),
    ):
        print(f"  {stage:<12}{t:>10.3f}")
    print(f"  tour {route.length_m:.1f} m (nearest neighbour {route.nearest_neighbour_m:.1f} m, "
          f"{100 * (1 - route.length_m / route.nearest_neighbour_m):.1f} % shorter), "
          f"travel {route.travel_s:.0f} s, {tour.construction}")
    print(f"  legs outside the region: {outside}")
    return {"total": total, "plan_route": t_route, "outside": float(outside)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--stops", type=int, default=300)
    args = parser.parse_args(argv)
    furnished = run_scene("furnished 20 x 15 m", furnished_room(), args.stops, args.repeat)
    lab = run_scene("hri_lab (eroded 0.4 m)", hri_lab(), args.stops, args.repeat)
    ok = furnished["total"] < BUDGET_S and furnished["outside"] == 0 and lab["outside"] == 0
    print(f"\nbudget {BUDGET_S:.1f} s (furnished room, total): {'OK' if ok else 'EXCEEDED or legs outside'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
