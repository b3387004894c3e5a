"""The LP's line of sight against slow shapely references, on rooms with holes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry.base import BaseGeometry

from planning.dose import cell_sight, sight

# An L-shaped room with a square pillar and a thin wall stub: reflex corners, a hole,
# and a narrow gap.
ROOM = shapely.Polygon(
    [(0, 0), (8, 0), (8, 3), (5, 3), (5, 6), (0, 6)],
    holes=[[(2, 2), (3, 2), (3, 3), (2, 3)], [(1, 4.5), (3.5, 4.5), (3.5, 4.55), (1, 4.55)]],
)
BOUNDARY = sight.Boundary.from_polygon(ROOM)
REACH = ROOM.buffer(-0.3)
TOLERANT = ROOM.buffer(1e-9, join_style="mitre")


def _tolerant_segment(p: np.ndarray, q: np.ndarray) -> bool:
    return sight.segment_visible_reference(TOLERANT, p, q)


def _tolerant_cell(o: np.ndarray, cell: shapely.Polygon) -> bool:
    return sight.cell_visible_reference(TOLERANT, o, cell)


def _inside(rng: np.random.Generator, region: BaseGeometry, n: int) -> np.ndarray:
    minx, miny, maxx, maxy = region.bounds
    pts = rng.uniform([minx, miny], [maxx, maxy], (n * 4, 2))
    pts = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
    return pts[:n]


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_pseudo_angle_orders_like_atan2(x1: float, y1: float, x2: float, y2: float) -> None:
    if math.hypot(x1, y1) < 1e-6 or math.hypot(x2, y2) < 1e-6:
        return
    a1 = math.atan2(y1, x1) % (2 * math.pi)
    a2 = math.atan2(y2, x2) % (2 * math.pi)
    p1, p2 = float(sight.pseudo_angle(x1, y1)), float(sight.pseudo_angle(x2, y2))
    assert -sight.ANGLE_TOL <= p1 < 4.0
    if abs(a1 - a2) > 1e-9 and min(a1, a2) > 1e-9 and max(a1, a2) < 2 * math.pi - 1e-9:
        assert (a1 < a2) == (p1 < p2)


def test_points_visible_matches_reference_with_holes() -> None:
    rng = np.random.default_rng(1)
    origins = _inside(rng, REACH, 12)
    targets = _inside(rng, ROOM, 400)
    views = sight.build_views(BOUNDARY, origins)
    vi = np.repeat(np.arange(len(origins)), len(targets))
    tx = np.tile(targets[:, 0], len(origins))
    ty = np.tile(targets[:, 1], len(origins))
    fast = sight.points_visible(views, vi, tx, ty)
    slow = np.array([_tolerant_segment(origins[v], np.array([x, y])) for v, x, y in zip(vi, tx, ty, strict=True)])
    assert np.array_equal(fast, slow)
    assert 0.2 < fast.mean() < 0.95  # the holes and the corner hide a real share


def test_hole_hides_the_point_behind_it() -> None:
    views = sight.build_views(BOUNDARY, np.array([[1.0, 2.5]]))
    assert not sight.points_visible(views, 0, 4.0, 2.5)  # behind the pillar
    assert sight.points_visible(views, 0, 4.0, 0.5)  # beside it
    assert not sight.points_visible(views, 0, 2.0, 5.5)  # behind the thin wall
    assert sight.points_visible(views, 0, 0.5, 5.5)  # past its end
    assert sight.points_visible(views, 0, 0.0, 0.0) and sight.points_visible(views, 0, 0.0, 6.0)  # corners


def test_grazing_a_reflex_corner_is_strictly_hidden_but_leniently_seen() -> None:
    # The ray from (1, 1) through the reflex corner (5, 3) continues to (7, 4).
    views = sight.build_views(BOUNDARY, np.array([[1.0, 1.0]]))
    assert sight.segment_visible_reference(ROOM, (1.0, 1.0), (7.0, 4.0)) is False  # leaves the room
    assert not sight.points_visible(views, 0, 7.0, 4.0, strict=True)
    # A point on the ray before the corner is visible in every mode.
    for strict in (True, False):
        assert sight.points_visible(views, 0, 3.0, 2.0, strict=strict)


def test_visibility_polygon_area_and_farthest_point() -> None:
    rng = np.random.default_rng(2)
    origins = _inside(rng, REACH, 5)
    views = sight.build_views(BOUNDARY, origins)
    for i in range(len(origins)):
        poly = shapely.Polygon(views.polygon_ring_xy(i))
        assert poly.is_valid
        assert abs(poly.area - views.polygon_area_m2(i)) < 1e-9
        assert TOLERANT.covers(poly)
        far = np.hypot(*(shapely.get_coordinates(poly) - origins[i]).T).max()
        assert abs(far - views.farthest_m(i)) < 1e-9
        # Points of the polygon are visible, points of the room outside it are not.
        pts = _inside(rng, ROOM, 200)
        inside = shapely.contains_xy(poly.buffer(-1e-6), pts[:, 0], pts[:, 1])
        outside = ~shapely.intersects_xy(poly.buffer(1e-6), pts[:, 0], pts[:, 1])
        vis = sight.points_visible(views, i, pts[:, 0], pts[:, 1])
        assert vis[inside].all() and not vis[outside].any()


def _random_cells(rng: np.random.Generator, n: int, size: float) -> list[shapely.Polygon]:
    out: list[shapely.Polygon] = []
    while len(out) < n:
        c = rng.uniform([0, 0], [8, 6])
        box = shapely.box(c[0], c[1], c[0] + size, c[1] + size)
        piece = shapely.intersection(box, ROOM)
        if piece.geom_type == "Polygon" and piece.area > 0:
            hull = piece.convex_hull
            if abs(hull.area - piece.area) < 1e-12:
                out.append(shapely.Polygon(np.asarray(hull.exterior.coords)[:-1]))
    return out


def _padded(cells: list[shapely.Polygon]) -> tuple[np.ndarray, np.ndarray]:
    coords = [np.asarray(c.exterior.coords)[:-1] for c in cells]
    k = max(len(c) for c in coords)
    verts = np.array([np.concatenate([c, np.repeat(c[-1:], k - len(c), axis=0)]) for c in coords])
    return verts, np.array([len(c) for c in coords])


@pytest.mark.parametrize("size", [0.05, 0.3, 1.0])
def test_cells_visible_matches_hull_reference(size: float) -> None:
    rng = np.random.default_rng(int(size * 100))
    origins = _inside(rng, REACH, 6)
    cells = _random_cells(rng, 150, size)
    verts, nv = _padded(cells)
    views = sight.build_views(BOUNDARY, origins)
    vi = np.repeat(np.arange(len(origins)), len(cells))
    ci = np.tile(np.arange(len(cells)), len(origins))
    fast = cell_sight.cells_visible(views, vi, verts[ci], nv[ci])
    slow = np.array([_tolerant_cell(origins[v], cells[c]) for v, c in zip(vi, ci, strict=True)])
    assert np.array_equal(fast, slow)
    assert fast.any() and not fast.all()


def test_hull_check_catches_a_pillar_between_visible_corners() -> None:
    # From (0.5, 2.5) the thin stub's end at (3.5, 4.5..4.55) juts into the hull of a wide
    # cell behind it although every corner of that cell is visible.
    o = np.array([[0.3, 4.52]])
    cell = shapely.Polygon([(4.0, 4.0), (4.6, 4.0), (4.6, 5.0), (4.0, 5.0)])
    views = sight.build_views(BOUNDARY, o)
    verts, nv = _padded([cell])
    corners_seen = sight.points_visible(views, 0, verts[0, :, 0], verts[0, :, 1])
    assert corners_seen.all()
    assert not cell_sight.cells_visible(views, [0], verts, nv)[0]
    assert not sight.cell_visible_reference(ROOM, o[0], cell)


def test_lattice_cells_agree_with_generic_cells() -> None:
    rng = np.random.default_rng(5)
    origins = _inside(rng, REACH, 4)
    views = sight.build_views(BOUNDARY, origins)
    step = 0.25
    xs, ys = np.meshgrid(np.arange(0, 8, step), np.arange(0, 6, step), indexing="ij")
    ll = np.stack([xs.ravel(), ys.ravel()], axis=1)
    squares = shapely.box(ll[:, 0], ll[:, 1], ll[:, 0] + step, ll[:, 1] + step)
    ll = ll[shapely.covers(ROOM, squares)]
    corners = np.stack([ll, ll + [step, 0], ll + [step, step], ll + [0, step]], axis=1)  # (C, 4, 2)
    pts, inv = np.unique(corners.reshape(-1, 2), axis=0, return_inverse=True)
    ok, far = cell_sight.lattice_cells_visible(views, np.arange(len(origins)), pts, inv.reshape(-1, 4))
    for v in range(len(origins)):
        generic = cell_sight.cells_visible(views, np.full(len(ll), v), corners, np.full(len(ll), 4))
        assert np.array_equal(ok[v], generic)
        assert np.allclose(far[v], np.hypot(*(corners - origins[v]).transpose(2, 0, 1)).max(axis=1))


def test_regions_seen_never_denies_sight() -> None:
    rng = np.random.default_rng(7)
    pts = _inside(rng, ROOM, 10)
    regions = _random_cells(rng, 60, 0.4)
    verts, nv = _padded(regions)
    views = sight.build_views(BOUNDARY, pts)
    vi = np.repeat(np.arange(len(pts)), len(regions))
    gi = np.tile(np.arange(len(regions)), len(pts))
    seen = cell_sight.regions_seen(views, vi, verts[gi], nv[gi])
    # Reference: a dense sample of each region; any visible sample means "seen".
    for v, g, s in zip(vi, gi, seen, strict=True):
        minx, miny, maxx, maxy = regions[g].bounds
        gx, gy = np.meshgrid(np.linspace(minx, maxx, 12), np.linspace(miny, maxy, 12))
        sample = np.stack([gx.ravel(), gy.ravel()], axis=1)
        sample = sample[shapely.intersects_xy(regions[g], sample[:, 0], sample[:, 1])]
        if any(_tolerant_segment(pts[v], q) for q in sample):
            assert s
    # And it is not vacuous: some regions are hidden.
    assert seen.any() and not seen.all()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(st.floats(0.5, 6.5), st.floats(0.5, 4.5), st.floats(0.1, 0.8), st.floats(0.1, 0.8)),
        min_size=0,
        max_size=3,
    ),
    st.integers(0, 2**31 - 1),
)
def test_random_rooms_with_holes(holes: list[tuple[float, float, float, float]], seed: int) -> None:
    outer = shapely.box(0, 0, 7, 5)
    hole_polys = [shapely.box(x, y, x + w, y + h) for x, y, w, h in holes]
    room = outer.difference(shapely.union_all(hole_polys)) if hole_polys else outer
    if not isinstance(room, shapely.Polygon):
        return
    b = sight.Boundary.from_polygon(room)
    rng = np.random.default_rng(seed)
    origins = _inside(rng, room.buffer(-0.05), 3)
    if len(origins) == 0:
        return
    targets = _inside(rng, room, 40)
    views = sight.build_views(b, origins)
    tol_room = room.buffer(1e-9, join_style="mitre")
    for v in range(len(origins)):
        fast = sight.points_visible(views, v, targets[:, 0], targets[:, 1])
        slow = [sight.segment_visible_reference(tol_room, origins[v], t) for t in targets]
        assert list(fast) == slow
        cells = [shapely.box(x, y, x + 0.3, y + 0.3) for x, y in targets[:10]]
        cells = [c for c in cells if room.covers(c)]
        if cells:
            verts, nv = _padded(cells)
            fast_c = cell_sight.cells_visible(views, np.full(len(cells), v), verts, nv)
            slow_c = [sight.cell_visible_reference(tol_room, origins[v], c) for c in cells]
            assert list(fast_c) == slow_c


def _fields(v: sight.ViewSet) -> dict[str, np.ndarray]:
    return {f: np.asarray(getattr(v, f)).copy() for f in sight._VIEW_FIELDS + sight._ENTRY_FIELDS}


def test_views_grown_step_by_step_equal_views_built_at_once_and_branches_do_not_clobber() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1, (300, 2)) * np.array([REACH.bounds[2] - REACH.bounds[0], REACH.bounds[3] - REACH.bounds[1]])
    pts = pts + np.array(REACH.bounds[:2])
    pts = pts[shapely.contains_xy(REACH, pts[:, 0], pts[:, 1])]
    a, b, c = pts[:40], pts[40:45], pts[45:]
    grown = sight.build_views(BOUNDARY, a)
    for chunk in np.array_split(c, 12):  # many small appends: the buffers grow
        grown = grown.concat(sight.build_views(BOUNDARY, chunk))
    base = sight.build_views(BOUNDARY, a)
    left = base.concat(sight.build_views(BOUNDARY, b))
    left_before = _fields(left)
    right = base.concat(sight.build_views(BOUNDARY, c))  # appends to an older set: must copy
    for f, arr in _fields(left).items():
        assert np.array_equal(arr, left_before[f]), f
    for got, want_pts in ((grown, np.vstack([a, c])), (right, np.vstack([a, c])), (left, np.vstack([a, b]))):
        want = _fields(sight.build_views(BOUNDARY, want_pts))
        for f, arr in _fields(got).items():
            assert np.array_equal(arr, want[f]), f
    q = pts[:: 7]
    assert np.array_equal(
        sight.points_visible(grown, np.arange(grown.n_views)[:, None], q[None, :, 0], q[None, :, 1]),
        sight.points_visible(right, np.arange(right.n_views)[:, None], q[None, :, 0], q[None, :, 1]),
    )
