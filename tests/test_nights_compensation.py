"""Issue 13, item 5 and the report part of item 11: the compensation pass has a budget
(``planner.compensation_max_s``, default a fraction of the plan, and the battery's reach),
covers what it can within it, and says what it leaves; a run whose delivered dose leaves
floor under-dosed never reports a plain ``complete``."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from shapely.geometry import Polygon

from mission.cli import main
from mission.compensation import compensation_budget
from mission.config import load_config
from mission.errors import ConfigError
from mission.exitcodes import ExitCode
from mission.report import honest_outcome
from mission.runner import exit_code_for
from planning.dose import grids
from planning.dose.compensate import (
    CAUSE_OUT_OF_SIGHT,
    CAUSE_OVER_BUDGET,
    COMPENSATION_BATTERY_SHARE,
    COMPENSATION_PLAN_FRACTION,
    delivered_dose,
    plan_compensation,
)
from planning.dose.lamp import LampModel
from trees.progress import MissionProgress, StopProgress

from .conftest import FIXTURES

LAMP = LampModel()
EPS_M = 0.1
#: A 6 x 3 m room; the far right end (x > 5) is a nook behind a wall stub, seen only
#: from the skipped stop.
ROOM = Polygon([(0, 0), (6, 0), (6, 3), (5.2, 3), (5.2, 1.0), (5.0, 1.0), (5.0, 3), (0, 3)])
REACHED = np.array([[1.0, 1.5], [3.0, 1.5]])
SKIPPED = np.array([[4.5, 0.5]])
MISSION = FIXTURES / "missions" / "test_room.toml"


def _pass(max_extra_s: float = math.inf) -> Any:
    return plan_compensation(
        ROOM, reached_xy=REACHED, delivered_xy=np.zeros((0, 2)), delivered_s=np.zeros(0),
        skipped_xy=SKIPPED, lamp=LAMP, room_eps_m=EPS_M, max_extra_s=max_extra_s, budget_from="test",
    )


def test_unbounded_pass_covers_every_cell_a_reached_stop_can_dose() -> None:
    full = _pass()
    assert full.stops and full.extra_s == pytest.approx(full.needed_s)
    assert full.covered_m2 > 0 and full.short_m2 >= full.covered_m2
    # the nook behind the stub is seen by no reached stop: left, and said why and where
    blind = [p for p in full.left if p["cause"] == CAUSE_OUT_OF_SIGHT]
    assert blind and all(p["x"] > 5.0 - 1e-9 for p in blind)
    for p in full.left:
        x0, y0, x1, y1 = p["bbox"]
        assert x0 <= p["x"] <= x1 and y0 <= p["y"] <= y1 and p["area_m2"] > 0


@pytest.mark.parametrize("share", [0.5, 0.1])
def test_the_pass_stays_within_its_budget_and_lists_what_it_leaves(share: float) -> None:
    full = _pass()
    budget = share * full.needed_s
    capped = _pass(budget)
    assert 0 < capped.extra_s <= budget * (1 + 1e-6)
    assert sum(t for _, _, t in capped.stops) == pytest.approx(capped.extra_s, rel=1e-6)
    assert capped.covered_m2 < full.covered_m2
    over = [p for p in capped.left if p["cause"] == CAUSE_OVER_BUDGET]
    assert over
    # accounting: covered + everything left is what the faulty stop left short
    assert capped.covered_m2 + sum(p["area_m2"] for p in capped.left) == pytest.approx(capped.short_m2, abs=1e-6)
    # and what it claims to cover, it covers: every covered cell gets the lethal dose
    cells = grids.room_cells(ROOM, EPS_M)
    dose = delivered_dose(ROOM, cells, np.array([[x, y] for x, y, _ in capped.stops]),
                          np.array([t for _, _, t in capped.stops]), LAMP)
    assert float(cells.area_m2[dose >= LAMP.dose_j_m2 * (1 - 1e-6)].sum()) >= capped.covered_m2 - 1e-6
    summary = capped.to_json()
    assert summary["budget_s"] == pytest.approx(budget) and summary["budget_from"] == "test"


def test_a_budget_of_nothing_plans_nothing() -> None:
    none = _pass(0.0)
    assert none.stops == [] and none.extra_s == 0.0 and none.covered_m2 == 0.0
    assert sum(p["area_m2"] for p in none.left) == pytest.approx(none.short_m2, abs=1e-6)


def _progress(planned: list[float]) -> MissionProgress:
    stops = [StopProgress(index=k, x_m=1.0, y_m=1.0, planned_s=t) for k, t in enumerate(planned)]
    return MissionProgress(run_id="r", plan_hash="h", stops=stops)


def test_budget_defaults_to_a_fraction_of_the_plan_and_the_battery_caps_it(tmp_path: Path) -> None:
    cfg = load_config(MISSION)
    progress = _progress([100.0, 300.0])
    budget, why = compensation_budget(cfg, progress, None)
    assert budget == pytest.approx(COMPENSATION_PLAN_FRACTION * 400.0) and "planner.compensation_max_s" in why
    budget, why = compensation_budget(cfg, progress, 50.0)
    assert budget == pytest.approx(COMPENSATION_BATTERY_SHARE * 50.0) and "battery" in why
    text = MISSION.read_text().replace("[planner]\n", "[planner]\ncompensation_max_s = 7.5\n")
    mine = tmp_path / "m.toml"
    mine.write_text(text.replace("../maps/", str(FIXTURES / "maps") + "/"))
    assert compensation_budget(load_config(mine), progress, 1e9)[0] == 7.5
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("compensation_max_s = 7.5", "compensation_max_s = -1").replace(
        "../maps/", str(FIXTURES / "maps") + "/"))
    with pytest.raises(ConfigError, match=r"planner.compensation_max_s = -1"):
        load_config(bad)


def test_an_under_dosed_run_is_never_plain_complete() -> None:
    not_doseable = {"area_m2": 0.07, "causes": {"not doseable": {"area_m2": 0.07, "why": "..."}},
                    "parts": [{"area_m2": 0.07, "x": -4.17, "y": -1.41, "bbox": [-4.3, -1.5, -4.0, -1.3]}]}
    outcome = honest_outcome(not_doseable)
    assert outcome != "complete" and "not doseable" in outcome and "(-4.17, -1.41)" in outcome
    assert exit_code_for(outcome) == ExitCode.OK  # the plan said so up front; the mission did its part
    faulty = {"area_m2": 0.3, "causes": {"not doseable": {"area_m2": 0.07, "why": ""},
                                         "interrupted": {"area_m2": 0.23, "why": ""}},
              "parts": [{"area_m2": 0.3, "x": 1.0, "y": 2.0, "bbox": [0, 0, 1, 1]}]}
    outcome = honest_outcome(faulty)
    assert outcome.startswith("partial:") and "interrupted 0.230 m^2" in outcome
    assert exit_code_for(outcome) == ExitCode.PARTIAL


# -- whole runs on the test room ----------------------------------------------------------
@pytest.fixture(scope="module")
def plan_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("plan_once")
    assert main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run)]) == 0
    return run / "plan"


def _run(
    tmp_path: Path, plan_cache: Path, mission: Path, *extra: str
) -> tuple[int, dict[str, Any], list[dict[str, Any]]]:
    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(plan_cache, run / "plan")
    code = main(["run", str(mission), "--dry-run", "--headless", "-o", str(run), *extra])
    report = json.loads((run / "report.json").read_text())
    journal = [json.loads(line) for line in (run / "journal.jsonl").read_text().splitlines() if line.strip()]
    return code, report, journal


def test_a_capped_compensation_reports_what_stays_under_dosed(tmp_path: Path, plan_cache: Path) -> None:
    """The shipped unreachable-stop scenario with a tight budget: the pass plans no more
    than the budget, the mission goes on to the end (no preflight abort), and the report
    lists what stays under-dosed with area, place and cause."""
    text = MISSION.read_text().replace("[planner]\n", "[planner]\ncompensation_max_s = 60.0\n")
    mission = tmp_path / "capped.toml"
    mission.write_text(text.replace("../maps/", str(FIXTURES / "maps") + "/"))
    code, report, journal = _run(tmp_path, plan_cache, mission, "--strict", "--scenario",
                                 str(FIXTURES / "scenarios" / "unreachable_stop.toml"))
    assert code == ExitCode.PARTIAL, report["outcome"]
    assert not report["outcome"].startswith("aborted")
    planned = [e for e in journal if e["event"] == "compensation_planned"]
    assert len(planned) == 1
    summary = planned[0]["summary"]
    assert summary["budget_s"] == 60.0 and summary["budget_from"] == "planner.compensation_max_s"
    assert sum(s["planned_s"] for s in planned[0]["stops"]) <= 60.0 + 1e-6
    assert summary["needed_s"] > 60.0 and summary["left"]
    assert report["compensation"] == summary
    nd = report["not_dosed"]
    assert nd["area_m2"] == pytest.approx(report["audit"]["under_dosed_area_m2"])
    assert nd["area_m2"] > 0 and "unreachable" in nd["causes"]
    part = nd["parts"][0]
    x0, y0, x1, y1 = part["bbox"]
    assert part["area_m2"] > 0 and x0 <= part["x"] <= x1 and y0 <= part["y"] <= y1 and part["causes"]
    assert part["min_dose_ratio"] < 1.0
