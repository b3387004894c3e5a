"""Exact visibility polygon: brute-force agreement, holes, degenerate rays, errors."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from planning.dose.vispoly import MIN_CLEARANCE_M, _star_vertices, visibility_polygon
from planning.errors import InputError
from tests.shapes import as_polygon

MAPS = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps"


def _hri_lab() -> shapely.Polygon:
    data = json.loads((MAPS / "hri_lab_polygon.geojson").read_text())
    return as_polygon(shapely.geometry.shape(data["features"][0]["geometry"]))


HRI_LAB = _hri_lab()


def _brute_force_mismatches(
    room: shapely.Polygon, p: tuple[float, float], n: int = 600, seed: int = 0
) -> tuple[int, int]:
    """(points where the polygon disagrees with segment-in-room, points compared).

    Reference: q is visible from p iff the closed room covers segment [p, q]. Points
    within 1e-6 m of the visibility polygon's boundary are not compared.
    """
    vis = visibility_polygon(room, p)
    rng = np.random.default_rng(seed)
    minx, miny, maxx, maxy = room.bounds
    q = np.column_stack([rng.uniform(minx, maxx, n), rng.uniform(miny, maxy, n)])
    q = q[shapely.contains_xy(room, q[:, 0], q[:, 1])]
    # also the room's vertices and points just off them: the hard places
    verts = shapely.get_coordinates(room)
    jitter = rng.normal(scale=1e-3, size=verts.shape)
    extra = np.vstack([verts + jitter, verts - jitter])
    extra = extra[shapely.contains_xy(room, extra[:, 0], extra[:, 1])]
    q = np.vstack([q, extra])
    segs = shapely.linestrings(np.stack([np.broadcast_to(p, q.shape), q], axis=1))
    truth = shapely.covers(room, segs)
    pts = shapely.points(q)
    got = shapely.covers(vis, pts)
    near = shapely.distance(vis.boundary, pts) < 1e-6
    return int(np.sum((truth != got) & ~near)), int(np.sum(~near))


def _check(room: shapely.Polygon, p: tuple[float, float]) -> None:
    vis = visibility_polygon(room, p)
    assert vis.is_valid and vis.geom_type == "Polygon"
    assert vis.contains(shapely.Point(p))
    assert vis.difference(room).area < 1e-9 * max(1.0, room.area)
    bad, compared = _brute_force_mismatches(room, p)
    assert compared > 0
    assert bad == 0


# -- strategies --------------------------------------------------------------------------

coord = st.floats(0.05, 0.95)


@st.composite
def rect_with_holes(draw: st.DrawFn) -> shapely.Polygon:
    w = draw(st.floats(2.0, 12.0))
    h = draw(st.floats(2.0, 12.0))
    outer = shapely.box(0, 0, w, h)
    holes: list[shapely.Polygon] = []
    for _ in range(draw(st.integers(0, 5))):
        x0, y0 = draw(coord) * w, draw(coord) * h
        hw, hh = draw(st.floats(0.05, 0.3)) * w, draw(st.floats(0.05, 0.3)) * h
        hole = shapely.box(x0, y0, x0 + hw, y0 + hh)
        # keep holes strictly inside and apart (no shared edges or corners)
        if not outer.buffer(-0.05).contains(hole):
            continue
        if any(hole.buffer(0.05).intersects(o) for o in holes):
            continue
        holes.append(hole)
    room = shapely.Polygon(
        outer.exterior.coords, [list(o.exterior.coords)[::-1] for o in holes]
    )
    if draw(st.booleans()):  # corners rounded into 5 um edges, like the HRI lab's
        room = room.buffer(5e-6, quad_segs=3, join_style="round").buffer(-5e-6, quad_segs=3)
        assume(isinstance(room, shapely.Polygon) and room.is_valid)
    angle = draw(st.sampled_from([0.0, 0.0, 17.0, 45.0, 90.0, 123.4]))
    return as_polygon(shapely.affinity.rotate(room, angle, origin=(0, 0)))


@st.composite
def l_shape(draw: st.DrawFn) -> shapely.Polygon:
    w = draw(st.floats(2.0, 10.0))
    h = draw(st.floats(2.0, 10.0))
    cw = draw(st.floats(0.2, 0.8)) * w
    ch = draw(st.floats(0.2, 0.8)) * h
    room = shapely.box(0, 0, w, h).difference(shapely.box(w - cw, h - ch, w + 1, h + 1))
    if draw(st.booleans()):  # and a pillar in the remaining leg
        px, py = 0.2 * (w - cw), 0.2 * h
        pillar = shapely.box(px, py, px + 0.1 * (w - cw), py + 0.1 * h)
        room = room.difference(pillar)
    angle = draw(st.sampled_from([0.0, 30.0, 90.0]))
    return as_polygon(shapely.affinity.rotate(room, angle, origin=(0, 0)))


def _point_in(draw: Callable[[st.SearchStrategy[float]], float], room: shapely.Polygon) -> tuple[float, float]:
    minx, miny, maxx, maxy = room.bounds
    x = minx + draw(st.floats(0.0, 1.0)) * (maxx - minx)
    y = miny + draw(st.floats(0.0, 1.0)) * (maxy - miny)
    assume(room.contains(shapely.Point(x, y)))
    assume(room.boundary.distance(shapely.Point(x, y)) > 1e-3)
    return (x, y)


HYP = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much]
)


@HYP
@given(st.data())
def test_rectangles_with_holes_match_brute_force(data: st.DataObject) -> None:
    room = data.draw(rect_with_holes())
    _check(room, _point_in(data.draw, room))


@HYP
@given(st.data())
def test_l_shapes_match_brute_force(data: st.DataObject) -> None:
    room = data.draw(l_shape())
    _check(room, _point_in(data.draw, room))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.data())
def test_hri_lab_matches_brute_force(data: st.DataObject) -> None:
    _check(HRI_LAB, _point_in(data.draw, HRI_LAB))


def test_hri_lab_pruned_cast_equals_all_pairs_reference() -> None:
    inner = HRI_LAB.buffer(-0.4)
    rng = np.random.default_rng(3)
    done = 0
    while done < 5:
        x = rng.uniform(*inner.bounds[0::2])
        y = rng.uniform(*inner.bounds[1::2])
        if not inner.contains(shapely.Point(x, y)):
            continue
        fast = _star_vertices(HRI_LAB, x, y)
        slow = _star_vertices(HRI_LAB, x, y, all_pairs=True)
        assert np.array_equal(fast, slow)
        done += 1


def test_hri_lab_grid_of_stops_gives_clean_polygons(caplog: pytest.LogCaptureFixture) -> None:
    # the 0.5 m grid of the benchmark; (-3.0831, -7.4097) once made a ray slip through a
    # vertex tip between two 5 um edges and leave a zero-width spike
    inner = HRI_LAB.buffer(-0.4)
    minx, miny, maxx, maxy = inner.bounds
    gx, gy = np.meshgrid(np.arange(minx, maxx, 0.5), np.arange(miny, maxy, 0.5))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    pts = pts[shapely.contains_xy(inner, pts[:, 0], pts[:, 1])]
    assert len(pts) > 150
    assert np.any(np.all(np.abs(pts - (-3.083053, -7.409744)) < 1e-5, axis=1))
    with caplog.at_level("DEBUG", logger="planning.dose.vispoly"):
        for k, p in enumerate(pts):
            vis = visibility_polygon(HRI_LAB, tuple(p))
            assert vis.is_valid and vis.contains(shapely.Point(p))
            assert vis.difference(HRI_LAB).area < 1e-9
            if k % 10 == 0:
                bad, _ = _brute_force_mismatches(HRI_LAB, tuple(p), n=300, seed=k)
                assert bad == 0
    assert not [r for r in caplog.records if r.levelname == "WARNING"]


# -- holes and exact shadows ---------------------------------------------------------------


def test_pillar_shadow_is_exact() -> None:
    room = shapely.Polygon(
        [(0, 0), (10, 0), (10, 4), (0, 4)], [[(4, 1.5), (4, 2.5), (5, 2.5), (5, 1.5)]]
    )
    p = (1.0, 2.0)
    vis = visibility_polygon(room, p)
    # the shadow behind the pillar is bounded by the rays through (4, 1.5) and (4, 2.5)
    # (front corners) and reaches the far wall at y = 2 +- 0.5 * 9 / 3 = 2 +- 1.5
    shadow = shapely.Polygon([(4, 1.5), (10, 0.5), (10, 3.5), (4, 2.5)]).difference(
        shapely.box(4, 1.5, 5, 2.5)
    )
    expected = shapely.box(0, 0, 10, 4).difference(shapely.box(4, 1.5, 5, 2.5)).difference(shadow)
    assert vis.symmetric_difference(expected).area < 1e-9
    assert not vis.covers(shapely.Point(7.0, 2.0))
    assert vis.covers(shapely.Point(7.0, 0.5))


def test_ray_grazing_a_hole_edge_sees_past_it() -> None:
    # the point is level with the hole's lower edge: that edge is seen edge-on and the
    # floor beyond the hole along that line stays visible
    room = shapely.Polygon([(0, 0), (10, 0), (10, 4), (0, 4)], [[(4, 2), (4, 3), (5, 3), (5, 2)]])
    p = (1.0, 2.0)
    vis = visibility_polygon(room, p)
    assert vis.covers(shapely.Point(8.0, 1.999))
    assert not vis.covers(shapely.Point(8.0, 2.01))
    _check(room, p)


def test_collinear_vertices_and_tiny_edges() -> None:
    # a comb: many vertices in line with the point, and edges of 5 um like the HRI lab's
    teeth = []
    for k in range(6):
        x = 1.0 + k
        teeth += [(x, 3.0), (x, 2.0), (x + 0.5, 2.0), (x + 0.5, 3.0)]
    ring = [(0, 0), (8, 0), (8, 3), *reversed(teeth), (0, 3)]
    room = shapely.Polygon(ring)
    room = room.buffer(5e-6, quad_segs=4).buffer(-5e-6, quad_segs=4)
    assert room.geom_type == "Polygon"
    for p in [(0.5, 2.0), (3.25, 1.0), (7.5, 2.5)]:
        _check(room, p)


def test_visibility_of_a_convex_room_is_the_room() -> None:
    room = shapely.Polygon([(0, 0), (5, 0), (6, 3), (2, 5), (-1, 2)])
    vis = visibility_polygon(room, (2.0, 2.0))
    assert vis.symmetric_difference(room).area < 1e-9


# -- errors --------------------------------------------------------------------------------


def test_point_outside_room_is_an_input_error() -> None:
    room = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (1, 2), (2, 2), (2, 1)]])
    with pytest.raises(InputError, match=r"point_xy = \(5\.0, 1\.0\): lies outside the room"):
        visibility_polygon(room, (5.0, 1.0))
    with pytest.raises(InputError, match="lies outside the room"):
        visibility_polygon(room, (1.5, 1.5))  # inside the hole


def test_point_on_boundary_is_an_input_error() -> None:
    room = shapely.box(0, 0, 4, 4)
    with pytest.raises(InputError, match="lies outside the room"):
        visibility_polygon(room, (0.0, 2.0))  # on the wall: not contained
    with pytest.raises(InputError, match=f"closer than {MIN_CLEARANCE_M} m"):
        visibility_polygon(room, (1e-8, 2.0))


def test_bad_room_and_point_are_input_errors() -> None:
    with pytest.raises(InputError, match="room = 'MultiPolygon'"):
        visibility_polygon(shapely.MultiPolygon([shapely.box(0, 0, 1, 1)]), (0.5, 0.5))  # type: ignore[arg-type]  # the error under test
    bowtie = shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)])
    with pytest.raises(InputError, match="room = .*is not a valid polygon"):
        visibility_polygon(bowtie, (0.5, 1.0))
    with pytest.raises(InputError, match="point_xy = .*must be finite"):
        visibility_polygon(shapely.box(0, 0, 1, 1), (math.nan, 0.5))
    with pytest.raises(InputError, match="point_xy = .*must be a pair of numbers"):
        visibility_polygon(shapely.box(0, 0, 1, 1), ("a", 0.5))  # type: ignore[arg-type]  # the error under test
