"""Issue 13, item 1: the shipped scenarios fire on the shipped missions, and an event
that never fires is reported (a warning in the report, exit 13 with ``--strict``).

Every shipped file runs on ``sim_fixtures/missions/test_room.toml`` (dry run, headless,
``--strict``) and the journal must show the event and its consequence."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from drivers.clock import SimClock
from drivers.sim.scenario import ScenarioError, Trigger, load_scenario, parse_scenario
from drivers.sim.world import SimWorld
from mission.cli import main
from mission.exitcodes import ExitCode

from .conftest import FIXTURES

MISSION = FIXTURES / "missions" / "test_room.toml"
SCENARIOS = FIXTURES / "scenarios"
Journal = list[dict[str, Any]]


# -- the trigger --------------------------------------------------------------------------
def test_at_dwell_frac_is_a_trigger_on_the_stop_s_own_dwell() -> None:
    sc = parse_scenario({"event": [{"kind": "door_open", "at_stop": 1, "at_dwell_frac": 0.5}]})
    assert sc.events[0].trigger == Trigger(at_stop=1, at_dwell_frac=0.5)
    assert sc.events[0].trigger.dwell_threshold_s(3.9) == pytest.approx(1.95)


@pytest.mark.parametrize(
    "event, message",
    [
        ({"at_stop": 1, "at_dwell_frac": 1.0}, "s.toml: event[0].at_dwell_frac = 1.0: must be a number within [0, 1)"),
        ({"at_stop": 1, "at_dwell_frac": -0.1},
         "s.toml: event[0].at_dwell_frac = -0.1: must be a number within [0, 1)"),
        ({"at_phase": "dwell", "at_dwell_frac": 0.5},
         "s.toml: event[0].at_dwell_frac = 0.5: only allowed with at_stop"),
        ({"at_stop": 1, "after_dwell_s": 2.0, "at_dwell_frac": 0.5},
         "s.toml: event[0].at_dwell_frac = 0.5: give either after_dwell_s or at_dwell_frac, not both"),
    ],
)
def test_bad_at_dwell_frac_is_one_line(event: dict[str, Any], message: str) -> None:
    with pytest.raises(ScenarioError) as err:
        parse_scenario({"event": [{"kind": "door_open", **event}]}, file="s.toml")
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def _world(name: str) -> SimWorld:
    return SimWorld(SimClock(), scenario=load_scenario(SCENARIOS / f"{name}.toml"))


@pytest.mark.parametrize("name, stop, planned_s", [
    # the HRI Lab's stops 1 and 2 dwell 3.9 s and 20.8 s (issue 13): the old triggers
    # (30 s, 10 s, 60 s into those dwells) never fired there
    ("door_open_mid_dwell", 1, 3.9), ("driver_silent", 1, 3.9), ("battery_low", 2, 20.8),
])
def test_shipped_dwell_triggers_fire_within_short_dwells(name: str, stop: int, planned_s: float) -> None:
    world = _world(name)
    world.notify(stop_index=stop, dwell_elapsed_s=0.0, dwell_planned_s=planned_s, phase="navigate")
    assert world.pending() and not world.fired
    assert world.dwell_triggers_s(stop, planned_s) == [pytest.approx(0.5 * planned_s)]
    world.notify(stop_index=stop, dwell_elapsed_s=0.49 * planned_s, dwell_planned_s=planned_s, phase="dwell")
    assert world.pending()
    world.notify(stop_index=stop, dwell_elapsed_s=0.5 * planned_s, dwell_planned_s=planned_s, phase="dwell")
    assert not world.pending() and world.unfired() == []
    assert world.fired


def test_the_world_says_why_an_event_never_fired() -> None:
    clock = SimClock()
    sc = parse_scenario({"event": [
        {"kind": "door_open", "at_stop": 1, "after_dwell_s": 30.0},
        {"kind": "motion", "at_phase": "countdown", "after_s": 20.0},
        {"kind": "estop_press", "at_stop": 9},
        {"kind": "block", "at_s": 0.0, "stop": 7, "radius_m": 0.3},
    ]})
    world = SimWorld(clock, scenario=sc)
    world.set_stops([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    world.notify(stop_index=1, dwell_elapsed_s=0.0, dwell_planned_s=3.9, phase="countdown")
    clock.advance(3.0)
    world.notify(stop_index=1, dwell_elapsed_s=3.0, dwell_planned_s=3.9, phase="dwell")
    why = {ev.index: text for ev, text in world.unfired()}
    assert why == {
        0: "stop 1 has 3.9 s of dwell planned, the trigger needs 30.0 s (at_dwell_frac fires on any plan)",
        1: "phase 'countdown' was entered 1 time(s), never for 20 s (at most 3.0 s)",
        2: "the plan has 3 stops (0..2), no stop 9",
        3: "names stop 7, the plan has 3 stops",
    }


# -- whole runs -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plan_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("plan_once")
    assert main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run)]) == 0
    return run / "plan"


def _run(tmp_path: Path, plan_cache: Path, *extra: str) -> tuple[int, dict[str, Any] | None, Journal]:
    run = tmp_path / "run"
    run.mkdir()
    shutil.copytree(plan_cache, run / "plan")
    code = main(["run", str(MISSION), "--dry-run", "--headless", "-o", str(run), *extra])
    report_path = run / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else None
    journal = [json.loads(line) for line in (run / "journal.jsonl").read_text().splitlines() if line.strip()]
    return code, report, journal


def _first(journal: Journal, pred: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
    return next(e for e in journal if pred(e))


def _sim(journal: Journal, kind: str) -> dict[str, Any]:
    return _first(journal, lambda e: e["event"] == "sim_event" and e["kind"] == kind)


def _lamp_off_at(journal: Journal, t_s: float) -> bool:
    """The lamp went off (or was never on) at the first tick at or after ``t_s``."""
    after = [e for e in journal if e["event"] in ("lamp_on", "lamp_off") and e["t_s"] >= t_s - 1e-9]
    return bool(after) and after[0]["event"] == "lamp_off" and after[0]["t_s"] <= t_s + 0.11


def _door(journal: Journal, report: dict[str, Any]) -> None:
    opened = _sim(journal, "door_open")
    stop = _first(journal, lambda e: e["event"] == "interrupted" and e["t_s"] >= opened["t_s"])
    assert stop["cause"] == "door open" and stop["stop"] == 1
    assert _lamp_off_at(journal, opened["t_s"])
    # half of stop 1's own dwell was delivered when the door opened
    credits = [e for e in journal if e["event"] == "credit" and e["stop"] == 1 and e["t_s"] <= opened["t_s"] + 1e-6]
    assert credits[-1]["delivered_s"] == pytest.approx(0.5 * report["stops"][1]["planned_s"], abs=1e-5)
    assert report["stops"][1]["delivered_s"] == pytest.approx(report["stops"][1]["planned_s"])


def _silent(journal: Journal, report: dict[str, Any]) -> None:
    gone = _sim(journal, "driver_silent")
    hold = _first(journal, lambda e: e["event"] == "interrupted" and e["t_s"] >= gone["t_s"])
    assert "driver safety fault" in hold["cause"] and hold["t_s"] - gone["t_s"] < 1.0
    assert _lamp_off_at(journal, hold["t_s"])
    assert _sim(journal, "driver_restored")["t_s"] >= gone["t_s"] + 5.0 - 1e-6


def _battery(journal: Journal, report: dict[str, Any]) -> None:
    low = _sim(journal, "battery_set")
    assert "8.0%" in low["detail"]
    assert _lamp_off_at(journal, low["t_s"])
    dock = _first(journal, lambda e: e["event"] == "phase" and e["phase"] == "dock")
    assert dock["t_s"] >= low["t_s"] - 1e-9
    assert "battery low" in report["outcome"]
    assert report["delivered_dwell_s"] < report["planned_dwell_s"]


def _motion(journal: Journal, report: dict[str, Any]) -> None:
    seen = _sim(journal, "motion")
    countdown = [e for e in journal if e["event"] == "phase" and e["phase"] == "countdown" and e["t_s"] <= seen["t_s"]]
    assert countdown and seen["t_s"] == pytest.approx(countdown[-1]["t_s"] + 1.0)
    first_on = _first(journal, lambda e: e["event"] == "lamp_on")
    clear = _sim(journal, "motion_clear")
    assert first_on["t_s"] >= clear["t_s"] + 5.0 + 3.0 - 1e-6  # clear time, then a whole countdown


def _estop(journal: Journal, report: dict[str, Any]) -> None:
    pressed = _sim(journal, "estop_press")
    hold = _first(journal, lambda e: e["event"] == "interrupted" and e["t_s"] >= pressed["t_s"])
    assert "e-stop pressed" in hold["cause"]
    assert _lamp_off_at(journal, pressed["t_s"])


def _jump(journal: Journal, report: dict[str, Any]) -> None:
    _sim(journal, "localisation_jump")
    assert report["outside_disc_stops"]


def _blocked(journal: Journal, report: dict[str, Any]) -> None:
    _sim(journal, "block")
    assert 39 in report["skipped_stops"]
    planned = [s["planned_s"] for s in report["stops"] if not s.get("compensation")]
    assert max(range(len(planned)), key=planned.__getitem__) == 39  # the fixture blocks the longest stop
    assert any(e["event"] == "compensation_planned" for e in journal)
    assert report["not_dosed"]["area_m2"] == pytest.approx(report["audit"]["under_dosed_area_m2"])


def _nothing(journal: Journal, report: dict[str, Any]) -> None:
    assert not [e for e in journal if e["event"] == "sim_event"]
    assert report["interruptions"] == [] or all("watchdog" in i["cause"] for i in report["interruptions"])


#: every shipped scenario: its exit code on the test room and the consequence it must show
SHIPPED: dict[str, tuple[int, Callable[[Journal, dict[str, Any]], None]]] = {
    "door_open_mid_dwell": (ExitCode.OK, _door),
    "driver_silent": (ExitCode.OK, _silent),
    "battery_low": (ExitCode.PARTIAL, _battery),
    "motion_in_countdown": (ExitCode.OK, _motion),
    "estop": (ExitCode.OK, _estop),
    "localisation_jump": (ExitCode.OK, _jump),
    "unreachable_stop": (ExitCode.PARTIAL, _blocked),
    "nominal": (ExitCode.OK, _nothing),
}


def test_every_shipped_scenario_has_a_run_test() -> None:
    assert sorted(p.stem for p in SCENARIOS.glob("*.toml")) == sorted(SHIPPED)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_scenario_fires_on_the_test_room(name: str, tmp_path: Path, plan_cache: Path) -> None:
    code, report, journal = _run(tmp_path, plan_cache, "--strict", "--scenario", str(SCENARIOS / f"{name}.toml"))
    expected, check = SHIPPED[name]
    assert report is not None
    assert report["scenario"]["unfired"] == [] and report["warnings"] == []
    assert code == expected, report["outcome"]
    check(journal, report)


def test_an_event_that_never_fires_is_reported_and_strict_refuses(tmp_path: Path, plan_cache: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    # 30 s into the dwell of a stop that dwells less (the old shipped trigger, at stop 1)
    plan = json.loads((plan_cache / "plan.json").read_text())
    dwell = [plan["waypoints"][i]["dwell_s"] for i in plan["route"]["order"]]
    pos = next(k for k in range(1, len(dwell)) if dwell[k] < 30.0)
    scen = tmp_path / "late.toml"
    scen.write_text(f'[[event]]\nat_stop = {pos}\nafter_dwell_s = 30.0\nkind = "door_open"\nduration_s = 20.0\n')
    (tmp_path / "a").mkdir()
    code, report, journal = _run(tmp_path / "a", plan_cache, "--scenario", str(scen))
    assert code == ExitCode.OK and report is not None
    assert [u["event"] for u in report["scenario"]["unfired"]] == ["event[0] door_open"]
    assert "the trigger needs 30.0 s" in report["scenario"]["unfired"][0]["why"]
    assert report["warnings"] and "never took effect" in report["warnings"][0]
    assert "warning: scenario door_open" in capsys.readouterr().out
    assert not [e for e in journal if e["event"] == "sim_event"]
    (tmp_path / "b").mkdir()
    code, report, _ = _run(tmp_path / "b", plan_cache, "--strict", "--scenario", str(scen))
    assert code == ExitCode.SCENARIO and code == 13
    err = capsys.readouterr().err
    assert "--strict: 1 scenario event(s) never took effect" in err and len(err.strip().splitlines()) == 1


def test_strict_needs_a_scenario(tmp_path: Path) -> None:
    assert main(["run", str(MISSION), "--dry-run", "--headless", "--strict", "-o", str(tmp_path)]) == ExitCode.USAGE
