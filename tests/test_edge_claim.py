"""The claim at the edge of the not-doseable floor (planning.dose.edge): sub-cells of the
cells a shadow edge runs through, claimed by the rows' robust bound, never found short."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planning.dose import edge
from planning.dose.audit import RoomSamples, audit_dose, sample_room
from planning.dose.floor import Floor, build_floor
from planning.dose.lamp import LampModel
from planning.dose.methods import plan_grid_lp
from planning.dose.plan_types import DosePlan
from planning.dose.planner import PlanSettings, plan_dose
from planning.dose.robust_audit import audit_as_stopped
from planning.pipeline import PlanRequest, RoomSpec, make_plan, summary
from tests.shapes import as_polygon

LAMP = LampModel()
DELTA = 0.15
# a door frame (two wall stubs, a 0.9 m gap), a pillar, and a slanted niche 0.25 m wide the
# robot cannot enter: deep in it no disc sees a whole cell, and the edge of what the stops
# see runs across the cells
DOOR_ROOM = as_polygon(shapely.Polygon(
    [(0, 0), (6, 0), (6, 4), (3.1, 4), (3.1, 2.45), (2.9, 2.45), (2.9, 4), (0, 4)],
    holes=[[(4.4, 1.0), (4.8, 1.0), (4.8, 1.3), (4.4, 1.3)]],
).difference(shapely.box(2.9, 0, 3.1, 1.55)).union(
    shapely.Polygon([(1.0, 3.99), (1.25, 3.99), (1.95, 5.4), (1.7, 5.4)])))
REACH = DOOR_ROOM.buffer(-0.4)
SETTINGS = PlanSettings(eps_m=0.25, room_eps_m=0.1, position_error_m=DELTA, search=False)


@functools.cache
def _samples_2cm() -> RoomSamples:
    return sample_room(DOOR_ROOM, 0.02)


Planned = tuple[Floor, DosePlan, np.ndarray, edge.EdgeClaim]


def _plan() -> Planned:
    fl = build_floor(DOOR_ROOM, REACH, SETTINGS, None, delta_m=DELTA)
    plan, live, _ = plan_grid_lp(fl, SETTINGS, None, method="pessimistic")
    t = np.zeros(fl.n_stops)
    at = {(float(x), float(y)): k for k, (x, y) in enumerate(fl.stops)}
    for (x, y), d in zip(plan.stops_xy, plan.dwell_s, strict=True):
        t[at[(float(x), float(y))]] = d
    n = fl.cells.n_cells
    # no max_cell_dwell_s: the rows held to the dose are the doseable ones, all claimed
    claim = edge.edge_claim(fl, t, live[:n], live[:n])
    return fl, plan, t, claim


@pytest.fixture(scope="module")
def planned() -> Planned:
    return _plan()


def test_the_edge_claim_changes_the_claim_not_the_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    with_edge = plan_dose(DOOR_ROOM, REACH, SETTINGS)
    monkeypatch.setattr(edge, "EDGE_LEVELS", 0)
    cells_only = plan_dose(DOOR_ROOM, REACH, SETTINGS)
    assert np.array_equal(with_edge.stops_xy, cells_only.stops_xy)
    assert np.array_equal(with_edge.dwell_s, cells_only.dwell_s)
    gained = with_edge.stats["edge_claimed_m2"]
    assert cells_only.stats["edge_claimed_m2"] == 0.0
    assert gained > 0.01  # the niche's
    assert with_edge.claimed_coverage_pct == pytest.approx(
        cells_only.claimed_coverage_pct + 100 * gained / DOOR_ROOM.area, abs=1e-9)
    # what is claimed is no longer not doseable; claim and the rest still make the room
    assert with_edge.unseen.area == pytest.approx(cells_only.unseen.area - gained, abs=1e-9)
    assert isinstance(with_edge.unseen, (shapely.Polygon, shapely.MultiPolygon))  # what reports take
    assert with_edge.unseen_pct + with_edge.claimed_coverage_pct == pytest.approx(100.0, abs=1e-6)
    assert with_edge.stats["edge_cells_split"] > 0


def test_the_claimed_sub_cells_lie_in_the_not_doseable_cells(planned: Planned) -> None:
    fl, plan, _, claim = planned
    assert claim.area_m2 > 0.01
    unseen_before = shapely.union(plan.unseen, claim.claimed)  # plan.unseen is after the claim
    assert shapely.area(shapely.difference(claim.claimed, unseen_before)) < 1e-9
    assert shapely.area(shapely.intersection(claim.claimed, plan.unseen)) < 1e-9
    # each level halves the spacing: the smallest sub-cell is the room cell / 2**levels
    assert claim.subcells_tested >= 4 * claim.cells_split


def test_no_sub_cell_is_claimed_where_the_as_stopped_audit_finds_it_short(planned: Planned) -> None:
    """Independent check (exact visibility polygons, 33 poses per stop): every sample in a
    claimed sub-cell gets the dose from the worst pose of each stop."""
    _, plan, _, claim = planned
    keep = plan.dwell_s > 0
    res = audit_as_stopped(DOOR_ROOM, plan.stops_xy[keep], plan.dwell_s[keep], LAMP, position_error_m=DELTA,
                           spacing_m=0.02, samples=_samples_2cm())
    inner = shapely.buffer(claim.claimed, -1e-6)
    inside = shapely.contains_xy(inner, *res.audit.samples_xy.T)
    assert inside.sum() > 20
    assert np.all(res.audit.dose_j_m2[inside] >= LAMP.dose_j_m2 * (1 - 1e-9))


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1))
def test_a_robot_anywhere_in_its_discs_doses_the_claimed_sub_cells(planned: Planned, seed: int) -> None:
    """Every stop moved to a random point of its disc (a fifth of them on its rim): the
    point dose on every sample inside a claimed sub-cell still reaches the dose."""
    _, plan, _, claim = planned
    rng = np.random.default_rng(seed)
    keep = plan.dwell_s > 0
    stops = plan.stops_xy[keep]
    ang = rng.uniform(0, 2 * np.pi, len(stops))
    rad = DELTA * np.where(rng.random(len(stops)) < 0.2, 1.0, np.sqrt(rng.random(len(stops))))
    moved = stops + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    res = audit_dose(DOOR_ROOM, moved, plan.dwell_s[keep], LAMP, spacing_m=0.02, samples=_samples_2cm())
    inside = shapely.contains_xy(shapely.buffer(claim.claimed, -1e-6), *res.samples_xy.T)
    assert inside.sum() > 20
    assert np.all(res.dose_j_m2[inside] >= LAMP.dose_j_m2 * (1 - 1e-9))


def test_no_claim_without_a_claimed_neighbour_or_dwell(planned: Planned) -> None:
    fl, _, t, _ = planned
    n = fl.cells.n_cells
    nothing = edge.edge_claim(fl, t, np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))
    assert nothing.area_m2 == 0.0 and nothing.cells_split == 0
    idle = edge.edge_claim(fl, np.zeros_like(t), np.ones(n, dtype=bool), np.zeros(n, dtype=bool))
    assert idle.area_m2 == 0.0


def test_the_plan_summary_gives_the_edge_claim(tmp_path: Path) -> None:
    room = tmp_path / "room.geojson"
    room.write_text(json.dumps(shapely.geometry.mapping(DOOR_ROOM)))
    result = make_plan(PlanRequest(room=RoomSpec(source=room), settings=SETTINGS, route=False))
    s = summary(result)
    assert s["edge_claimed_m2"] == result.dose.stats["edge_claimed_m2"] > 0.01
    assert s["coverage_pct"] + s["unreachable_pct"] == pytest.approx(100.0, abs=1e-6)
