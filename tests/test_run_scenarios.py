"""Whole missions through ``uvc run --dry-run --headless``: each scenario's outcome, exit
code and report as a user would expect them; lock, unclean-run refusal, resume after
SIGKILL (the planned dose delivered exactly once), time window.

Runs on ``sim_fixtures/missions/test_room.toml`` (coarse grids: it plans in about a
second). Scenario files are written per test so their triggers hit a stop whose dwell
is long enough (the shipped ones target the HRI-lab mission).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from mission.cli import main
from mission.exitcodes import ExitCode

from .conftest import FIXTURES, REPO

MISSION = FIXTURES / "missions" / "test_room.toml"


@pytest.fixture(scope="module")
def plan_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Plan the test room once; tests copy the cached plan into their run directory."""
    run = tmp_path_factory.mktemp("plan_once")
    code = main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run)])
    assert code == 0
    return run / "plan"


@pytest.fixture
def run_dir(tmp_path: Path, plan_cache: Path) -> Path:
    import shutil

    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(plan_cache, run / "plan")
    return run


def plan_stops(run: Path) -> list[dict[str, Any]]:
    plan = json.loads((run / "plan" / "plan.json").read_text())
    order = plan["route"]["order"]
    return [plan["waypoints"][i] for i in order]


def long_stop(run: Path, min_s: float = 80.0) -> int:
    """Visit position of the first stop with at least ``min_s`` of dwell."""
    for pos, w in enumerate(plan_stops(run)):
        if w["dwell_s"] >= min_s and pos >= 1:
            return pos
    raise AssertionError("the test room plan has no long stop")


def scenario(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def run(run: Path, *extra: str) -> tuple[int, dict[str, Any] | None]:
    code = main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run), *extra])
    report_path = run / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else None
    return code, report


def journal(run: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (run / "journal.jsonl").read_text().splitlines() if line.strip()]


def assert_exact_dose(report: dict[str, Any]) -> None:
    for stop in report["stops"]:
        if stop["status"] == "done":
            assert stop["delivered_s"] == pytest.approx(stop["planned_s"], abs=1e-9)
        assert stop["delivered_s"] <= stop["planned_s"] + 1e-9


