"""planner.max_cell_dwell_s: cells that no single stop could dose within the limit are
left out of the plan, reported, and kept out of the claim unless dosed anyway."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely

from planning.dose import grids, sight
from planning.dose.audit import audit_dose
from planning.dose.floor import COARSE_M
from planning.dose.irradiance import cell_irradiance
from planning.dose.lamp import LampModel
from planning.dose.planner import InfeasibleError, PlanSettings, plan_dose
from planning.errors import InputError
from tests.test_robust import DOOR_ROOM

REACH = DOOR_ROOM.buffer(-0.4)
BASE: dict[str, Any] = {"eps_m": 0.5, "room_eps_m": 0.2, "search": False}  # PlanSettings keywords
LAMP = LampModel()


def _best_single_stop_dwell_s() -> tuple[grids.RoomCells, np.ndarray]:
    """Independently of the planner's passes: every candidate stop against every room cell
    (the same cells and stops the planner makes), the dwell each cell needs from its best
    stop alone."""
    m = int(math.floor(COARSE_M / BASE["room_eps_m"] + 1e-9))
    anchor = m * BASE["room_eps_m"] if m >= 2 else None
    cells = grids.room_cells(DOOR_ROOM, BASE["room_eps_m"], anchor, BASE["room_eps_m"])
    stops = grids.stop_points(REACH, BASE["eps_m"])
    views = sight.build_views(sight.Boundary.from_polygon(DOOR_ROOM), stops)
    e = cell_irradiance(views, np.arange(len(stops)), cells, np.arange(cells.n_cells), LAMP)
    best = e.max(axis=0)
    with np.errstate(divide="ignore"):
        return cells, np.where(best > 0, LAMP.dose_j_m2 / best, np.inf)


def test_a_generous_limit_plans_exactly_as_no_limit() -> None:
    free = plan_dose(DOOR_ROOM, REACH, PlanSettings(**BASE))
    capped = plan_dose(DOOR_ROOM, REACH, PlanSettings(**BASE, max_cell_dwell_s=1e6))
    assert "costly_cells" not in free.stats and free.left_out.is_empty
    assert capped.stats["costly_cells"] == 0 and capped.left_out.is_empty
    assert capped.total_dwell_s == free.total_dwell_s
    assert np.array_equal(capped.stops_xy, free.stops_xy)


def test_cells_no_stop_can_dose_within_the_limit_are_left_out_reported_and_not_claimed() -> None:
    cap_s = 600.0
    free = plan_dose(DOOR_ROOM, REACH, PlanSettings(**BASE))
    capped = plan_dose(DOOR_ROOM, REACH, PlanSettings(**BASE, max_cell_dwell_s=cap_s))
    st = capped.stats
    assert st["max_cell_dwell_s"] == cap_s and st["costly_cells"] > 0 and st["costly_passes"] >= 1
    assert capped.total_dwell_s < free.total_dwell_s
    # every cell left out needs more than the limit from its best stop (checked densely)
    cells, need_s = _best_single_stop_dwell_s()
    costly_cells = shapely.union_all(cells.geometries(np.flatnonzero(need_s > cap_s)))
    assert capped.left_out.area > 0
    assert shapely.difference(capped.left_out, costly_cells.buffer(1e-9)).area < 1e-9
    left_m2 = st["costly_area_m2"] - st["costly_dosed_anyway_m2"]
    assert capped.left_out.area == pytest.approx(left_m2, abs=1e-9)
    assert sum(p["area_m2"] for p in st["costly_parts"]) <= left_m2 + 1e-9
    # the claim: the room but what is left out; free claims the whole room
    assert free.claimed_coverage_pct == pytest.approx(100.0)
    assert capped.claimed_coverage_pct == pytest.approx(100.0 * (1 - left_m2 / DOOR_ROOM.area), abs=1e-6)
    # the independent audit finds no under-dosed point outside what was left out
    audit = audit_dose(DOOR_ROOM, capped.stops_xy, capped.dwell_s, LAMP, spacing_m=0.05)
    assert audit.coverage_pct < 100.0
    outside = shapely.difference(audit.under_dosed, capped.left_out.buffer(0.05 * math.sqrt(2)))
    assert outside.area < 1e-6


def test_a_limit_no_cell_can_meet_is_a_planning_error() -> None:
    with pytest.raises(InfeasibleError, match="max_cell_dwell_s = 10 s"):
        plan_dose(DOOR_ROOM, REACH, PlanSettings(**BASE, max_cell_dwell_s=10.0))


@pytest.mark.parametrize("bad", [0.0, -5.0, math.inf, math.nan, "600", True])
def test_the_limit_must_be_a_positive_number(bad: object) -> None:
    with pytest.raises(InputError) as err:
        PlanSettings(max_cell_dwell_s=bad)  # type: ignore[arg-type]  # the error under test
    assert err.value.field == "max_cell_dwell_s"


# ------------------------------------------------------------- uvc plan and the config
def test_uvc_plan_reports_what_the_limit_left_out(tmp_path: Path) -> None:
    from tests.test_cmd_plan import load_doc, run_uvc

    room = tmp_path / "door_room.geojson"
    room.write_text(json.dumps(shapely.geometry.mapping(DOOR_ROOM)))
    out = tmp_path / "p"
    run = run_uvc(["plan", str(room), "--eps-m", "0.5", "--room-eps-m", "0.2", "--no-search", "--position-error-m", "0",
                   "--audit-spacing-m", "0.05", "--max-cell-dwell-s", "600", "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    s = doc["summary"]
    assert doc["parameters"]["max_cell_dwell_s"] == 600
    assert s["max_cell_dwell_s"] == 600 and s["left_out_area_m2"] > 0 and s["left_out_parts"]
    assert s["coverage_pct"] == pytest.approx(100 * (1 - s["left_out_area_m2"] / DOOR_ROOM.area), abs=1e-6)
    line = next(x for x in run.out.splitlines() if x.startswith("left out"))
    assert f"{s['left_out_area_m2']:.3f} m^2 no single stop could dose within 600 s" in line
    bad = run_uvc(["plan", str(room), "--max-cell-dwell-s", "-1", "-o", str(tmp_path / "b")])
    assert bad.code == 3 and "--max-cell-dwell-s = '-1': must be a positive number" in bad.err
    assert "Traceback" not in bad.err


def test_the_config_key_reaches_the_planner(tmp_path: Path) -> None:
    from mission.config import load_config
    from mission.errors import ConfigError
    from mission.plan import plan_request
    from tests.test_config import BASE, write

    assert plan_request(load_config(write(tmp_path, BASE))).settings.max_cell_dwell_s is None
    cfg = load_config(write(tmp_path, BASE + "\n[planner]\nmax_cell_dwell_s = 7200\n"))
    assert plan_request(cfg).settings.max_cell_dwell_s == 7200
    with pytest.raises(ConfigError, match=r"planner.max_cell_dwell_s = 0(\.0)?: must be a positive number of seconds"):
        load_config(write(tmp_path, BASE + "\n[planner]\nmax_cell_dwell_s = 0\n"))
