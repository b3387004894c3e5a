"""The as-stopped audit: the dose of the worst of each stop's sampled poses, per sample."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.plan_summary import audit_rows
from planning.dose.audit import audit_dose, sample_room
from planning.dose.lamp import LampModel
from planning.dose.planner import PlanSettings, plan_dose
from planning.dose.robust_audit import DEFAULT_RING_POSES, audit_as_stopped, stop_poses
from planning.pipeline import PlanRequest, RoomSpec, make_plan, summary
from tests.shapes import as_polygon

LAMP = LampModel()
DELTA = 0.15
# a door frame (two wall stubs, a 0.9 m gap) and a pillar, as in test_robust
DOOR_ROOM = as_polygon(shapely.Polygon(
    [(0, 0), (6, 0), (6, 4), (3.1, 4), (3.1, 2.45), (2.9, 2.45), (2.9, 4), (0, 4)],
    holes=[[(4.4, 1.0), (4.8, 1.0), (4.8, 1.3), (4.4, 1.3)]],
).difference(shapely.box(2.9, 0, 3.1, 1.55)))
REACH = DOOR_ROOM.buffer(-0.4)
STOPS = np.array([[1.2, 1.0], [2.4, 2.0], [4.0, 3.0], [5.3, 0.6]])
DWELL = np.array([900.0, 1500.0, 700.0, 1100.0])


def test_delta_zero_is_the_point_audit_exactly() -> None:
    samples = sample_room(DOOR_ROOM, 0.05)
    point = audit_dose(DOOR_ROOM, STOPS, DWELL, LAMP, spacing_m=0.05, samples=samples)
    zero = audit_as_stopped(DOOR_ROOM, STOPS, DWELL, LAMP, position_error_m=0.0, spacing_m=0.05, samples=samples)
    assert zero.poses_per_stop == 1
    assert np.array_equal(zero.audit.dose_j_m2, point.dose_j_m2)
    assert zero.coverage_pct == point.coverage_pct and zero.audit.min_ratio == point.min_ratio


def test_as_stopped_dose_is_at_most_the_point_dose_and_lower_near_the_door() -> None:
    samples = sample_room(DOOR_ROOM, 0.05)
    point = audit_dose(DOOR_ROOM, STOPS, DWELL, LAMP, spacing_m=0.05, samples=samples)
    robust = audit_as_stopped(DOOR_ROOM, STOPS, DWELL, LAMP, position_error_m=DELTA, spacing_m=0.05,
                              samples=samples)
    assert robust.poses_per_stop == 1 + DEFAULT_RING_POSES and robust.n_poses_skipped == 0
    assert np.all(robust.audit.dose_j_m2 <= point.dose_j_m2)
    assert robust.coverage_pct < point.coverage_pct
    # somewhere the centre sees but some pose of the disc does not: dose lost whole
    lost = (point.dose_j_m2 > 0) & (robust.audit.dose_j_m2 < 0.5 * point.dose_j_m2)
    assert lost.any()


def test_in_the_open_the_worst_pose_is_the_farthest() -> None:
    """One stop in a square: E(d + delta) <= as-stopped <= E(d + delta cos(pi/M)) beyond the
    shadow, and zero within the shadow radius of the disc's near side."""
    room = shapely.box(-3.0, -3.0, 3.0, 3.0)
    dwell = 1000.0
    res = audit_as_stopped(room, [[0.0, 0.0]], [dwell], LAMP, position_error_m=DELTA, spacing_m=0.05)
    d = np.hypot(res.audit.samples_xy[:, 0], res.audit.samples_xy[:, 1])
    got = res.audit.dose_j_m2 / dwell
    rs, m = LAMP.shadow_radius_m, DEFAULT_RING_POSES
    far = d >= rs + DELTA
    lo = LAMP.floor_irradiance_w_m2(d[far] + DELTA)
    hi = LAMP.floor_irradiance_w_m2(d[far] + DELTA * math.cos(math.pi / m))
    assert np.all(got[far] >= lo * (1 - 1e-12)) and np.all(got[far] <= hi * (1 + 1e-12))
    assert np.all(got[d < rs + DELTA * math.cos(math.pi / m)] == 0.0)
    assert res.distance_error_rel == pytest.approx(3 * DELTA * (1 - math.cos(math.pi / m)) / (2 * LAMP.height_m))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    picks=st.lists(st.integers(0, DEFAULT_RING_POSES), min_size=len(STOPS), max_size=len(STOPS)),
    jitter=st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)), min_size=len(STOPS),
                    max_size=len(STOPS)),
)
def test_any_combination_of_sampled_poses_doses_at_least_the_as_stopped_figure(
    picks: list[int], jitter: list[tuple[float, float]]
) -> None:
    """The as-stopped dose is the minimum over the sampled poses, per stop and per sample:
    the point audit of any one combination of them is never below it."""
    stops = STOPS + np.array(jitter)
    inside = shapely.contains_xy(REACH, stops[:, 0], stops[:, 1])
    stops, dwell = stops[inside], DWELL[inside]
    picks = [p for p, k in zip(picks, inside, strict=True) if k]
    if len(stops) == 0:
        return
    samples = sample_room(DOOR_ROOM, 0.1)
    robust = audit_as_stopped(DOOR_ROOM, stops, dwell, LAMP, position_error_m=DELTA, spacing_m=0.1, samples=samples)
    chosen = np.array([stop_poses((x, y), DELTA, DEFAULT_RING_POSES)[j] for (x, y), j in zip(stops, picks,
                                                                                              strict=True)])
    combo = audit_dose(DOOR_ROOM, chosen, dwell, LAMP, spacing_m=0.1, samples=samples)
    assert np.all(combo.dose_j_m2 >= robust.audit.dose_j_m2 * (1 - 1e-12))


