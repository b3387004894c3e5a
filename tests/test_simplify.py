"""Rectilinear and Douglas-Peucker simplification: fewest vertices, tolerance, validity."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely import affinity

from planning.errors import GeometryError
from planning.maps.ring_fit import RingFit, run_ends
from planning.maps.simplify import (
    _densify_closed,
    outline_distances,
    rectilinear_axis_angle,
    rectilinear_ring,
    simplify_room,
)
from tests.shapes import as_polygon


def vertex_count(p: shapely.Polygon) -> int:
    return sum(len(r.coords) - 1 for r in [p.exterior, *p.interiors])


# -- slow references ----------------------------------------------------------------------


def feasible(perp: np.ndarray, along: np.ndarray, tol: float) -> bool:
    """A run: perpendicular span <= 2 tol, no going back along the axis by more than tol."""
    if perp.max() - perp.min() > 2 * tol + 1e-9:
        return False
    down = max((along[k] - along[j] for k in range(len(along)) for j in range(k + 1, len(along))), default=0.0)
    up = max((along[j] - along[k] for k in range(len(along)) for j in range(k + 1, len(along))), default=0.0)
    return min(down, up) <= tol + 1e-9


def reaches(p2: np.ndarray, pos: int, last: int, o: int, tol: float) -> list[int]:
    """Every end (inclusive, <= last) of a feasible run from ``pos``, grown point by point."""
    perp_axis, along_axis = (1, 0) if o == 0 else (0, 1)
    lo = hi = p2[pos, perp_axis]
    amin = amax = p2[pos, along_axis]
    down = up = 0.0
    out = [pos]
    for end in range(pos + 1, last + 1):
        v, a = p2[end, perp_axis], p2[end, along_axis]
        lo, hi = min(lo, v), max(hi, v)
        down, up = max(down, amax - a), max(up, a - amin)
        amin, amax = min(amin, a), max(amax, a)
        if hi - lo > 2 * tol + 1e-9 or min(down, up) > tol + 1e-9:
            break
        out.append(end)
    return out


def fewest_corners(pts: np.ndarray, tol: float) -> int:
    """Brute force: the fewest alternating runs (sharing end points) around the ring, even."""
    n = len(pts)
    p2 = np.vstack([pts, pts])
    best = math.inf
    for s in range(n):
        for first in (0, 1):
            # breadth-first over (position, orientation of the next run)
            frontier = {(s, first)}
            seen = set(frontier)
            count = 0
            done = False
            while frontier and not done:
                count += 1
                nxt = set()
                for pos, o in frontier:
                    for end in reaches(p2, pos, s + n, o, tol):
                        done = done or end == s + n
                        if (end, 1 - o) not in seen:
                            seen.add((end, 1 - o))
                            nxt.add((end, 1 - o))
                frontier = nxt
            if done:
                best = min(best, count + count % 2)
    return int(best)


# -- run reaches ----------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=2, max_size=25),
    st.lists(st.floats(-3, 3), min_size=25, max_size=25),
    st.floats(0.05, 0.6),
)
def test_run_ends_match_a_direct_check(perp_list: list[float], along_list: list[float], tol: float) -> None:
    perp = np.array(perp_list)
    along = np.array(along_list[: len(perp)])
    m = len(perp)
    limit = np.full(m, m)
    cap = np.full(m, m)
    ends = run_ends(perp, along, limit, cap, tol)
    for i in range(m):
        j = i + 1
        while j < m and feasible(perp[i : j + 1], along[i : j + 1], tol):
            j += 1
        assert ends[i] == j, (i, ends[i], j)


# -- rings ----------------------------------------------------------------------------------


def test_rectangle_stays_a_rectangle() -> None:
    ring = rectilinear_ring(np.array([[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]], float), 0.1)
    assert ring is not None
    assert shapely.Polygon(ring).equals(shapely.box(0, 0, 4, 3))


def staircase_l(noise: float, seed: int) -> np.ndarray:
    """An L-shaped outline (6 corners) whose edges carry pixel-like noise."""
    rng = np.random.default_rng(seed)
    corners = np.array([[0, 0], [6, 0], [6, 2], [2, 2], [2, 5], [0, 5]], float)
    pts = _densify_closed(np.vstack([corners, corners[:1]]), 0.4)
    return pts + rng.uniform(-noise, noise, size=pts.shape)


@pytest.mark.parametrize("seed", range(5))
def test_noisy_l_shape_is_found(seed: int) -> None:
    pts = staircase_l(0.04, seed)
    ring = rectilinear_ring(pts, 0.1)
    assert ring is not None and len(ring) == 6
    truth = shapely.Polygon([[0, 0], [6, 0], [6, 2], [2, 2], [2, 5], [0, 5]])
    assert shapely.symmetric_difference(shapely.Polygon(ring), truth).area < 0.05 * truth.length


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.05, 0.3))
def test_fewest_corners_equals_brute_force(seed: int, tol: float) -> None:
    # a jittered orthogonal outline: a few boxes on a 0.25 m lattice
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(int(rng.integers(1, 4))):
        x, y = rng.integers(0, 4, 2)
        boxes.append(shapely.box(x, y, x + rng.integers(1, 4), y + rng.integers(1, 4)))
    shape = max(shapely.get_parts(shapely.union_all(boxes)), key=lambda p: p.area)
    pts = np.asarray(shapely.simplify(shape, 0).exterior.coords)[:-1] * 0.25
    pts = pts + rng.uniform(-0.3 * tol, 0.3 * tol, size=pts.shape)
    closed = np.vstack([pts, pts[:1]])
    dense = _densify_closed(closed, tol)  # the points rectilinear_ring works on
    assume(len(dense) <= 24)  # keep the brute force small
    # the cover itself, before forced breaks keep points past corners within tol
    ring = RingFit([dense], tol).best_rings()[0]
    expected = fewest_corners(dense, tol)
    if ring is None:
        assert expected < 4
    else:
        assert len(ring) == expected


def test_every_point_stays_within_the_tolerance_of_its_line() -> None:
    pts = staircase_l(0.08, 7)
    tol = 0.1
    ring = rectilinear_ring(pts, tol)
    assert ring is not None
    d = shapely.distance(shapely.points(pts), shapely.LinearRing(ring))
    assert d.max() <= tol * math.sqrt(2) + 1e-9  # corners: both lines within tol


def test_a_point_past_a_corner_becomes_a_break() -> None:
    # the floor runs 0.1 m past the tilted right wall and comes back: one run may go back
    # by the tolerance, so the fewest-segment cover (4 corners) leaves (3, 0) 0.18 m from
    # the outline; a forced break there keeps every point within the tolerance (6 corners)
    ring = np.array([[0, 0], [3.0, 0], [3.0, 0.05], [2.9, 0.05], [2.9, 0.15], [2.72, 2.0], [0, 2.0], [0, 0]])
    tol = 0.1
    out = rectilinear_ring(ring, tol)
    assert out is not None and len(out) == 6
    d = outline_distances(_densify_closed(ring, tol), shapely.LinearRing(out))
    assert d.max() <= tol + 1e-9


def stray_of(room: shapely.Polygon, tol: float) -> float:
    """How far (in tolerances) the room's outline ends from its rectilinear simplification;
    the room must lose no hole and no piece."""
    out = simplify_room(room, mode="rectilinear", tolerance_m=tol)
    assert out.holes_dropped == 0 and out.pieces_dropped == 0
    pts = shapely.get_coordinates(shapely.segmentize(room.boundary, tol / 8))
    return float(outline_distances(pts, out.polygon.boundary).max()) / tol


#: A 0.1 m thin wedge of wall: at tol 0.15 its sides fold, and forced breaks cannot undo it.
WEDGE = [
    *[(1.35, -1.7), (1.45, -1.65), (1.35, -1.45), (0.85, -1.45), (1.55, -1.35)],
    *[(1.55, -1.65), (1.65, -1.65), (2.2, -3.0), (0.85, -3.0)],
]


def test_a_folded_thin_wedge_is_forced_again_not_dropped() -> None:
    # a 0.01 m wedge of wall: its two sides' lines fold onto each other and making the
    # area valid deletes the fold with the first forced break's corner; the repair then
    # forces the next farthest point (the old fit left (2.2, 3) 0.47 m away at tol 0.02)
    room = as_polygon(shapely.box(0, 0, 4, 4).difference(shapely.Polygon([(2, 0), (2.01, 0), (2.2, 3), (2.19, 3)])))
    assert stray_of(room, 0.02) <= math.sqrt(2)


def test_a_fold_the_breaks_cannot_undo_is_fitted_at_half_the_tolerance() -> None:
    # forced breaks leave (0.85, -1.45) 3 x tol from the outline (making the folded area
    # valid deletes their corners); the ring fitted at 0.075 m keeps every point within tol
    assert stray_of(shapely.Polygon(WEDGE), 0.15) <= 1.0


def test_a_stuck_ring_is_found_while_another_still_takes_breaks() -> None:
    # the wedge with a hole low in the room: the hole still takes breaks after the shell
    # can take none, and the shell (3 x tol) must still be fitted at half the tolerance
    hole = [(1.292, -2.849), (1.459, -2.515), (1.496, -2.579), (1.647, -2.432), (1.284, -2.212)]
    room = shapely.Polygon(WEDGE, [hole + [(1.4587, -2.5142), (1.208, -2.792)]])
    assert room.is_valid
    assert stray_of(room, 0.15) <= math.sqrt(2)


def test_a_sliver_pinched_by_rotating_back_is_made_valid() -> None:
    # a thin wedge at 0.05 m in tilted axes: rotated back to the map frame the fitted
    # shape was invalid, and comparing it with the map-axes candidate raised a GEOS error
    room = as_polygon(shapely.from_wkt(
        "POLYGON ((0 0, -0.7698666018038689 1.060851798726834, 1.796810724317571 2.9235051432935495, "
        "2.56667732612144 1.8626533445667155, 1.2960324359260538 0.9405386204476849, "
        "2.2307352946874905 1.8037023312931628, 1.2869649543422472 0.9339582939193025, 0 0))"
    ))
    out = simplify_room(room, mode="rectilinear", tolerance_m=0.05, other_axes_rad=(0.0,))
    assert isinstance(out.polygon, shapely.Polygon) and out.polygon.is_valid and out.polygon.area > 0
    # what making it valid in the map frame drops is repaired like any other stray (it
    # left a point 3 x tol away when only the map-axes fit was checked)
    assert stray_of(room, 0.05) <= math.sqrt(2)


def test_thin_spike_is_kept_not_folded() -> None:
    # a room with a 0.05 m wide, 1 m long wall stub sticking in
    outline = np.array(
        [[0, 0], [4, 0], [4, 3], [2.05, 3], [2.05, 2], [2.0, 2], [2.0, 3], [0, 3], [0, 0]], float
    )
    out = simplify_room(shapely.Polygon(outline), mode="rectilinear", tolerance_m=0.1).polygon
    assert out.is_valid
    assert shapely.hausdorff_distance(out, shapely.Polygon(outline), densify=0.1) <= 0.15


def test_collapsed_ring_is_none() -> None:
    tiny = np.array([[0, 0], [0.1, 0], [0.1, 0.1], [0, 0.1], [0, 0]], float)
    assert rectilinear_ring(tiny, 0.1) is None


# -- axes -----------------------------------------------------------------------------------


@pytest.mark.parametrize("deg", [0.0, 9.0, 20.0, -30.0, 44.0])
def test_axes_follow_the_minimum_rectangle(deg: float) -> None:
    room = as_polygon(affinity.rotate(shapely.box(0, 0, 6, 2).union(shapely.box(0, 0, 2, 4)), deg, origin=(0, 0)))
    angle = rectilinear_axis_angle(room)
    want = (math.radians(deg) + math.pi / 4) % (math.pi / 2) - math.pi / 4
    assert math.isclose(angle, want, abs_tol=1e-9)
    out = simplify_room(room, mode="rectilinear", tolerance_m=0.05)
    assert vertex_count(out.polygon) == 6
    assert shapely.symmetric_difference(out.polygon, room).area < 1e-6


# -- rooms ----------------------------------------------------------------------------------


def test_holes_are_simplified_and_kept() -> None:
    hole = affinity.rotate(shapely.box(2, 1, 3, 2), 3, origin=(2.5, 1.5))
    room = as_polygon(shapely.box(0, 0, 6, 4).difference(hole))
    out = simplify_room(room, mode="rectilinear", tolerance_m=0.1)
    assert len(out.polygon.interiors) == 1 and out.holes_dropped == 0
    assert vertex_count(out.polygon) == 8


def test_small_hole_collapses_and_is_counted() -> None:
    room = as_polygon(shapely.box(0, 0, 6, 4).difference(shapely.box(2, 2, 2.1, 2.1)))
    out = simplify_room(room, mode="rectilinear", tolerance_m=0.1)
    assert len(out.polygon.interiors) == 0 and out.holes_dropped == 1


def test_pieces_are_dropped_and_counted() -> None:
    # two rooms joined by a 0.04 m neck: simplification at 0.1 m cuts it
    room = as_polygon(shapely.box(0, 0, 3, 3).union(shapely.box(3, 1.5, 3.5, 1.54)).union(shapely.box(3.5, 0, 5, 3)))
    out = simplify_room(room, mode="rectilinear", tolerance_m=0.1)
    assert out.polygon.is_valid
    if out.pieces_dropped:
        assert out.pieces_dropped_area_m2 > 0
    assert out.polygon.area >= 0.45 * room.area


def test_modes() -> None:
    circle = shapely.Point(0, 0).buffer(2.0, quad_segs=32)
    none = simplify_room(circle, mode="none", tolerance_m=0.1)
    assert none.polygon is circle
    dp = simplify_room(circle, mode="dp", tolerance_m=0.1)
    assert dp.polygon.is_valid and vertex_count(dp.polygon) < vertex_count(circle)
    rect = simplify_room(circle, mode="rectilinear", tolerance_m=0.1)
    assert rect.polygon.is_valid
    assert shapely.hausdorff_distance(rect.polygon, circle, densify=0.05) <= 0.1 * math.sqrt(2) + 0.02
    with pytest.raises(ValueError, match="unknown simplification mode"):
        simplify_room(circle, mode="spline", tolerance_m=0.1)
    with pytest.raises(ValueError, match="tolerance_m must be positive"):
        simplify_room(circle, mode="dp", tolerance_m=0.0)


def test_nothing_left_is_a_geometry_error() -> None:
    with pytest.raises(GeometryError, match="left nothing of a room"):
        simplify_room(shapely.box(0, 0, 0.1, 0.1), mode="rectilinear", tolerance_m=0.5)


def random_room(draw_seed: int) -> shapely.Polygon:
    """A random valid room: a union of boxes, rotated, minus a few obstacles."""
    rng = np.random.default_rng(draw_seed)
    boxes = []
    for _ in range(int(rng.integers(1, 6))):
        x, y = rng.uniform(0, 6, 2)
        w, h = rng.uniform(0.3, 4, 2)
        boxes.append(shapely.box(x, y, x + w, y + h))
    room = shapely.union_all(boxes)
    for _ in range(int(rng.integers(0, 4))):
        x, y = rng.uniform(0, 8, 2)
        r = rng.uniform(0.05, 0.8)
        room = room.difference(shapely.Point(x, y).buffer(r, quad_segs=int(rng.integers(1, 8))))
    room = affinity.rotate(room, float(rng.uniform(-45, 45)), origin=(0, 0))
    noise = rng.uniform(0, 0.05)
    if noise > 0.02:
        room = room.buffer(noise, quad_segs=2).buffer(-noise, quad_segs=2)
    parts = sorted(shapely.get_parts(room), key=lambda p: -p.area)
    return as_polygon(parts[0])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 1_000_000), st.sampled_from(["rectilinear", "dp"]), st.floats(0.02, 0.5))
def test_result_is_always_one_valid_polygon(seed: int, mode: str, tol: float) -> None:
    room = random_room(seed)
    try:
        out = simplify_room(room, mode=mode, tolerance_m=tol)
    except GeometryError:
        assert room.area < 16 * tol * tol  # only a room about the tolerance's size may vanish
        return
    assert isinstance(out.polygon, shapely.Polygon)
    assert out.polygon.is_valid and not out.polygon.is_empty
    assert out.polygon.area > 0
    if mode == "rectilinear" and not out.holes_dropped and not out.pieces_dropped:
        # every point of the room's outline stays within the tolerance of the result's,
        # or within tol * sqrt(2) where it is a corner's break (on both lines' runs)
        pts = shapely.get_coordinates(shapely.segmentize(room.boundary, tol / 8))
        assert outline_distances(pts, out.polygon.boundary).max() <= tol * math.sqrt(2) * (1 + 1e-6)
