"""Position-robust stops: a stop is the disc of radius ``delta`` around its planned point.

The guaranteed irradiance of a cell from a stop must never exceed the true irradiance
of any (lamp position in the disc, point of the cell) pair; checked here against dense
sampling of disc x cell with the slow, exact segment-visibility reference.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry.base import BaseGeometry

from planning.dose import cell_sight, disc_sight, generation, grids, irradiance, sight
from planning.dose.audit import audit_dose
from planning.dose.lamp import LampModel
from planning.dose.planner import PlanSettings, plan_dose
from planning.errors import InputError
from tests.shapes import as_polygon

# A room with a door frame (two wall stubs leaving a 0.9 m gap) and a pillar: the places
# where a stop's sight depends on exactly where it stands.
DOOR_ROOM = as_polygon(shapely.Polygon(
    [(0, 0), (6, 0), (6, 4), (3.1, 4), (3.1, 2.45), (2.9, 2.45), (2.9, 4), (0, 4)],
    holes=[[(4.4, 1.0), (4.8, 1.0), (4.8, 1.3), (4.4, 1.3)]],
).difference(shapely.box(2.9, 0, 3.1, 1.55)))
SMALL = shapely.Polygon(
    [(0, 0), (4, 0), (4, 1.8), (2.4, 1.8), (2.4, 3.5), (0, 3.5)],
    holes=[[(1.0, 1.0), (1.4, 1.0), (1.4, 1.4), (1.0, 1.4)]],
)
LAMP = LampModel()


def _disc_points(o: np.ndarray, delta: float, n_ring: int = 48, n_rad: int = 4) -> np.ndarray:
    """Points of the closed disc: rings at several radii (the rim included) and the centre."""
    pts = [o[None, :]]
    for k in range(1, n_rad + 1):
        r = delta * k / n_rad
        a = np.linspace(0, 2 * math.pi, n_ring, endpoint=False) + 0.37 * k
        pts.append(o[None, :] + r * np.stack([np.cos(a), np.sin(a)], axis=1))
    return np.concatenate(pts)


def _cell_points(poly: shapely.Polygon, n: int = 7) -> np.ndarray:
    """The cell's vertices, points along its edges and a grid of interior points (drawn
    1e-9 m towards the cell's centroid: cells are cut on a lattice whose coordinates
    differ from the room's in the last bit, and a point 1e-16 m outside the room is not
    what the bound is about)."""
    c = np.asarray(poly.centroid.coords)[0]
    poly = shapely.affinity.scale(poly, 1 - 1e-9, 1 - 1e-9, origin=tuple(c))
    ring = np.asarray(poly.exterior.coords)[:-1]
    edge = np.concatenate([ring + (np.roll(ring, -1, axis=0) - ring) * t for t in np.linspace(0, 1, n, endpoint=False)])
    x0, y0, x1, y1 = poly.bounds
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    grid = grid[shapely.contains_xy(poly, grid[:, 0], grid[:, 1])]
    return np.concatenate([ring, edge, grid])


def _true_min(room: BaseGeometry, disc: np.ndarray, cell: np.ndarray, lamp: LampModel) -> float:
    """Least irradiance over the sampled pairs, exact sight (segment in the closed room)."""
    p = np.repeat(disc, len(cell), axis=0)
    q = np.tile(cell, (len(disc), 1))
    seg = shapely.linestrings(np.stack([p, q], axis=1))
    seen = shapely.covers(room, seg)
    e = np.where(seen, lamp.floor_irradiance_w_m2(np.hypot(*(p - q).T)), 0.0)
    return float(e.min())


def _random_stop(room: BaseGeometry, rng: np.random.Generator, delta: float) -> np.ndarray:
    reach = room.buffer(-LAMP.robot_radius_m)
    x0, y0, x1, y1 = reach.bounds
    while True:
        o = rng.uniform([x0, y0], [x1, y1])
        if reach.contains(shapely.Point(o)):
            return o


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    delta=st.sampled_from([0.05, 0.1, 0.15, 0.25]),
    room_name=st.sampled_from(["door", "small"]),
)
def test_robust_cell_bound_is_never_above_the_sampled_minimum(seed: int, delta: float, room_name: str) -> None:
    room = DOOR_ROOM if room_name == "door" else SMALL
    rng = np.random.default_rng(seed)
    cells = grids.room_cells(room, 0.2)
    o = _random_stop(room, rng, delta)
    views = sight.build_views(sight.Boundary.from_polygon(room), o[None, :])
    dviews = disc_sight.disc_views(views, delta, disc_sight.reflex_vertices(room))
    idx = rng.choice(cells.n_cells, size=min(12, cells.n_cells), replace=False)
    # pieces (clipped at the walls) as well as full squares
    pieces = np.arange(cells.n_full, cells.n_cells)
    if pieces.size:
        idx = np.unique(np.concatenate([idx, rng.choice(pieces, size=min(6, pieces.size), replace=False)]))
    e = irradiance.cell_irradiance(dviews, np.array([0]), cells, idx, LAMP, position_error_m=delta)[0]
    e0 = irradiance.cell_irradiance(views, np.array([0]), cells, idx, LAMP)[0]
    assert np.all(e <= e0 + 1e-15)  # robustness never adds dose
    disc = _disc_points(o, delta)
    for c, value in zip(cells.geometries(idx), e, strict=True):
        if value <= 0:
            continue
        true_min = _true_min(room, disc, _cell_points(c), LAMP)
        assert value <= true_min * (1 + 1e-9), (o.tolist(), delta, c.wkt, value, true_min)


def test_a_door_frame_hides_cells_from_part_of_the_disc() -> None:
    # A stop 0.6 m in front of the gap sees cells beyond it from its centre that a 0.25 m
    # disc does not see whole: their robust value is zero, their point value not, and the
    # slow reference finds a hidden (disc point, cell point) pair for each of them.
    o = np.array([[2.3, 2.0]])
    cells = grids.room_cells(DOOR_ROOM, 0.05)
    views = sight.build_views(sight.Boundary.from_polygon(DOOR_ROOM), o)
    every = np.arange(cells.n_cells)
    point_value = irradiance.cell_irradiance(views, np.array([0]), cells, every, LAMP)[0]
    dviews = disc_sight.disc_views(views, 0.25, disc_sight.reflex_vertices(DOOR_ROOM))
    robust = irradiance.cell_irradiance(dviews, np.array([0]), cells, every, LAMP, position_error_m=0.25)[0]
    lost = np.flatnonzero((point_value > 0) & (robust == 0))
    beyond = lost[cells.centre_xy[lost, 0] > 3.1]  # behind the door frame, not the shadow ring
    assert beyond.size > 20
    disc = _disc_points(o[0], 0.25)
    for c in cells.geometries(beyond[:: max(1, beyond.size // 6)]):
        assert _true_min(DOOR_ROOM, disc, _cell_points(c), LAMP) == 0.0
    # and cells well inside the view through the gap keep a robust value
    assert np.any(robust[cells.centre_xy[:, 0] > 3.1] > 0)


def test_robust_value_in_the_open_is_the_farthest_pair() -> None:
    # No wall in the way: the bound is the irradiance at the farthest corner + delta,
    # which dense sampling of the disc's rim reaches.
    room = shapely.box(-5, -5, 5, 5)
    cells = grids.room_cells(room, 0.1)
    o = np.array([[0.0, 0.0]])
    views = sight.build_views(sight.Boundary.from_polygon(room), o)
    cell = int(np.flatnonzero(np.all(np.isclose(cells.centre_xy, [2.05, 1.05]), axis=1))[0])
    dviews = disc_sight.disc_views(views, 0.1, disc_sight.reflex_vertices(room))
    e = irradiance.cell_irradiance(dviews, np.array([0]), cells, np.array([cell]), LAMP, position_error_m=0.1)[0, 0]
    far = math.hypot(2.1, 1.1) + 0.1
    assert e == pytest.approx(float(LAMP.floor_irradiance_w_m2(far)), rel=1e-12)
    true_min = _true_min(
        room, _disc_points(o[0], 0.1, n_ring=720), _cell_points(cells.geometries(np.array([cell]))[0]), LAMP
    )
    assert e <= true_min and true_min == pytest.approx(e, rel=1e-4)


def test_shadow_grows_by_delta() -> None:
    room = shapely.box(-5, -5, 5, 5)
    cells = grids.room_cells(room, 0.1)
    views = sight.build_views(sight.Boundary.from_polygon(room), np.array([[0.0, 0.0]]))
    # a cell whose nearest point is 0.4 m away: on the 0.4 m shadow's edge, inside 0.4 + 0.1
    cell = int(np.flatnonzero(np.all(np.isclose(cells.centre_xy, [0.45, 0.05]), axis=1))[0])
    assert irradiance.cell_irradiance(views, np.array([0]), cells, np.array([cell]), LAMP)[0, 0] > 0
    dviews = disc_sight.disc_views(views, 0.1, disc_sight.reflex_vertices(room))
    e = irradiance.cell_irradiance(dviews, np.array([0]), cells, np.array([cell]), LAMP, position_error_m=0.1)
    assert e[0, 0] == 0
    with pytest.raises(ValueError, match="disc"):  # plain views would claim the disc's sight
        irradiance.cell_irradiance(views, np.array([0]), cells, np.array([cell]), LAMP, position_error_m=0.1)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), delta=st.sampled_from([0.05, 0.15]))
def test_robust_wall_bound_is_never_above_the_sampled_minimum(seed: int, delta: float) -> None:
    rng = np.random.default_rng(seed)
    walls = grids.wall_pieces(SMALL, 0.25)
    o = _random_stop(SMALL, rng, delta)
    views = disc_sight.disc_views(sight.build_views(sight.Boundary.from_polygon(SMALL), o[None, :]), delta,
                             disc_sight.reflex_vertices(SMALL))
    idx = rng.choice(walls.n, size=min(10, walls.n), replace=False)
    e = irradiance.wall_irradiance(views, np.array([0]), walls, idx, LAMP, position_error_m=delta)[0]
    disc = _disc_points(o, delta)
    for w, value in zip(idx, e, strict=True):
        if value <= 0:
            continue
        a, b = walls.a_xy[w], walls.b_xy[w]
        q = a[None, :] + (b - a)[None, :] * np.linspace(0, 1, 9)[:, None]
        p = np.repeat(disc, len(q), axis=0)
        qq = np.tile(q, (len(disc), 1))
        v = p - qq
        seen = shapely.covers(SMALL.buffer(1e-9), shapely.linestrings(np.stack([p, qq], axis=1)))
        n = walls.normal_xy[w]
        true = np.where(seen, LAMP.wall_irradiance_w_m2(v[:, 0], v[:, 1], n[0], n[1]), 0.0)
        assert value <= true.min() * (1 + 1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    holes=st.lists(
        st.tuples(st.floats(0.6, 4.6), st.floats(0.6, 2.6), st.floats(0.05, 0.5), st.floats(0.05, 0.5)),
        min_size=0, max_size=4,
    ),
    delta=st.sampled_from([0.047, 0.153, 0.291]),  # no distance of these lattices ties with them
    angle_deg=st.sampled_from([0.0, 17.0, 45.0]),
)
def test_disc_views_agree_with_the_slow_disc_reference(
    holes: list[tuple[float, float, float, float]], delta: float, angle_deg: float
) -> None:
    # Two independent constructions of "the whole disc sees the whole cell": the disc
    # views (visibility polygon minus the cones behind reflex vertices) and the hull test
    # of conv(disc u cell) along the origin's own view. They must agree on every pair.
    room: BaseGeometry = shapely.box(0, 0, 5.2, 3.2)
    for x, y, w, h in holes:
        room = room.difference(shapely.box(x, y, x + w, y + h))
    if not isinstance(room, shapely.Polygon):
        return
    room = shapely.affinity.rotate(room, angle_deg, origin=(0, 0))  # walls off the lattice's axes
    lamp = LampModel(shadow_radius_m=0.0)
    reach = room.buffer(-0.4)
    pts = grids.stop_points(reach, 0.5)
    if len(pts) == 0:
        return
    cells = grids.room_cells(room, 0.2)
    views = sight.build_views(sight.Boundary.from_polygon(room), pts)
    dviews = disc_sight.disc_views(views, delta, disc_sight.reflex_vertices(room))
    every = np.arange(cells.n_cells)
    fast = irradiance.cell_irradiance(dviews, np.arange(len(pts)), cells, every, lamp, position_error_m=delta) > 0
    plain = irradiance.cell_irradiance(views, np.arange(len(pts)), cells, every, lamp) > 0
    si, ci = np.nonzero(plain)
    verts, nv = cells.vertices(ci)
    dmin, _ = cell_sight.polygon_distances(pts[si, 0], pts[si, 1], verts, nv)
    ref = disc_sight.disc_cells_clear(views, si, verts, nv, delta) & (dmin >= delta)
    assert not np.any(fast & ~plain)
    assert np.array_equal(fast[si, ci], ref)


def test_reflex_vertices_survive_repeated_points() -> None:
    ell = shapely.Polygon([(0, 0), (4, 0), (4, 2), (2, 2), (2, 2), (2, 4), (0, 4)])
    assert ell.is_valid
    assert disc_sight.reflex_vertices(ell).tolist() == [[2.0, 2.0]]
    with_hole = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], holes=[[(1, 1), (1, 2), (1, 2), (2, 2), (2, 1)]])
    assert sorted(
        map(tuple, disc_sight.reflex_vertices(with_hole).tolist())
    ) == [(1.0, 1.0), (1.0, 2.0), (2.0, 1.0), (2.0, 2.0)]


def test_delta_zero_reproduces_the_plans_from_before(monkeypatch: pytest.MonkeyPatch) -> None:
    # Figures from the planner before position errors existed (commit ad4b7e7), which took
    # every short row as a candidate in every LP: SMALL's LP is dense (an open L with one
    # pillar), where rows are now spread (generation.DENSE_ROWS), which changes the rows the
    # search starts from; here every LP counts as sparse, as then.
    monkeypatch.setattr(generation, "DENSE_ROWS", math.inf)
    reach = SMALL.buffer(-0.4)
    pess = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1))
    assert pess.total_dwell_s == pytest.approx(2897.0746807575088, rel=1e-12)
    assert len(pess.stops_xy) == 177 and float(pess.stops_xy.sum()) == pytest.approx(599.75, abs=1e-9)
    lb = plan_dose(
        SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, method="lower-bound", lb_eps_m=0.25, lb_min_eps_m=0.125)
    )
    assert lb.total_dwell_s == pytest.approx(2476.2216678637847, rel=1e-12)
    walls = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, walls=True))
    assert walls.total_dwell_s == pytest.approx(4591.0797745231375, rel=1e-12)
    assert pess.stats["position_error_m"] == 0.0
    assert not pess.stats["open_room"]
    # With the lattice kept (open_room=False) and rows spread in SMALL's dense LP: the
    # search starts from other rows and ends 0.06 % higher here (without the search both
    # end at the same optimum).
    monkeypatch.undo()  # generation.DENSE_ROWS as shipped
    spread = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, open_room=False))
    assert spread.total_dwell_s == pytest.approx(2898.8098219527674, rel=1e-12)
    assert len(spread.stops_xy) == 172
    # Today's default: SMALL is an open room, priced on the 0.5 m lattice and a ring of
    # candidates along the reachable boundary, with a bounded search: 0.4 % less dwell.
    today = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1))
    assert today.stats["open_room"] and today.stats["n_ring_stops"] == 119
    assert today.total_dwell_s == pytest.approx(2888.358077938585, rel=1e-12)
    assert len(today.stops_xy) == 193


def test_robust_plan_survives_moved_stops_and_stays_above_its_lower_bound() -> None:
    reach = DOOR_ROOM.buffer(-0.4)
    delta = 0.15
    base = PlanSettings(eps_m=0.25, room_eps_m=0.1)
    # The exact plan is made with open_room=False (every lattice point and the whole
    # search): there, moving its stops costs it more than 0.05 points of coverage. The
    # default exact plan (an open room's candidates) happens to lose less here, so it
    # would not show the contrast. The robust plan is made with the defaults.
    exact = plan_dose(DOOR_ROOM, reach, dataclasses.replace(base, open_room=False))
    robust = plan_dose(DOOR_ROOM, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, position_error_m=delta))
    lb = plan_dose(DOOR_ROOM, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, method="lower-bound",
                                                  lb_eps_m=0.25, lb_min_eps_m=0.125, position_error_m=delta))
    assert robust.stats["position_error_m"] == delta and lb.stats["position_error_m"] == delta
    assert robust.total_dwell_s > exact.total_dwell_s
    assert lb.total_dwell_s <= robust.total_dwell_s * (1 + 1e-9)
    # Every stop moved to a random point of its disc: the robust plan still doses every
    # point it claims (the audit's sample points, exact sight); the exact plan does not.
    rng = np.random.default_rng(7)
    worst_robust, worst_exact = math.inf, math.inf
    for _ in range(4):
        for plan, name in ((robust, "robust"), (exact, "exact")):
            a = rng.uniform(0, 2 * math.pi, len(plan.stops_xy))
            r = delta * np.sqrt(rng.uniform(0, 1, len(plan.stops_xy)))
            moved = plan.stops_xy + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
            audit = audit_dose(DOOR_ROOM, moved, plan.dwell_s, LAMP, spacing_m=0.05)
            if name == "robust":
                worst_robust = min(worst_robust, audit.coverage_pct)
            else:
                worst_exact = min(worst_exact, audit.coverage_pct)
    assert worst_robust >= robust.claimed_coverage_pct - 0.05
    assert worst_exact < exact.claimed_coverage_pct - 0.05


def test_position_error_must_stay_below_the_robot_radius() -> None:
    with pytest.raises(InputError, match="position_error_m"):
        PlanSettings(position_error_m=0.4)
    with pytest.raises(InputError, match="position_error_m"):
        PlanSettings(position_error_m=-0.01)
    with pytest.raises(InputError, match="position_error_m"):
        PlanSettings(position_error_m=float("nan"))
    assert PlanSettings(position_error_m=0.3, lamp=LampModel(robot_radius_m=0.5)).position_error_m == 0.3