def test_nominal(run_dir: Path) -> None:
    code, report = run(run_dir)
    assert code == ExitCode.OK
    assert report is not None and report["outcome"] == "complete"
    assert report["interruptions"] == [] and report["skipped_stops"] == []
    assert report["delivered_dwell_s"] == pytest.approx(report["planned_dwell_s"])
    assert report["audit"]["audited_coverage_pct"] >= report["planned_coverage_pct"] - 0.2
    assert report["audit"]["edge_levels"] == 2  # planner.audit_edge_levels' default
    assert report["audit"]["finest_spacing_m"] in (0.05, 0.025, 0.0125)
    assert (run_dir / "dose.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert_exact_dose(report)
    events = [e["event"] for e in journal(run_dir)]
    # arming in order before the lamp: confirmation, countdown (armed), then lamp on
    assert events.index("confirmed") < events.index("armed") < events.index("lamp_on")
    assert events[-1] == "journal_closed"


def test_the_report_audit_follows_planner_audit_edge_levels(tmp_path: Path) -> None:
    """planner.audit_edge_levels = 0: the report's audit (and the plan's) is not refined."""
    text = MISSION.read_text().replace("[planner]\n", "[planner]\naudit_edge_levels = 0\n", 1)
    text = text.replace('"../maps/', f'"{FIXTURES / "maps"}/').replace('"../../out/', f'"{tmp_path}/out/')
    mission = tmp_path / "mission.toml"
    mission.write_text(text)
    run = tmp_path / "run"
    code = main(["run", str(mission), "--dry-run", "--headless", "-o", str(run)])
    assert code == ExitCode.OK
    report = json.loads((run / "report.json").read_text())
    assert report["audit"]["edge_levels"] == 0 and report["audit"]["finest_spacing_m"] == 0.05
    plan = json.loads((run / "plan" / "plan.json").read_text())
    assert plan["summary"]["audit_edge_levels"] == 0


def test_door_opens_mid_dwell(tmp_path: Path, run_dir: Path) -> None:
    pos = long_stop(run_dir)
    scen = scenario(
        tmp_path, f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 30.0\nkind = "door_open"\nduration_s = 20.0\n'
    )
    code, report = run(run_dir, "--scenario", str(scen))
    assert code == ExitCode.OK
    assert report is not None and report["outcome"] == "complete"
    causes = [i["cause"] for i in report["interruptions"]]
    assert len(causes) == 1 and "door open" in causes[0]
    assert report["interruptions"][0]["stop"] == pos
    assert_exact_dose(report)
    ev = journal(run_dir)
    # the lamp went off at the instant the door opened: the stop had exactly 30 s then
    opened = next(e for e in ev if e["event"] == "interrupted")
    credits = [e for e in ev if e["event"] == "credit" and e["stop"] == pos and e["t_s"] <= opened["t_s"]]
    # the tick that sees the door comes 1e-6 s after the event (the runner's wake-up),
    # give or take the float rounding of the mission clock there
    assert credits[-1]["delivered_s"] == pytest.approx(30.0, abs=2e-6)
    offs = [e for e in ev if e["event"] == "lamp_off" and e["t_s"] >= opened["t_s"]]
    assert offs and offs[0]["t_s"] == pytest.approx(opened["t_s"])


def test_motion_in_countdown_keeps_the_lamp_off(tmp_path: Path, run_dir: Path) -> None:
    scen = scenario(tmp_path, '[[event]]\nat_phase = "countdown"\nafter_s = 1.0\nkind = "motion"\nduration_s = 15.0\n')
    code, report = run(run_dir, "--scenario", str(scen))
    assert code == ExitCode.OK and report is not None
    ev = journal(run_dir)
    first_on = next(e["t_s"] for e in ev if e["event"] == "lamp_on")
    seen = next(e["t_s"] for e in ev if e["event"] == "interrupted")
    # motion seen 1 s into the countdown, gone 15 s later; then clear time (5 s) and a
    # whole new countdown (3 s) before the lamp may come on
    assert first_on >= seen + 15.0 + 5.0 + 3.0 - 1e-6
    assert "motion detected" in report["interruptions"][0]["cause"]


def test_estop_then_release(tmp_path: Path, run_dir: Path) -> None:
    scen = scenario(tmp_path, '[[event]]\nat_stop = 1\nafter_s = 2.0\nkind = "estop_press"\nduration_s = 30.0\n')
    code, report = run(run_dir, "--scenario", str(scen))
    assert code == ExitCode.OK and report is not None and report["outcome"] == "complete"
    assert any("e-stop pressed" in i["cause"] for i in report["interruptions"])
    assert_exact_dose(report)


def test_safety_driver_silent(tmp_path: Path, run_dir: Path) -> None:
    pos = long_stop(run_dir)
    scen = scenario(
        tmp_path,
        f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 10.0\nkind = "driver_silent"\n'
        'role = "safety"\nduration_s = 5.0\n',
    )
    code, report = run(run_dir, "--scenario", str(scen))
    assert code == ExitCode.OK and report is not None and report["outcome"] == "complete"
    assert any("safety" in i["cause"] for i in report["interruptions"])
    assert_exact_dose(report)


def test_unreachable_stop_is_skipped_and_reported(tmp_path: Path, run_dir: Path) -> None:
    # The stop with the most dwell is blocked: the rest of the plan cannot stand in for it
    # (a short stop's dose can be made up by the driving and its neighbours' overlap).
    dwell = [w["dwell_s"] for w in plan_stops(run_dir)]
    pos = max(range(1, len(dwell)), key=lambda k: dwell[k])
    scen = scenario(tmp_path, f'[[event]]\nat_s = 0.0\nkind = "block"\nstop = {pos}\nradius_m = 0.3\nname = "cart"\n')
    code, report = run(run_dir, "--scenario", str(scen))
    assert report is not None
    assert pos in report["skipped_stops"]
    skipped = report["stops"][pos]
    assert skipped["status"] == "skipped" and "unreachable" in skipped["reason"]
    assert code == ExitCode.PARTIAL and report["outcome"].startswith("partial")
    assert_exact_dose(report)
    # the compensation pass re-planned over the reached stops and drove the extra dwell
    extra = [s for s in report["stops"] if s.get("compensation")]
    assert any(s["status"] == "done" and s["delivered_s"] > 0 for s in extra)
    names = [e["event"] for e in journal(run_dir)]
    assert "compensation_planned" in names
    # what stays under-dosed is audited and reported
    assert report["audit"]["under_dosed_area_m2"] >= 0.0


def test_battery_low_returns_to_dock(tmp_path: Path, run_dir: Path) -> None:
    pos = long_stop(run_dir)
    scen = scenario(
        tmp_path, f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 20.0\nkind = "battery_set"\nfraction = 0.05\n'
    )
    code, report = run(run_dir, "--scenario", str(scen))
    assert code == ExitCode.PARTIAL
    assert report is not None and "battery low" in report["outcome"]
    assert report["delivered_dwell_s"] < report["planned_dwell_s"]


def test_headless_needs_the_unattended_policy(tmp_path: Path) -> None:
    text = MISSION.read_text().replace("unattended = true", "unattended = false")
    text = text.replace('"../maps/test_room.geojson"', json.dumps(str(FIXTURES / "maps" / "test_room.geojson")))
    cfg = tmp_path / "m.toml"
    cfg.write_text(text)
    code = main(["run", str(cfg), "--dry-run", "--headless", "-o", str(tmp_path / "run")])
    assert code == ExitCode.REFUSED


def test_outside_the_time_window_is_refused(tmp_path: Path) -> None:
    now = dt.datetime.now()
    a = (now + dt.timedelta(hours=2)).strftime("%H:%M")
    b = (now + dt.timedelta(hours=3)).strftime("%H:%M")
    room_file = json.dumps(str(FIXTURES / "maps" / "test_room.geojson"))
    text = MISSION.read_text().replace('"../maps/test_room.geojson"', room_file)
    text += f'\n[schedule]\nnot_before = "{a}"\nnot_after = "{b}"\n'
    cfg = tmp_path / "m.toml"
    cfg.write_text(text)
    code = main(["run", str(cfg), "--dry-run", "--headless", "-o", str(tmp_path / "run")])
    assert code == ExitCode.REFUSED
    assert not (tmp_path / "run" / "journal.jsonl").exists()


# ------------------------------------------------------------ crash, busy, resume
def _spawn(run: Path, *extra: str) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen(
        [sys.executable, "-m", "mission", "run", str(MISSION), "--dry-run", "--headless", "-o", str(run), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=REPO,
    )


def _wait_for(predicate: Any, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError("timed out")


def _credited(run: Path, pos: int, min_s: float) -> bool:
    path = run / "journal.jsonl"
    if not path.exists():
        return False
    for line in path.read_text().splitlines():
        try:
            e = json.loads(line)
        except json.JSONDecodeError:
            continue
        if e.get("event") == "credit" and e.get("stop") == pos and e["delivered_s"] >= min_s:
            return True
    return False


def test_busy_then_sigkill_mid_dwell_then_resume_delivers_the_dose_once(tmp_path: Path, run_dir: Path) -> None:
    pos = long_stop(run_dir)
    proc = _spawn(run_dir, "--speed", "40")
    try:
        _wait_for(lambda: _credited(run_dir, pos, 20.0), timeout_s=120.0)
        # a second start while it runs: busy
        second = _spawn(run_dir)
        assert second.wait(timeout=60) == ExitCode.BUSY, second.stderr.read().decode() if second.stderr else ""
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    state = json.loads((run_dir / "state.json").read_text())
    assert state["clean"] is False
    # without the unattended resume policy a new start without --resume refuses (under
    # the test room's policy it resumes by itself: tests/test_nights_cron.py)
    text = MISSION.read_text().replace('unattended_resume = "resume"', 'unattended_resume = "refuse"')
    text = text.replace('"../maps/test_room.geojson"', json.dumps(str(FIXTURES / "maps" / "test_room.geojson")))
    refuse = tmp_path / "refuse.toml"
    refuse.write_text(text)
    assert main(["run", str(refuse), "--dry-run", "--headless", "-o", str(run_dir)]) == ExitCode.REFUSED
    # the resumed run delivers what was still owed, no second counted twice
    code, report = run(run_dir, "--resume")
    assert code == ExitCode.OK, report
    assert report is not None and report["outcome"] == "complete" and report["resumed"] == 1
    planned = plan_stops(run_dir)
    assert [s["planned_s"] for s in report["stops"]] == pytest.approx([w["dwell_s"] for w in planned])
    assert_exact_dose(report)
    assert report["delivered_dwell_s"] == pytest.approx(sum(w["dwell_s"] for w in planned), abs=1e-6)
    # a resume after the clean end has nothing to resume
    code, _ = run(run_dir, "--resume")
    assert code == ExitCode.REFUSED


def test_sigterm_switches_the_lamp_off_and_leaves_a_resumable_run(run_dir: Path) -> None:
    pos = long_stop(run_dir)
    proc = _spawn(run_dir, "--speed", "40")
    try:
        _wait_for(lambda: _credited(run_dir, pos, 10.0), timeout_s=120.0)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == ExitCode.INTERRUPTED
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    ev = journal(run_dir)
    names = [e["event"] for e in ev]
    assert "lamp_off" in names[names.index("lamp_on"):]
    assert names[-1] == "journal_closed" and ev[-1]["clean"] is False
    code, report = run(run_dir, "--resume")
    assert code == ExitCode.OK and report is not None
    assert_exact_dose(report)


def test_lamp_hours_persist_across_runs(run_dir: Path) -> None:
    code, report = run(run_dir)
    assert code == ExitCode.OK and report is not None
    first = json.loads((run_dir / "lamp_hours.sim.json").read_text())["lamp_hours"]
    assert first == pytest.approx(report["lamp_on_s"] / 3600.0, rel=1e-6)
    code, report2 = run(run_dir)
    assert code == ExitCode.OK and report2 is not None
    second = json.loads((run_dir / "lamp_hours.sim.json").read_text())["lamp_hours"]
    assert second == pytest.approx(first + report2["lamp_on_s"] / 3600.0, rel=1e-6)
