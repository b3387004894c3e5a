"""As driven (issue 12, part 3), whole dry runs: the journal and the report carry the
robot's dwell poses, the delivered dose is audited at them, ``--resume`` keeps them, a
stop whose dwell pose lies outside its disc is flagged and compensated, and the shipped
localisation-jump scenario fires on the shipped HRI Lab mission.

Test-room runs reuse one plan (see ``tests/test_run_scenarios.py``).
"""

from __future__ import annotations

import json
import math
import shutil
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest

from mission.cli import main
from mission.config import load_config
from mission.exitcodes import ExitCode
from mission.runner import Mission, RunOptions

from .conftest import FIXTURES

MISSION = FIXTURES / "missions" / "test_room.toml"
HRI_MISSION = FIXTURES / "missions" / "hri_lab.toml"
ARRIVAL_ERROR_M = 0.1  # test_room: the default arrival tolerance
DELTA_M = 0.15  # the default position error


@pytest.fixture(scope="module")
def plan_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("asdriven_plan")
    assert main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run)]) == 0
    return run


@pytest.fixture
def run_dir(tmp_path: Path, plan_cache: Path) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(plan_cache / "plan", run / "plan")
    return run


def _run(run: Path, *extra: str, mission: Path = MISSION) -> tuple[int, dict[str, Any] | None]:
    code = main(["run", str(mission), "--dry-run", "--headless", "-o", str(run), *extra])
    path = run / "report.json"
    return code, (json.loads(path.read_text()) if path.exists() else None)


def _journal(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "journal.jsonl").read_text().splitlines() if line.strip()]


def _long_stop(run: Path, min_s: float = 80.0) -> int:
    plan = json.loads((run / "plan" / "plan.json").read_text())
    dwell = [plan["waypoints"][i]["dwell_s"] for i in plan["route"]["order"]]
    return next(pos for pos, t in enumerate(dwell) if t >= min_s and pos >= 1)


