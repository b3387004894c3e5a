"""The run report blames the plan, not the driving, for floor the plan said it cannot
dose: plan.json carries that region (``not_doseable``) and the report's causes use it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from shapely.geometry.base import BaseGeometry

from mission.report import CAUSE_AS_DRIVEN, CAUSE_NOT_DOSEABLE, honest_outcome, under_dosed_breakdown
from planning.dose.audit import audit_dose, sample_room
from planning.dose.lamp import LampModel
from trees.progress import MissionProgress, StopProgress, StopStatus

ROOM = shapely.box(0.0, 0.0, 4.0, 3.0)
LAMP = LampModel(shadow_radius_m=0.0)
SPACING_M = 0.05


def _breakdown(not_doseable: BaseGeometry | None) -> dict[str, Any]:
    planned = np.array([[2.0, 1.5]])
    # just enough at the farthest corners from the planned point...
    dwell_s = LAMP.dwell_for_dose_s(math.hypot(2.0, 1.5)) * 1.001
    # ...and the robot dwelt 0.1 m to the right: the left corners come out short
    driven = planned + np.array([[0.1, 0.0]])
    samples = sample_room(ROOM, SPACING_M)
    at_planned = audit_dose(ROOM, planned, np.array([dwell_s]), LAMP, spacing_m=SPACING_M, samples=samples)
    as_driven = audit_dose(ROOM, driven, np.array([dwell_s]), LAMP, spacing_m=SPACING_M, samples=samples)
    assert at_planned.coverage_pct >= 100.0 - 1e-9 and as_driven.coverage_pct < 99.99
    stop = StopProgress(0, 2.0, 1.5, planned_s=dwell_s, delivered_s=dwell_s, status=StopStatus.DONE)
    progress = MissionProgress(run_id="r", plan_hash="h", stops=[stop])
    return under_dosed_breakdown(ROOM, progress, as_driven, at_planned, samples, LAMP, [], "complete",
                                 not_doseable)


def test_short_floor_the_plan_never_claimed_is_not_blamed_on_the_driving() -> None:
    without = _breakdown(None)
    assert set(without["causes"]) == {CAUSE_AS_DRIVEN}
    assert honest_outcome(without).startswith("partial:")
    # the plan said it cannot dose the left strip: what is short there is its own
    strip = shapely.box(0.0, 0.0, 0.3, 3.0)
    within = _breakdown(strip)
    assert set(within["causes"]) == {CAUSE_NOT_DOSEABLE}
    assert within["area_m2"] == without["area_m2"]
    assert honest_outcome(within).startswith("complete except not doseable")
    # a region that holds only one corner leaves the other one's shortfall on the driving
    corner = _breakdown(shapely.box(0.0, 0.0, 0.3, 0.3))
    assert set(corner["causes"]) == {CAUSE_NOT_DOSEABLE, CAUSE_AS_DRIVEN}
    assert 0 < corner["causes"][CAUSE_NOT_DOSEABLE]["area_m2"] < within["area_m2"]


def test_plan_json_carries_the_not_doseable_region(tmp_path: Path) -> None:
    from planning.planfile import read_plan
    from tests.test_cmd_plan import load_doc, run_uvc

    # a hook behind the room's top-right corner: no stop sees into it
    hook = [[0, 0], [4, 0], [4, 4], [2, 4], [2, 3.7], [3.7, 3.7], [3.7, 3], [0, 3], [0, 0]]
    room = tmp_path / "hook.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [hook]}))
    out = tmp_path / "p"
    run = run_uvc(["plan", str(room), "--eps-m", "0.5", "--room-eps-m", "0.1", "--no-audit", "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    assert doc["summary"]["unreachable_pct"] > 0
    saved = read_plan(out / "plan.json")
    assert saved.not_doseable is not None
    area = shapely.geometry.shape(doc["room"]).area
    assert saved.not_doseable.area == pytest.approx(doc["summary"]["unreachable_pct"] / 100 * area, rel=1e-6)
    assert shapely.geometry.box(2.0, 3.7, 3.5, 4.0).difference(saved.not_doseable).area < 1e-9