def test_a_robust_plan_is_not_found_broken_as_stopped() -> None:
    plan = plan_dose(DOOR_ROOM, REACH, PlanSettings(eps_m=0.25, room_eps_m=0.1, position_error_m=DELTA))
    keep = plan.dwell_s > 1e-6
    robust = audit_as_stopped(DOOR_ROOM, plan.stops_xy[keep], plan.dwell_s[keep], LAMP, position_error_m=DELTA,
                              spacing_m=0.05)
    assert robust.coverage_pct >= plan.claimed_coverage_pct - 0.1
    # the plan at exact points is broken by the disc: the audit sees it
    exact = plan_dose(DOOR_ROOM, REACH, PlanSettings(eps_m=0.25, room_eps_m=0.1))
    keep = exact.dwell_s > 1e-6
    moved = audit_as_stopped(DOOR_ROOM, exact.stops_xy[keep], exact.dwell_s[keep], LAMP, position_error_m=DELTA,
                             spacing_m=0.05)
    assert moved.coverage_pct < exact.claimed_coverage_pct - 0.5


def test_the_summary_and_uvc_plan_give_the_as_stopped_figure(tmp_path: Path) -> None:
    room = tmp_path / "room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [3, 0], [3, 2], [0, 2], [0, 0]]]}))
    settings = PlanSettings(eps_m=0.25, room_eps_m=0.05, position_error_m=DELTA)
    spec = RoomSpec(source=room)
    result = make_plan(PlanRequest(room=spec, settings=settings, route=False, as_stopped_audit=True))
    s = summary(result)
    assert result.as_stopped is not None and result.audit is not None
    assert s["audited_as_stopped_coverage_pct"] == result.as_stopped.coverage_pct
    assert s["audited_as_stopped_coverage_pct"] <= s["audited_coverage_pct"]
    assert s["audited_as_stopped_coverage_pct"] >= s["coverage_pct"] - 0.2
    assert s["audited_free_as_stopped_coverage_pct"] is None  # a polygon room
    assert s["audited_doseable_as_stopped_coverage_pct"] >= 99.85
    assert s["as_stopped_poses_per_stop"] == 1 + DEFAULT_RING_POSES
    assert "as_stopped_audit_s" in result.timings_s
    rows = dict(audit_rows(result, s))
    assert rows["as stopped"].startswith(f"{s['audited_as_stopped_coverage_pct']:.2f} % audited")
    plain = summary(make_plan(PlanRequest(room=spec, settings=settings, route=False)))
    assert plain["audited_as_stopped_coverage_pct"] is None
