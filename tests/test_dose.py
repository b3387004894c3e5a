"""The dose planner: hand values, guarantees checked by a slow reference, typed errors."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import highspy
import numpy as np
import pytest
import shapely
from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry

from planning.dose import cover_lp, grids, irradiance, sight
from planning.dose.floor import COARSE_M, build_floor
from planning.dose.lamp import LampModel
from planning.dose.methods import plan_grid_lp
from planning.dose.planner import DosePlan, EmptyRoomError, InfeasibleError, PlanSettings, SolverError, plan_dose
from planning.errors import InputError, RoomError
from tests.shapes import as_polygon

SQUARE = shapely.box(-2, -2, 2, 2)
# An L-shaped room with a pillar: small enough for slow references.
SMALL = shapely.Polygon(
    [(0, 0), (4, 0), (4, 1.8), (2.4, 1.8), (2.4, 3.5), (0, 3.5)],
    holes=[[(1.0, 1.0), (1.4, 1.0), (1.4, 1.4), (1.0, 1.4)]],
)
SMALL_SETTINGS = PlanSettings(eps_m=0.25, room_eps_m=0.1, refine_levels=0)
#: SMALL is open (its LP is dense): the search's tests keep every lattice point and the search
SEARCH_SETTINGS = dataclasses.replace(SMALL_SETTINGS, open_room=False)


def _hri(maps_dir: Path) -> shapely.Polygon:
    doc = json.loads((maps_dir / "hri_lab_polygon.geojson").read_text())
    return as_polygon(shape(doc["features"][0]["geometry"]))


def test_corner_dwell_matches_the_hand_value() -> None:
    lamp = LampModel()
    d = 2 * math.sqrt(2)  # centre of a 4 m square to its corners
    h = lamp.height_m
    e = lamp.power_w * h / (4 * math.pi * (d * d + h * h) ** 1.5)
    assert lamp.dose_j_m2 / e == pytest.approx(6603.5, abs=0.5)
    # Naive: one stop at the centre, dwell until the farthest visible point (a corner).
    naive = plan_dose(SQUARE, SQUARE.buffer(-0.4), PlanSettings(method="naive"))
    assert np.allclose(naive.stops_xy, [[0, 0]])
    assert naive.total_dwell_s == pytest.approx(6603.5, abs=0.5)
    disc = math.pi * 0.4**2
    assert naive.claimed_coverage_pct == pytest.approx(100 * (16 - disc) / 16, abs=1e-3)


@pytest.mark.parametrize("method", ["pessimistic", "point"])
def test_corner_dwell_through_the_lp(method: str) -> None:
    # The only candidate stop is the centre: the LP must dwell exactly until the corners
    # (the farthest points of the corner cells) have the dose.
    only_centre = shapely.box(-0.05, -0.05, 0.05, 0.05)
    settings = PlanSettings(method=method, eps_m=1.0, room_eps_m=0.05, refine_levels=0, open_room=False)
    plan = plan_dose(SQUARE, only_centre, settings)
    assert np.allclose(plan.stops_xy, [[0, 0]])
    if method == "pessimistic":
        assert plan.total_dwell_s == pytest.approx(6603.5, abs=0.5)
    else:  # corner cells' centres are 0.025 m in from the corner on each axis
        d = math.hypot(1.975, 1.975)
        assert plan.total_dwell_s == pytest.approx(LampModel().dwell_for_dose_s(d), rel=1e-9)
    # Cells inside the shadow disc cannot be dosed and are reported unseen.
    assert plan.unseen_pct > 0
    assert plan.unseen.area == pytest.approx(plan.unseen_pct / 100 * 16, rel=1e-9)
    assert plan.unseen.buffer(1e-9).covers(shapely.Point(0, 0))


def test_naive_reproduces_the_paper_on_the_hri_lab(maps_dir: Path) -> None:
    room = _hri(maps_dir)
    plan = plan_dose(room, room.buffer(-0.4), PlanSettings(method="naive"))
    assert plan.total_dwell_s == pytest.approx(99_937, rel=0.005)
    assert plan.claimed_coverage_pct == pytest.approx(41.65, rel=0.005)
    assert plan.unseen_pct == pytest.approx(100 - plan.claimed_coverage_pct, abs=1e-6)


def _reference_cell_dose(room: BaseGeometry, plan: DosePlan, cell: shapely.Polygon, lamp: LampModel) -> float:
    """Slow reference: guaranteed dose of a whole cell from the plan, stop by stop."""
    tolerant = room.buffer(1e-9, join_style="mitre")
    total = 0.0
    coords = np.asarray(cell.exterior.coords)[:-1]
    for xy, t in zip(plan.stops_xy, plan.dwell_s, strict=True):
        if shapely.Point(xy).distance(cell) < lamp.shadow_radius_m:
            continue
        if not sight.cell_visible_reference(tolerant, xy, cell):
            continue
        far = float(np.hypot(*(coords - xy).T).max())
        total += t * float(lamp.floor_irradiance_w_m2(far))
    return total


@pytest.mark.parametrize("open_room", [True, False], ids=["open-room-candidates", "lattice-and-search"])
def test_pessimistic_never_over_claims(open_room: bool) -> None:
    from planning.dose import grids

    lamp = SMALL_SETTINGS.lamp
    reach = SMALL.buffer(-0.4)
    plan = plan_dose(SMALL, reach, SMALL_SETTINGS if open_room else SEARCH_SETTINGS)
    assert plan.stats["open_room"] is open_room
    assert (plan.stats["n_ring_stops"] > 0) is open_room and plan.stats["search_passes"] > 0
    cells = grids.room_cells(SMALL, SMALL_SETTINGS.room_eps_m, COARSE_M)
    geoms = cells.geometries(np.arange(cells.n_cells))
    unseen = plan.unseen.buffer(1e-9)
    claimed = 0.0
    for g, a in zip(geoms, cells.area_m2, strict=True):
        if unseen.covers(g):
            continue
        claimed += a
        assert _reference_cell_dose(SMALL, plan, g, lamp) >= lamp.dose_j_m2 * (1 - 1e-9)
    assert 100 * claimed / SMALL.area == pytest.approx(plan.claimed_coverage_pct, abs=1e-9)
    assert plan.claimed_coverage_pct > 95
    # Dense points of the claimed area all get the dose (point visibility, shapely).
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [4, 3.5], (600, 2))
    pts = pts[shapely.contains_xy(SMALL, pts[:, 0], pts[:, 1]) & ~shapely.intersects_xy(unseen, pts[:, 0], pts[:, 1])]
    for p in pts[:150]:
        got = 0.0
        for xy, t in zip(plan.stops_xy, plan.dwell_s, strict=True):
            if sight.segment_visible_reference(SMALL.buffer(1e-9), xy, p):
                got += t * float(lamp.floor_irradiance_w_m2(np.hypot(*(p - xy))))
        assert got >= lamp.dose_j_m2 * (1 - 1e-9)


def test_lower_bound_is_below_every_plan() -> None:
    reach = SMALL.buffer(-0.4)
    pess = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, search=False))
    fine = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, refine_levels=2, search=False))
    lb_settings = PlanSettings(method="lower-bound", eps_m=0.25, room_eps_m=0.1, lb_eps_m=0.25, lb_min_eps_m=0.125)
    lb = plan_dose(SMALL, reach, lb_settings)
    assert lb.is_bound and lb.lower_bound_s == lb.total_dwell_s
    assert 0 < lb.total_dwell_s <= fine.total_dwell_s <= pess.total_dwell_s * (1 + 1e-9)
    assert lb.claimed_coverage_pct == pytest.approx(pess.claimed_coverage_pct)


def test_a_lower_bound_out_of_time_stops_inside_its_round_and_stays_a_bound() -> None:
    """The time budget is checked each time the pricing converges, not only between
    rounds (a round at delta 0.15 on the HRI Lab ran for over 90 min past its budget)."""
    reach = SMALL.buffer(-0.4)
    base = PlanSettings(method="lower-bound", eps_m=0.25, room_eps_m=0.1, lb_eps_m=0.5, lb_min_eps_m=0.125)
    full = plan_dose(SMALL, reach, base)
    cut = plan_dose(SMALL, reach, dataclasses.replace(base, lb_time_budget_s=1e-6))
    assert full.stats["stopped_at_time_budget"] is False and full.stats["row_generation_converged"]
    assert cut.stats["stopped_at_time_budget"] is True and not cut.stats["row_generation_converged"]
    assert cut.iterations == 1  # the first converged pricing of round 1, cells not refined
    assert cut.stats["finest_stop_cell_m"] == pytest.approx(0.5)
    assert cut.lower_bound_s is not None and full.lower_bound_s is not None
    assert 0 < cut.lower_bound_s <= full.lower_bound_s * (1 + 1e-9)


def test_the_lower_bound_drops_split_cells_from_its_lp_and_keeps_its_solves(monkeypatch: pytest.MonkeyPatch) -> None:
    """Deleting the retired (split) cells' columns once nonbasic keeps every solve warm
    and the same: the same bound after the same solves, from a smaller LP."""
    from planning.dose import lower_bound

    reach = SMALL.buffer(-0.4)
    settings = PlanSettings(method="lower-bound", eps_m=0.25, room_eps_m=0.1, lb_eps_m=0.5, lb_min_eps_m=0.125)
    purged = plan_dose(SMALL, reach, settings)
    monkeypatch.setattr(lower_bound, "PURGE_RETIRED", False)
    kept = plan_dose(SMALL, reach, settings)
    assert purged.lower_bound_s == pytest.approx(kept.lower_bound_s, rel=1e-9)
    assert purged.stats["lp_solves"] == kept.stats["lp_solves"]
    assert purged.stats["lp_cold_restarts"] == kept.stats["lp_cold_restarts"] == 0
    assert purged.stats["lp_columns"] < kept.stats["lp_columns"]
    # as warm: every solve cold, or basic columns deleted, takes 1.4-2 times the iterations
    assert purged.stats["lp_iterations"] <= 1.02 * kept.stats["lp_iterations"]


def test_delete_cols_refuses_a_basic_column() -> None:
    from planning.dose.cover_lp import CoverLP

    lp = CoverLP()
    lp.add_rows(np.zeros((2, 0)))
    lp.add_cols(np.array([[1.0, 2.0, 0.5], [1.0, 2.0, 0.5]]))
    lp.solve()
    basic = lp.basic_cols()
    assert basic.tolist() == [False, True, False]  # the cheapest column covers both rows
    with pytest.raises(ValueError, match="basic column"):
        lp.delete_cols(np.array([1]))
    with pytest.raises(ValueError, match="distinct"):
        lp.delete_cols(np.array([0, 0]))
    with pytest.raises(ValueError, match="distinct"):
        lp.delete_cols(np.array([-1]))
    done = lp.iterations
    lp.delete_cols(np.array([2, 0]))  # any order
    assert lp.n_cols == 1 == lp.h.getNumCol()
    res = lp.solve()
    assert res.objective == pytest.approx(0.5)
    assert lp.h.getBasis().valid and lp.iterations == done  # the basis kept: no iteration


def test_the_search_finds_better_stops_off_the_lattice() -> None:
    # The plan with search keeps every stop of the lattice plan as a candidate, so it can
    # only be cheaper; its stops off the lattice come from the finer search lattice and
    # lie in the reachable region. (test_pessimistic_never_over_claims checks the
    # guarantee of a plan with search: SEARCH_SETTINGS searches, as the default does
    # where the room is not open.)
    reach = SMALL.buffer(-0.4)
    lattice = plan_dose(SMALL, reach, dataclasses.replace(SEARCH_SETTINGS, search=False))
    searched = plan_dose(SMALL, reach, SEARCH_SETTINGS)
    assert SEARCH_SETTINGS.search and lattice.stats["n_search_stops"] == 0
    assert searched.stats["search_passes"] >= 1 and searched.stats["n_search_stops"] > 0
    assert searched.total_dwell_s < lattice.total_dwell_s * (1 - 1e-3)
    assert searched.claimed_coverage_pct == pytest.approx(lattice.claimed_coverage_pct)
    xy = np.asarray(searched.stops_xy)
    assert shapely.intersects_xy(reach, xy[:, 0], xy[:, 1]).all()
    on_lattice = np.isclose(np.round(xy / 0.25) * 0.25, xy, atol=1e-9).all(axis=1)
    fine = np.isclose(np.round(xy / 0.0625) * 0.0625, xy, atol=1e-9).all(axis=1)
    assert np.any(~on_lattice & fine)
    # A search as fine as the lattice has nothing to add.
    same = plan_dose(SMALL, reach, dataclasses.replace(SEARCH_SETTINGS, search_eps_m=0.25))
    assert same.stats["n_search_stops"] == 0
    assert same.total_dwell_s == pytest.approx(lattice.total_dwell_s, rel=1e-9)


def test_the_search_never_turns_a_converged_plan_into_a_failure() -> None:
    # With just the rounds the lattice plan needs, the rows the search's stops leave
    # short cannot all be added: the plan from before the search is kept, not an error.
    reach = SMALL.buffer(-0.4)
    lattice = plan_dose(SMALL, reach, dataclasses.replace(SEARCH_SETTINGS, search=False))
    tight = dataclasses.replace(SEARCH_SETTINGS, max_rounds=lattice.iterations)
    plan = plan_dose(SMALL, reach, tight)
    assert plan.total_dwell_s <= lattice.total_dwell_s * (1 + 1e-9)
    assert plan.stats["search_passes"] >= 1


def test_the_search_also_serves_wall_rows() -> None:
    # With --walls most of the dual weight sits on wall pieces: the search scores them
    # too (with the wall's incidence), so it still finds better stops.
    reach = SMALL.buffer(-0.4)
    walls = dataclasses.replace(SEARCH_SETTINGS, walls=True)
    lattice = plan_dose(SMALL, reach, dataclasses.replace(walls, search=False))
    searched = plan_dose(SMALL, reach, walls)
    assert searched.stats["n_search_stops"] > 0
    assert searched.total_dwell_s < lattice.total_dwell_s * (1 - 1e-3)
    assert searched.stats["wall_coverage_pct"] == pytest.approx(lattice.stats["wall_coverage_pct"])


@pytest.mark.parametrize(("search", "open_room"), [(False, False), (True, False), (False, True), (True, True)])
def test_generation_reaches_the_optimum_of_the_full_lp(search: bool, open_room: bool) -> None:
    # Constraint and column generation (rows added lazily, columns priced through bounds
    # and exact prefixes, search stops proposed on the way) must end at the optimum of
    # the LP over every doseable row and every candidate stop it could take: every one it
    # ended with, or in an open room those left after thinning (and the ring's).
    settings = dataclasses.replace(SMALL_SETTINGS, search=search, open_room=open_room)
    fl = build_floor(SMALL, SMALL.buffer(-0.4), settings, None)
    plan, doseable, gen = plan_grid_lp(fl, settings, None, method="pessimistic")
    assert gen.open_room is open_room and gen.priced.size == fl.n_stops
    cols = np.flatnonzero(gen.priced)
    if open_room:
        assert fl.n_ring > 0 and cols.size < fl.n_stops
        assert gen.priced[fl.n_lattice :].all()  # the ring is priced whole
    else:
        assert cols.size == fl.n_stops
    rows = np.flatnonzero(doseable)
    full = fl.block(cols, rows).T / settings.lamp.dose_j_m2
    assert full.shape == (rows.size, cols.size) and rows.size > 1000
    best = cover_lp.solve_cover_lp(full)
    assert plan.total_dwell_s == pytest.approx(best.objective, rel=1e-6)


def test_an_open_room_takes_one_new_row_per_square_and_keeps_the_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    # In an open room every stop doses nearly every row (a dense LP): each round takes at
    # most one new room-cell row per SPREAD_M square, so the LP holds fewer rows, and the
    # generation still ends at the optimum of the LP over every doseable row.
    from planning.dose import generation

    settings = dataclasses.replace(SMALL_SETTINGS, search=False, open_room=False)  # the same candidates twice
    room = shapely.box(0, 0, 4, 3)
    dense: list[bool] = []
    one_per_square: list[bool] = []
    least: list[bool] = []
    select = generation.Generation._select

    def spy(self: generation.Generation, short: np.ndarray, dose: np.ndarray) -> np.ndarray:
        dense.append(self._dense())
        out = select(self, short, dose)
        k = int(round(generation.SPREAD_M / self.stops.cells.spacing_m))
        ij = self.stops.cells.cell_ij
        one_per_square.append(len(np.unique(ij[out] // k, axis=0)) == len(out))
        for r in out:  # each row taken is the least dosed short row of its square
            same = np.all(ij[short] // k == ij[r] // k, axis=1)
            least.append(bool(dose[r] == dose[short[same]].min()))
        return out

    monkeypatch.setattr(generation.Generation, "_select", spy)
    dense_share = generation.DENSE_ROWS

    def plan() -> tuple[float, int, float]:
        fl = build_floor(room, room.buffer(-0.4), settings, None)
        p, doseable, gen = plan_grid_lp(fl, settings, None, method="pessimistic")
        rows = np.flatnonzero(doseable)
        full = fl.block(np.arange(fl.n_stops), rows).T / settings.lamp.dose_j_m2
        assert (full > 0).mean() > dense_share  # the room is open
        return p.total_dwell_s, gen.rows_used, cover_lp.solve_cover_lp(full).objective

    spread_s, spread_rows, best = plan()
    assert spread_s == pytest.approx(best, rel=1e-6)
    assert dense and all(dense) and len(one_per_square) >= 2
    assert all(one_per_square)
    assert least and all(least)
    # Every short row a candidate (the LP never counts as dense): the same optimum, more rows.
    monkeypatch.setattr(generation, "DENSE_ROWS", 1.01)
    dense.clear()
    all_s, all_rows, _ = plan()
    assert not any(dense)
    assert all_s == pytest.approx(best, rel=1e-6)
    assert spread_rows < all_rows


def test_point_and_bnb_plans() -> None:
    reach = SMALL.buffer(-0.4)
    point = plan_dose(SMALL, reach, PlanSettings(method="point", eps_m=0.25, room_eps_m=0.1))
    bnb = plan_dose(SMALL, reach, PlanSettings(method="bnb", eps_m=0.25, room_eps_m=0.1, bnb_max_triangles=20_000))
    assert np.allclose(bnb.stops_xy, point.stops_xy)
    s = bnb.stats
    assert 0 < s["certified_min_dose_j_m2"] <= s["sampled_min_dose_j_m2"]
    assert np.allclose(bnb.dwell_s, point.dwell_s * s["scale"])
    assert s["scale"] == pytest.approx(SMALL_SETTINGS.lamp.dose_j_m2 / s["certified_min_dose_j_m2"])


def test_walls_add_constraints_and_report_them() -> None:
    reach = SMALL.buffer(-0.4)
    floor = plan_dose(SMALL, reach, SMALL_SETTINGS)
    walls = plan_dose(SMALL, reach, PlanSettings(eps_m=0.25, room_eps_m=0.1, refine_levels=0, walls=True))
    assert walls.stats["walls"] is True
    assert 50 < walls.stats["wall_coverage_pct"] <= 100
    assert walls.total_dwell_s >= floor.total_dwell_s * (1 - 1e-9)


def test_progress_is_reported() -> None:
    seen: list[tuple[str, float]] = []
    plan_dose(SMALL, SMALL.buffer(-0.4), SMALL_SETTINGS, progress=lambda s, f: seen.append((s, f)))
    stages = {s for s, _ in seen}
    assert {"grids", "views", "doseable", "pessimistic"} <= stages
    assert all(0.0 <= f <= 1.0 for _, f in seen)


def test_infeasible_lp_is_a_typed_error_with_the_solver_message() -> None:
    a = np.array([[1.0, 0.0], [0.0, 0.0]])  # the second row can never be met
    with pytest.raises(InfeasibleError) as err:
        cover_lp.solve_cover_lp(a)
    assert isinstance(err.value, SolverError)
    assert err.value.status == int(highspy.HighsModelStatus.kInfeasible)  # HiGHS's own model status
    assert err.value.message == "Infeasible"
    assert "\n" not in str(err.value)
    # min t1 + t2 s.t. 2 t1 + t2 >= 1, 4 t2 >= 1: t = (0.375, 0.25).
    res = cover_lp.solve_cover_lp(np.array([[2.0, 1.0], [0.0, 4.0]]))
    assert res.objective == pytest.approx(0.625, abs=1e-9)
    assert np.allclose(res.t, [0.375, 0.25], atol=1e-9)
    assert np.allclose(res.duals, [0.5, 0.125], atol=1e-9)


def test_everything_in_the_shadow_is_infeasible() -> None:
    lamp = LampModel(shadow_radius_m=6.0)  # every cell is within 6 m of every stop
    with pytest.raises(InfeasibleError, match="no room cell can be dosed"):
        plan_dose(SQUARE, SQUARE.buffer(-0.4), PlanSettings(lamp=lamp, room_eps_m=0.2))


def test_empty_rooms_are_typed_errors() -> None:
    with pytest.raises(EmptyRoomError, match="room"):
        plan_dose(shapely.Polygon(), shapely.Polygon(), PlanSettings())
    with pytest.raises(EmptyRoomError, match="reachable"):
        plan_dose(SQUARE, SQUARE.buffer(-3.0), PlanSettings())
    with pytest.raises(EmptyRoomError, match="eps_m"):
        plan_dose(SQUARE, shapely.box(0.01, 0.01, 0.02, 0.02), PlanSettings(eps_m=0.2))


def test_bad_input_is_rejected_with_field_and_value() -> None:
    with pytest.raises(InputError, match="method = 'fastest'"):
        PlanSettings(method="fastest")
    with pytest.raises(InputError, match="eps_m = -0.1"):
        PlanSettings(eps_m=-0.1)
    with pytest.raises(InputError, match="room_eps_m"):
        PlanSettings(room_eps_m=float("nan"))
    with pytest.raises(InputError, match="refine_levels"):
        PlanSettings(refine_levels=9)
    with pytest.raises(InputError, match="lb_min_eps_m"):
        PlanSettings(lb_eps_m=0.1, lb_min_eps_m=0.2)
    with pytest.raises(InputError, match="max_rounds"):
        PlanSettings(max_rounds=0)
    with pytest.raises(InputError, match="lamp"):
        PlanSettings(lamp="55 W")  # type: ignore[arg-type]  # the error under test
    with pytest.raises(InputError, match="walls"):
        PlanSettings(walls="yes")  # type: ignore[arg-type]  # the error under test
    with pytest.raises(InputError, match="search = 'yes'"):
        PlanSettings(search="yes")  # type: ignore[arg-type]  # the error under test
    with pytest.raises(InputError, match="search_eps_m = 0.5"):
        PlanSettings(eps_m=0.2, search_eps_m=0.5)
    with pytest.raises(InputError, match="search_batch = 0"):
        PlanSettings(search_batch=0)
    with pytest.raises(RoomError, match="room"):
        plan_dose(shapely.Point(0, 0), SQUARE, PlanSettings())  # type: ignore[arg-type]  # the error under test
    with pytest.raises(RoomError, match="reachable"):
        plan_dose(SQUARE, shapely.Point(0, 0), PlanSettings())  # type: ignore[arg-type]  # the error under test
    with pytest.raises(RoomError, match="not inside"):
        plan_dose(SQUARE, shapely.box(1, 1, 3, 3), PlanSettings())
    bowtie = shapely.Polygon([(0, 0), (1, 1), (1, 0), (0, 1)])
    with pytest.raises(RoomError, match="invalid"):
        plan_dose(bowtie, SQUARE, PlanSettings())


def test_constraint_generation_gives_up_loudly() -> None:
    with pytest.raises(SolverError, match="max_rounds = 1"):
        plan_dose(SMALL, SMALL.buffer(-0.4), PlanSettings(eps_m=0.25, room_eps_m=0.05, max_rounds=1, rows_per_round=1))


def test_the_pricing_bound_is_never_below_the_guaranteed_irradiance() -> None:
    """Column generation skips exact columns where the bound says a stop cannot enter: the
    bound must hold on every (stop, cell) pair, pieces and holes included."""
    room = shapely.Polygon(
        [(0, 0), (6, 0), (6, 4), (3.3, 4), (3.3, 2.2), (2.7, 2.2), (2.7, 4), (0, 4)],
        holes=[[(1.0, 1.0), (1.6, 1.0), (1.6, 1.5), (1.0, 1.5)]],
    ).buffer(0)
    assert isinstance(room, shapely.Polygon)
    cells = grids.room_cells(room, 0.15, None, 0.15)
    stops = grids.stop_points(room.buffer(-0.3), 0.3)
    views = sight.build_views(sight.Boundary.from_polygon(room), stops)
    lamp = LampModel()
    idx = np.arange(cells.n_cells)
    exact = irradiance.cell_irradiance(views, np.arange(len(stops)), cells, idx, lamp)
    bound = irradiance.cell_irradiance_bound(views, np.arange(len(stops)), cells, idx, lamp)
    assert (exact > 0).sum() > 1000 and cells.n_cells > cells.n_full  # pieces are tested too
    seen = exact > 0
    full = np.arange(cells.n_cells) < cells.n_full
    assert np.allclose(bound[seen & full], exact[seen & full], rtol=1e-12)  # squares: equal where wholly seen
    assert np.all(bound >= exact * (1 - 1e-12))
    assert (bound[~seen] > 0).any()  # partly visible cells: bounded, not tested for sight


def test_the_incremental_lp_matches_fresh_solves_as_rows_and_columns_change() -> None:
    rng = np.random.default_rng(3)
    a = rng.random((40, 30)) * (rng.random((40, 30)) < 0.4)
    a[np.arange(40), rng.integers(0, 30, 40)] += 0.5  # every row can be met
    model = cover_lp.CoverLP()
    model.add_cols(np.zeros((0, 10)))
    model.add_rows(a[:25, :10] + (a[:25, :10].sum(axis=1, keepdims=True) == 0))
    sub = a[:25, :10] + (a[:25, :10].sum(axis=1, keepdims=True) == 0)
    first = model.solve()
    assert first.objective == pytest.approx(cover_lp.solve_cover_lp(sub).objective, rel=1e-9)
    model.add_cols(a[:25, 10:])  # columns enter
    full = np.hstack([sub, a[:25, 10:]])
    second = model.solve()
    assert second.objective == pytest.approx(cover_lp.solve_cover_lp(full).objective, rel=1e-9)
    assert second.objective <= first.objective + 1e-9
    model.add_rows(a[25:])  # rows enter
    full = np.vstack([full, a[25:]])
    third = model.solve()
    fresh = cover_lp.solve_cover_lp(full)
    assert third.objective == pytest.approx(fresh.objective, rel=1e-9)
    assert np.all(full @ third.t >= 1 - 1e-7)
    assert np.all(1.0 - third.duals @ full >= -1e-7)  # optimal: no negative reduced cost
    basic = np.flatnonzero(third.t > 0)[:2]  # retire columns the optimum uses
    model.delete_rows(np.arange(0, 40, 2))
    model.retire_cols(basic)
    kept = np.delete(full[1::2], basic, axis=1)
    fourth = model.solve()
    assert fourth.objective == pytest.approx(cover_lp.solve_cover_lp(kept).objective, rel=1e-9)
    assert np.all(fourth.t[basic] == 0) and len(fourth.t) == 30
    assert model.cold_restarts == 0  # every re-solve started from the last basis


def test_the_dearest_cell_is_the_one_only_a_far_stop_can_dose() -> None:
    """A 4 x 4 m room with a 0.2 m wide, 2.5 m deep slot off one wall: the far end of the
    slot is seen whole only from stops nearly in line with it, from afar. The duals (which
    add up to the total dwell) name the slot's end as the cell that costs most."""
    room = shapely.union(shapely.box(0, 0, 4, 4), shapely.box(1.9, 4.0, 2.1, 6.5)).buffer(0)
    # Lattice stops only (nor an open room's ring): the search would find stops more
    # nearly in line with the slot, and spread the cost (the CLI test plans this room
    # with the default settings, as an open room).
    reach = room.intersection(shapely.box(0, 0, 4, 4)).buffer(-0.4)
    plan = plan_dose(room, reach, PlanSettings(room_eps_m=0.05, search=False, open_room=False))
    dearest = plan.stats["dearest_cells"]
    assert 1 <= len(dearest) <= 3
    top = dearest[0]
    assert top["y"] > 6.4 and 1.9 <= top["x"] <= 2.1  # the end of the slot
    assert top["dwell_share"] > 0.5 and top["stops_seeing"] < top["candidate_stops"] / 4
    assert dearest[1]["dwell_share"] < 0.2
    shares = [c["dwell_share"] for c in dearest]
    assert shares == sorted(shares, reverse=True) and sum(shares) <= 1 + 1e-9
    assert top["dwell_s"] == pytest.approx(top["dwell_share"] * plan.total_dwell_s, rel=1e-6)


def test_solving_prints_nothing_on_stdout() -> None:
    """HiGHS prints a banner when a process makes its first solver; a cron job's output and
    the console's screen must not get it."""
    import subprocess
    import sys

    code = ("import numpy as np; from planning.dose.cover_lp import solve_cover_lp; "
            "solve_cover_lp(np.eye(2)); print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "ok\n"
