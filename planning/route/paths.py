"""Paths on demand, while driving: the geodesic path between two points of the region the
robot drives in, around discs found blocked on the way.

The route (:mod:`planning.route.planner`) is made once, before the run; these paths are
asked for during it: to a stop again after a detour, to a compensation stop, home. A
point a little outside the region (the robot stops within its arrival tolerance, near
an edge) is joined to it by a straight step of at most :data:`SNAP_TO_REGION_M`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import shapely
from shapely.ops import nearest_points

from planning.route.geodesic import GeodesicGraph

__all__ = ["SNAP_TO_REGION_M", "Polygonal", "make_path_to"]

#: A pose this close outside the reachable region is joined to it by a straight step.
SNAP_TO_REGION_M = 0.15
#: A region the robot drives in (what GeodesicGraph takes).
Polygonal = shapely.Polygon | shapely.MultiPolygon


def make_path_to(
    region: Polygonal, avoid: Callable[[], list[tuple[float, float, float]]] | None = None
) -> Callable[[tuple[float, float], tuple[float, float]], np.ndarray | None]:
    """Geodesic paths in ``region``; ``avoid()`` lists discs met blocked on the way
    (the graph is rebuilt, once per new set, on the region without them)."""
    graphs: dict[tuple[tuple[float, float, float], ...], tuple[GeodesicGraph, Polygonal]] = {}

    def graph_for(a: tuple[float, float]) -> tuple[GeodesicGraph, Polygonal]:
        # a disc holding the robot itself cannot be avoided: leave it out
        discs = tuple(
            d for d in (avoid() if avoid is not None else ()) if math.hypot(a[0] - d[0], a[1] - d[1]) > d[2]
        )
        if discs not in graphs:
            area = region
            if discs:
                holes = shapely.union_all([shapely.Point(x, y).buffer(r, quad_segs=4) for x, y, r in discs])
                # a polygonal region less polygons is polygonal (or empty: then the region)
                cut = region.difference(holes)
                if isinstance(cut, (shapely.Polygon, shapely.MultiPolygon)) and not cut.is_empty:
                    area = cut
            graphs[discs] = (GeodesicGraph(area), area)
        return graphs[discs]

    def snap(p: tuple[float, float], prepared: Polygonal) -> tuple[tuple[float, float], bool]:
        point = shapely.Point(p)
        if prepared.buffer(1e-6).covers(point):
            return p, False
        if prepared.distance(point) > SNAP_TO_REGION_M:
            return p, False
        q = nearest_points(prepared, point)[0]
        # step a hair inside
        return (float(q.x), float(q.y)), True

    def path_to(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray | None:
        graph, prepared = graph_for(a)
        a2, snapped = snap(a, prepared)
        b2, _ = snap(b, prepared)
        dist = graph.distances(np.array([a2, b2], dtype=np.float64))
        if not math.isfinite(float(dist[0, 1])):
            return None
        path = graph.path(0, 1)
        if snapped:
            path = np.vstack([np.asarray(a, dtype=np.float64)[None], path])
        return path

    return path_to