def _scenario(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_report_and_journal_carry_the_dwell_poses(plan_cache: Path) -> None:
    report = json.loads((plan_cache / "report.json").read_text())
    assert report["outcome"] == "complete" and report["position_error_m"] == DELTA_M
    assert report["audit"]["at"] == "dwell poses"
    poses = _journal(plan_cache)
    pose_lines = [e for e in poses if e["event"] == "pose"]
    offsets = []
    for pos, stop in enumerate(report["stops"]):
        assert stop["status"] == "done" and stop["poses"], pos
        assert {"x", "y", "planned_s", "delivered_s"} <= set(stop)
        assert sum(p["dwell_s"] for p in stop["poses"]) == pytest.approx(stop["delivered_s"], abs=1e-9)
        mine = [e for e in pose_lines if e["stop"] == pos]
        assert mine[0]["why"] == "lamp_on" and mine[-1]["why"] == "end"
        # a record at least every 10 s of credited dwell
        marks = [e["delivered_s"] for e in mine]
        assert max(b - a for a, b in pairwise(marks)) <= 10.0 + 1e-6
        assert sum(p["records"] for p in stop["poses"]) == len(mine)
        for p in stop["poses"]:
            offsets.append(math.hypot(p["x"] - stop["x"], p["y"] - stop["y"]))
        assert stop["max_offset_m"] == pytest.approx(max(offsets[-len(stop["poses"]):]))
        assert stop["outside_disc"] is False
    # the sim navigator stopped within its arrival error, and not on the planned points
    assert max(offsets) < ARRIVAL_ERROR_M
    assert sum(o > 0.01 for o in offsets) > 0.8 * len(offsets)
    assert report["outside_disc_stops"] == []
    assert report["audit"]["dwell_poses"] == sum(len(s["poses"]) for s in report["stops"])
    assert report["audit"]["at_planned_coverage_pct"] is not None
    # every scripted world event and the relocalisation of each leg is journalled (none here)
    assert not [e for e in poses if e["event"] == "sim_event" and e["kind"] == "localisation_jump"]


def test_the_same_seed_drives_the_same_poses(run_dir: Path, plan_cache: Path) -> None:
    code, report = _run(run_dir)
    assert code == ExitCode.OK and report is not None
    first = json.loads((plan_cache / "report.json").read_text())
    assert [s["poses"] for s in report["stops"]] == [s["poses"] for s in first["stops"]]


def test_a_localisation_jump_outside_the_disc_is_audited_there_flagged_and_compensated(
    tmp_path: Path, run_dir: Path
) -> None:
    pos = _long_stop(run_dir)
    # the localisation jumps to the far side of the pillar (the room is 6 x 4 m, the
    # pillar in its middle): what the stop owed near its planned point is not delivered
    plan = json.loads((run_dir / "plan" / "plan.json").read_text())
    x, y = (plan["waypoints"][plan["route"]["order"][pos]][k] for k in ("x", "y"))
    dx, dy = round(6.0 - 2 * x, 3), round(4.0 - 2 * y, 3)
    scen = _scenario(
        tmp_path,
        f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 30.0\nkind = "localisation_jump"\ndx_m = {dx}\ndy_m = {dy}\n',
    )
    code, report = _run(run_dir, "--scenario", str(scen))
    assert report is not None, code
    ev = _journal(run_dir)
    fired = [e for e in ev if e["event"] == "sim_event" and e["kind"] == "localisation_jump"]
    assert len(fired) == 1
    stop = report["stops"][pos]
    # dwell went on at the stop ("moved" is journalled only while the lamp stays on)
    assert stop["status"] == "done" and stop["delivered_s"] == pytest.approx(stop["planned_s"])
    # the journal has the jumped pose at once, and the report splits the dwell there
    moved = [e for e in ev if e["event"] == "pose" and e["stop"] == pos and e["why"] == "moved"]
    assert len(moved) == 1 and moved[0]["delivered_s"] == pytest.approx(30.0, abs=1e-3)
    assert [p["dwell_s"] for p in stop["poses"]] == pytest.approx([30.0, stop["planned_s"] - 30.0], abs=1e-3)
    before, after = stop["poses"]
    assert (after["x"] - before["x"], after["y"] - before["y"]) == pytest.approx((dx, dy), abs=1e-9)
    assert stop["outside_disc"] is True and report["outside_disc_stops"] == [pos]
    assert stop["max_offset_m"] > DELTA_M
    # the compensation pass ran for it (the position-robust plan has the slack to absorb
    # it: whatever it planned was delivered; the exact plan below needs extra stops)
    assert len([e for e in ev if e["event"] == "compensation_planned"]) == 1
    assert all(s["status"] == "done" for s in report["stops"] if s.get("compensation"))
    assert code == ExitCode.OK and report["outcome"] == "complete"


@pytest.fixture(scope="module")
def exact_mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The test room planned for a robot that stops exactly on its points (position error
    0, no sim arrival error, an arrival tolerance below the stops' spacing along the walls):
    no slack, so a stop that dwelt elsewhere leaves cells short."""
    folder = tmp_path_factory.mktemp("exact")
    room_file = json.dumps(str(FIXTURES / "maps" / "test_room.geojson"))
    text = MISSION.read_text().replace('"../maps/test_room.geojson"', room_file)
    text = text.replace("[planner]\n", "[planner]\nposition_error_m = 0.0\n")
    text += "\n[sim]\narrival_error_m = 0.0\n\n[robot]\narrival_tolerance_m = 0.01\n"
    cfg = folder / "exact.toml"
    cfg.write_text(text)
    run = folder / "plan_once"
    assert main(["run", str(cfg), "--dry-run", "--headless", "-o", str(run)]) == 0
    return cfg, run


def test_the_compensation_covers_what_a_stop_outside_its_disc_left_short(
    tmp_path: Path, exact_mission: tuple[Path, Path]
) -> None:
    cfg, cached = exact_mission
    first = json.loads((cached / "report.json").read_text())
    assert first["outside_disc_stops"] == []  # stopped exactly: nothing outside a 0 m disc
    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(cached / "plan", run / "plan")
    pos = _long_stop(run)
    plan = json.loads((run / "plan" / "plan.json").read_text())
    x, y = (plan["waypoints"][plan["route"]["order"][pos]][k] for k in ("x", "y"))
    dx, dy = round(6.0 - 2 * x, 3), round(4.0 - 2 * y, 3)
    scen = _scenario(
        tmp_path,
        f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 5.0\nkind = "localisation_jump"\ndx_m = {dx}\ndy_m = {dy}\n',
    )
    code, report = _run(run, "--scenario", str(scen), mission=cfg)
    assert report is not None, code
    assert report["outside_disc_stops"] == [pos]
    extra = [s for s in report["stops"] if s.get("compensation")]
    assert extra and all(s["status"] == "done" and s["delivered_s"] > 0 for s in extra)
    base = sum(s["planned_s"] for s in report["stops"] if not s.get("compensation"))
    assert report["delivered_dwell_s"] == pytest.approx(base + sum(s["planned_s"] for s in extra))
    # bounded: the extra dwell is of the order of the dwell delivered at the wrong place
    misplaced_s = report["stops"][pos]["poses"][1]["dwell_s"]
    assert sum(s["planned_s"] for s in extra) < 3.0 * misplaced_s
    # the dose delivered at the dwell poses, compensation included, covers the room as planned
    assert report["audit"]["audited_coverage_pct"] >= report["planned_coverage_pct"] - 0.2
    assert code == ExitCode.OK and report["outcome"] == "complete"


def test_resume_keeps_the_journalled_poses_and_adds_to_them(run_dir: Path) -> None:
    pos = _long_stop(run_dir)
    cfg = load_config(MISSION)
    mission = Mission(cfg, RunOptions(dry_run=True, headless=True, run_dir=run_dir))
    mission.prepare()
    assert mission.ctx is not None

    def stop_mid_dwell() -> None:
        assert mission.ctx is not None
        if mission.ctx.progress.stops[pos].delivered_s >= 25.0:
            mission.request_stop()  # as SIGTERM would: lamp off, run left resumable

    mission.on_tick = stop_mid_dwell
    result = mission.run()
    assert result.code == ExitCode.INTERRUPTED
    state = json.loads((run_dir / "state.json").read_text())
    assert state["clean"] is False
    kept = state["stops"][pos]["poses"]
    assert [p["why"] for p in kept][0] == "lamp_on" and kept[-1]["why"] == "interrupted"
    first_run = [(p["t_s"], p["x"], p["y"]) for p in kept]

    code, report = _run(run_dir, "--resume")
    assert code == ExitCode.OK and report is not None and report["resumed"] == 1
    final = json.loads((run_dir / "state.json").read_text())["stops"][pos]["poses"]
    assert [(p["t_s"], p["x"], p["y"]) for p in final[: len(first_run)]] == first_run
    assert len(final) > len(first_run) and final[len(first_run)]["why"] == "lamp_on" and final[-1]["why"] == "end"
    stop = report["stops"][pos]
    assert sum(p["dwell_s"] for p in stop["poses"]) == pytest.approx(stop["planned_s"])
    # the resumed run drove back to the stop and stopped at the same seeded point (one
    # place, every record of both runs merged into it), within the arrival error
    assert len(stop["poses"]) == 1 and stop["poses"][0]["records"] == len(final)
    assert math.hypot(stop["poses"][0]["x"] - stop["x"], stop["poses"][0]["y"] - stop["y"]) < ARRIVAL_ERROR_M


@pytest.mark.slow
def test_shipped_localisation_jump_fires_on_the_shipped_hri_lab_mission(tmp_path: Path) -> None:
    run = tmp_path / "run"
    code, report = _run(run, "--scenario", str(FIXTURES / "scenarios" / "localisation_jump.toml"),
                        mission=HRI_MISSION)
    assert report is not None, code
    ev = _journal(run)
    fired = [e for e in ev if e["event"] == "sim_event" and e["kind"] == "localisation_jump"]
    assert len(fired) == 1, "the shipped scenario did not fire on the shipped mission"
    moved = [e for e in ev if e["event"] == "pose" and e["why"] == "moved"]
    assert len(moved) == 1
    pos = moved[0]["stop"]
    stop = report["stops"][pos]
    assert stop["status"] == "done" and len(stop["poses"]) == 2
    before, after = stop["poses"]
    assert (after["x"] - before["x"], after["y"] - before["y"]) == pytest.approx((0.2, 0.2), abs=1e-9)
    # 60 s into the dwell phase (more dwell if an interruption restarted the phase)
    assert moved[0]["delivered_s"] >= 60.0 - 1e-3
    assert before["dwell_s"] == pytest.approx(moved[0]["delivered_s"], abs=1e-3)
    assert after["dwell_s"] == pytest.approx(stop["planned_s"] - moved[0]["delivered_s"], abs=1e-3)
    assert stop["outside_disc"] is True and pos in report["outside_disc_stops"]
    assert any(e["event"] == "compensation_planned" for e in ev)
