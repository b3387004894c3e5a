"""Visibility graph and geodesic shortest paths (planning.route.geodesic)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, Point, box
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError, InputError, PlanningError, RoomError
from planning.route.geodesic import SNAP_M, GeodesicGraph
from tests.shapes import as_polygon, as_region

HRI_LAB = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "hri_lab_polygon.geojson"


def furnished_room(seed: int, n_holes: int = 6, size: tuple[float, float] = (10.0, 8.0)) -> shapely.Polygon:
    """A rectangle with rectangular and round holes, eroded by a robot radius of 0.3 m."""
    rng = np.random.default_rng(seed)
    room = box(0.0, 0.0, *size)
    holes: list[BaseGeometry] = []
    while len(holes) < n_holes:
        x, y = rng.uniform(1.0, size[0] - 1.0), rng.uniform(1.0, size[1] - 1.0)
        if rng.random() < 0.5:
            w, h = rng.uniform(0.3, 1.8), rng.uniform(0.3, 1.2)
            hole = box(x - w / 2, y - h / 2, x + w / 2, y + h / 2)
        else:
            hole = Point(x, y).buffer(rng.uniform(0.2, 0.5), quad_segs=6)
        if room.buffer(-0.7).contains(hole) and all(hole.distance(o) > 0.8 for o in holes):
            holes.append(hole)
    return as_polygon(room.difference(shapely.union_all(holes)).buffer(-0.3))


def random_points(region: BaseGeometry, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = region.bounds
    out = np.zeros((0, 2))
    while len(out) < n:
        c = rng.uniform((x0, y0), (x1, y1), size=(4 * n + 10, 2))
        out = np.vstack((out, c[shapely.contains_xy(region, c[:, 0], c[:, 1])]))
    return out[:n]


def hri_region() -> shapely.Polygon:
    feature = json.loads(HRI_LAB.read_text())["features"][0]
    return as_polygon(shapely.geometry.shape(feature["geometry"]).buffer(-0.4))


def reference_distances(region: shapely.Polygon | shapely.MultiPolygon, points: np.ndarray) -> np.ndarray:
    """Slow reference: visibility graph over *all* ring vertices, tested with shapely."""
    polys = [region] if isinstance(region, shapely.Polygon) else list(region.geoms)
    verts = [np.asarray(r.coords)[:-1] for p in polys for r in (p.exterior, *p.interiors)]
    nodes = np.vstack([points, *verts])
    m = len(nodes)
    w = np.zeros((m, m))
    closed = region.buffer(1e-9)
    for i in range(m):
        for j in range(i + 1, m):
            if closed.covers(LineString([nodes[i], nodes[j]])):
                w[i, j] = max(float(np.hypot(*(nodes[i] - nodes[j]))), 1e-300)
    dist = dijkstra(w, directed=False, indices=np.arange(len(points)))
    return dist[:, : len(points)]


def polyline_length(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


# --------------------------------------------------------------------- visibility
@st.composite
def rooms_with_segments(draw: st.DrawFn) -> tuple[shapely.Polygon | shapely.MultiPolygon, np.ndarray, np.ndarray]:
    """A room with axis-aligned or diamond holes, and segments between region points.

    Coordinates are on a 0.25 m grid half of the time, so segments through corners and
    along walls (exact contacts) are frequent; otherwise on a 0.1 mm grid, so that a
    point off a line through two others is at least 7e-10 m off it (contacts closer
    than the 1e-10 m tolerance are out of scope).
    """
    grid = draw(st.booleans())
    coord = (
        st.integers(0, 40).map(lambda k: k * 0.25)
        if grid
        else st.integers(0, 100_000).map(lambda k: k * 1e-4)
    )
    holes = []
    for _ in range(draw(st.integers(1, 4))):
        x, y = draw(coord), draw(coord)
        s = draw(st.sampled_from([0.5, 0.75, 1.0, 1.5]))
        if draw(st.booleans()):
            holes.append(box(x, y, x + s, y + s))
        else:
            holes.append(shapely.Polygon([(x, y - s), (x + s, y), (x, y + s), (x - s, y)]))
    region = as_region(box(0.0, 0.0, 10.0, 10.0).difference(shapely.union_all(holes)))
    if region.is_empty or not region.is_valid or region.area < 1.0:
        region = as_region(box(0.0, 0.0, 10.0, 10.0).difference(holes[0]))
    polys = [region] if isinstance(region, shapely.Polygon) else list(region.geoms)
    verts = np.vstack([np.asarray(r.coords)[:-1] for p in polys for r in (p.exterior, *p.interiors)])
    cand = np.array([[draw(coord), draw(coord)] for _ in range(8)])
    inside = cand[shapely.intersects_xy(region, cand[:, 0], cand[:, 1])]
    pts = np.vstack((verts, inside))
    idx = draw(st.lists(st.tuples(st.integers(0, len(pts) - 1), st.integers(0, len(pts) - 1)), min_size=5, max_size=40))
    ij = np.array(idx)
    return region, pts[ij[:, 0]], pts[ij[:, 1]]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rooms_with_segments())
def test_segment_visibility_matches_shapely(
    case: tuple[shapely.Polygon | shapely.MultiPolygon, np.ndarray, np.ndarray]
) -> None:
    region, u, v = case
    graph = GeodesicGraph(region, clearance_m=0.0)
    fast = graph.segments_visible(u, v)
    slow = np.array([region.covers(LineString([a, b])) if np.any(a != b) else True for a, b in zip(u, v, strict=True)])
    assert fast.tolist() == slow.tolist()


def test_visibility_through_hole_corner_and_along_walls() -> None:
    region = as_polygon(box(0, 0, 10, 10).difference(box(4, 4, 6, 6)))
    graph = GeodesicGraph(region, clearance_m=0.0)
    u = np.array([[2, 2], [2, 4], [4, 4], [1, 5], [0, 0], [4, 4], [3, 3]], dtype=float)
    v = np.array([[8, 8], [8, 4], [6, 4], [9, 5], [10, 0], [6, 6], [7, 5]], dtype=float)
    # diagonal through the hole | along its bottom side | its side | across it |
    # along the outer wall | its diagonal | grazing the corner (4, 4)? no: crosses
    assert graph.segments_visible(u, v).tolist() == [False, True, True, False, True, False, False]
    # touching a corner from outside is allowed
    assert graph.segments_visible([[2, 6]], [[6, 2]]).tolist() == [True]


def test_visibility_where_rings_touch() -> None:
    # a hole touching the shell's reflex corner (5, 5): passing that point into the hole
    # is blocked even though the shell alone would allow it
    region = as_polygon(
        box(0, 0, 10, 10)
        .difference(box(5, 0, 10, 5))
        .difference(shapely.Polygon([(5, 5), (6, 5.5), (6.5, 6.5), (5.5, 6)]))
    )
    graph = GeodesicGraph(region, clearance_m=0.0)
    u = [[2.0, 2.0], [2.0, 2.0], [2.0, 2.0]]
    v = [[6.5, 6.5], [5.0, 8.0], [8.0, 5.0]]
    assert graph.segments_visible(u, v).tolist() == [False, True, False]
    # two polygons touching at a corner: the segment may pass from one to the other
    multi = shapely.MultiPolygon([box(0, 0, 1, 1), box(1, 1, 2, 2)])
    graph = GeodesicGraph(multi, clearance_m=0.0)
    assert graph.segments_visible([[0.5, 0.8], [0.5, 0.9]], [[1.5, 1.2], [1.5, 1.5]]).tolist() == [True, False]
    assert graph.distances([[0.5, 0.5], [1.5, 1.5]])[0, 1] == pytest.approx(math.sqrt(2))


# ----------------------------------------------------------------- shortest paths
def test_distance_around_a_corner_is_exact() -> None:
    region = as_polygon(box(0, 0, 10, 2).union(box(0, 0, 2, 10)))  # an L
    graph = GeodesicGraph(region, clearance_m=0.0)
    d = graph.distances([[9, 1], [1, 9], [1, 1]])
    corner = np.array([2.0, 2.0])
    expect = np.hypot(*(np.array([9, 1]) - corner)) + np.hypot(*(np.array([1, 9]) - corner))
    assert d[0, 1] == pytest.approx(expect, abs=1e-12)
    assert d[0, 2] == pytest.approx(8.0) and d[1, 2] == pytest.approx(8.0)
    np.testing.assert_allclose(graph.path(0, 1), [[9, 1], [2, 2], [1, 9]], atol=1e-12)
    assert graph.path(0, 2).tolist() == [[9, 1], [1, 1]]


def test_clearance_keeps_paths_off_the_corner() -> None:
    region = as_polygon(box(0, 0, 10, 2).union(box(0, 0, 2, 10)))
    graph = GeodesicGraph(region, clearance_m=1e-6)
    graph.distances([[9, 1], [1, 9]])
    path = graph.path(0, 1)
    assert len(path) == 3
    bend = path[1]
    assert 0.5e-6 < np.hypot(*(bend - 2.0)) < 2e-6 and np.all(bend < 2.0)
    assert region.covers(LineString(path))


@pytest.mark.parametrize("seed", range(6))
def test_distances_match_slow_reference(seed: int) -> None:
    region = furnished_room(seed, n_holes=3, size=(7.0, 6.0))
    pts = random_points(region, 7, seed)
    graph = GeodesicGraph(region, clearance_m=0.0)
    fast = graph.distances(pts)
    slow = reference_distances(region, pts)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_paths_are_inside_and_as_long_as_the_distance(seed: int) -> None:
    region = furnished_room(100 + seed)
    pts = random_points(region, 25, seed)
    graph = GeodesicGraph(region)
    d = graph.distances(pts)
    assert np.all(np.isfinite(d))
    np.testing.assert_allclose(d, d.T, atol=1e-12)
    euclid = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    assert np.all(d >= euclid - 1e-12)
    # triangle inequality through every third point
    assert np.all(d[:, None, :] <= d[:, :, None] + d[None, :, :] + 1e-9)
    closed = region.buffer(1e-9)
    for i in range(0, 25, 3):
        for j in range(25):
            path = graph.path(i, j)
            np.testing.assert_array_equal(path[0], pts[i])
            np.testing.assert_array_equal(path[-1], pts[j])
            assert polyline_length(path) == pytest.approx(d[i, j], abs=1e-9)
            if i != j:
                assert closed.covers(LineString(path))


def test_fixture_room_paths_stay_in_the_reachable_region() -> None:
    region = hri_region()
    pts = random_points(region, 60, seed=7)
    graph = GeodesicGraph(region)
    d = graph.distances(pts)
    assert np.all(np.isfinite(d))
    closed = region.buffer(1e-9)
    for j in range(1, 60):
        path = graph.path(0, j)
        assert closed.covers(LineString(path)), j
        assert polyline_length(path) == pytest.approx(d[0, j], abs=1e-9)
    # the room is not convex: some paths bend
    assert np.any(d[0] > np.hypot(*(pts - pts[0]).T) + 1e-3)


def test_self_path_and_coincident_points() -> None:
    region = as_polygon(box(0, 0, 4, 4).difference(box(1, 1, 3, 3)))
    graph = GeodesicGraph(region)
    d = graph.distances([[0.5, 0.5], [0.5, 0.5], [3.5, 3.5]])
    assert d[0, 1] == 0.0 and d[0, 0] == 0.0
    assert graph.path(0, 0).tolist() == [[0.5, 0.5], [0.5, 0.5]]
    assert graph.path(0, 1).tolist() == [[0.5, 0.5], [0.5, 0.5]]
    assert d[0, 2] == pytest.approx(2 * math.hypot(0.5, 2.5), abs=1e-5)


def test_unreachable_components_outside_points_and_snapping() -> None:
    region = shapely.MultiPolygon([box(0, 0, 3, 3), box(5, 0, 8, 3)])
    graph = GeodesicGraph(region)
    pts = [[1.0, 1.0], [2.0, 2.0], [6.0, 1.0], [4.0, 1.0], [3 + 0.5 * SNAP_M, 1.5]]
    d = graph.distances(pts)
    assert d[0, 1] == pytest.approx(math.sqrt(2))
    assert math.isinf(d[0, 2]) and math.isinf(d[2, 0])  # other component
    assert np.all(np.isinf(d[3])) and np.all(np.isinf(d[:, 3]))  # outside
    assert graph.outside.tolist() == [False, False, False, True, False]
    assert graph.snapped.tolist() == [False, False, False, False, True]
    assert d[0, 4] == pytest.approx(math.hypot(2, 0.5), abs=1e-6)
    # (snapped onto the boundary, then clearance_m inside it, as every point on it is)
    assert graph.path(0, 4)[-1].tolist() == pytest.approx([3.0 - graph.clearance_m, 1.5], abs=1e-12)
    with pytest.raises(GeometryError, match="no path in the region from point 0 to point 2"):
        graph.path(0, 2)


def test_points_on_a_straight_edge_reach_round_its_reflex_end() -> None:
    # A stop lattice falls on an axis-aligned boundary: a point on the edge x = 1 that ends
    # at the reflex corner (1, 1) must reach the other arm round that corner (it was cut
    # off from the corner's node, which lies clearance_m off the corner, along its edge).
    region = as_polygon(shapely.union(box(0, 0, 4, 1), box(0, 0, 1, 4)))
    graph = GeodesicGraph(region)
    on_edge = [[1.0, 3.0], [1.0, 1.5], [0.5, 4.0]]
    d = graph.distances([*on_edge, [3.0, 0.5]])
    assert np.all(np.isfinite(d))
    assert d[0, 3] == pytest.approx(2.0 + math.hypot(2.0, 0.5), abs=1e-5)
    assert d[1, 3] == pytest.approx(0.5 + math.hypot(2.0, 0.5), abs=1e-5)
    assert d[2, 3] == pytest.approx(math.hypot(0.5, 3.0) + math.hypot(2.0, 0.5), abs=1e-5)
    path = graph.path(0, 3)
    assert len(path) == 3 and path[1].tolist() == pytest.approx([1.0, 1.0], abs=1e-5)


def test_points_near_the_boundary_stay_in_their_part_of_the_region() -> None:
    # Moving a point clearance_m inside never takes it across a gap into another part
    # (two boxes 0.5 mm apart, clearance 1 mm), nor fails where no point is that far
    # inside (a strip 1 mm wide).
    two = shapely.MultiPolygon([box(0, 0, 1, 1), box(1.0005, 0, 2, 1)])
    graph = GeodesicGraph(two, clearance_m=1e-3)
    d = graph.distances([[1.0, 0.5], [0.5, 0.5], [1.0005, 0.5], [1.5, 0.5]])
    assert d[0, 1] == pytest.approx(0.5, abs=3e-3) and d[2, 3] == pytest.approx(0.4995, abs=3e-3)
    assert math.isinf(d[0, 2]) and math.isinf(d[0, 3]) and math.isinf(d[1, 2])
    thin = GeodesicGraph(box(0, 0, 2, 0.001), clearance_m=1e-3)
    d = thin.distances([[0.5, 0.0005], [1.5, 0.0005]])
    assert d[0, 1] == pytest.approx(1.0, abs=1e-6)


def test_no_reflex_vertex_convex_room() -> None:
    graph = GeodesicGraph(box(0, 0, 5, 5))
    assert len(graph.node_xy) == 0
    d = graph.distances([[1, 1], [4, 5]])
    assert d[0, 1] == pytest.approx(5.0)
    assert graph.distances(np.zeros((0, 2))).shape == (0, 0)


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("region", "match"),
    [
        (LineString([(0, 0), (1, 1)]), "region = 'LineString': must be a shapely Polygon"),
        (shapely.Polygon(), "region = .*is empty"),
        (shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]), "region = .*not a valid polygon \\(Self-intersection"),
    ],
)
def test_bad_region(region: object, match: str) -> None:
    with pytest.raises(RoomError, match=match) as info:
        GeodesicGraph(region)  # type: ignore[arg-type]  # the error under test
    assert "\n" not in str(info.value)


def test_bad_clearance_and_points() -> None:
    with pytest.raises(InputError, match="clearance_m = -1.0: must be in"):
        GeodesicGraph(box(0, 0, 1, 1), clearance_m=-1.0)
    graph = GeodesicGraph(box(0, 0, 1, 1))
    with pytest.raises(InputError, match=r"points_xy = \(3,\): must be an \(n, 2\) array"):
        graph.distances([1.0, 2.0, 3.0])
    with pytest.raises(InputError, match=r"points_xy\[1\] = \[nan, 0.0\]: must be finite"):
        graph.distances([[0.5, 0.5], [math.nan, 0.0]])
    with pytest.raises(InputError, match="points_xy = .*not numeric"):
        graph.distances([["a", "b"]])


def test_path_errors() -> None:
    graph = GeodesicGraph(box(0, 0, 1, 1))
    with pytest.raises(PlanningError, match="needs a distances\\(\\) call first"):
        graph.path(0, 1)
    graph.distances([[0.2, 0.2], [0.8, 0.8]])
    with pytest.raises(InputError, match=r"j = 2: must be a point index in \[0, 2\)"):
        graph.path(0, 2)
    with pytest.raises(InputError, match=r"i = -1"):
        graph.path(-1, 0)
