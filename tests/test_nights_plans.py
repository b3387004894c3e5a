"""Unattended nights, saved plans (issue 13, item 7): a plan's hash covers the inputs
it was made from, not its contents, so ``plan.json`` is validated in full when read back
(finite, non-negative dwells; stops inside the reachable region and the room; a route
that visits each stop once; the room the mission's). A bad saved plan is one line naming
the file, the field and the value, exit 3, before anything is journalled; a damaged
cached plan is re-planned.
"""

from __future__ import annotations

import copy
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from mission.cli import main
from mission.exitcodes import ExitCode
from planning.errors import InputError
from planning.planfile import read_plan

from .test_nights_startup import tiny_mission


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The tiny mission and its plan document (made by a run of it)."""
    folder = tmp_path_factory.mktemp("plans")
    mission = tiny_mission(folder)
    assert main(["run", str(mission), "--dry-run", "--headless", "-o", str(folder / "run")]) == ExitCode.OK
    doc = json.loads((folder / "run" / "plan" / "plan.json").read_text())
    return mission, doc


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        *head, last = path.split(".")
        node: Any = doc
        for key in head:
            node = node[int(key)] if key.isdigit() else node[key]
        node[int(last) if last.isdigit() else last] = value
    return edit


def _outside_reachable(doc: dict[str, Any]) -> None:
    # inside the room, but 5 cm from a wall: the robot (radius 0.4 m) cannot stand there
    doc["waypoints"][2].update(x=0.05, y=1.0)


def _room_moved(doc: dict[str, Any]) -> None:
    ring = doc["room"]["coordinates"][0]
    ring[2] = [3.0, 2.5]  # the room grown by 0.75 m^2, hash kept


#: (what is wrong, the edit, the field the error must name, text of the value or reason)
BAD = [
    ("negative dwell", _set("waypoints.1.dwell_s", -50.0), "waypoints[1].dwell_s = -50.0", "non-negative"),
    ("NaN dwell", _set("waypoints.0.dwell_s", float("nan")), "waypoints[0].dwell_s = nan", "finite"),
    ("infinite x", _set("waypoints.3.x", float("inf")), "waypoints[3].x = inf", "finite"),
    ("dwell as text", _set("waypoints.1.dwell_s", "50"), "waypoints[1].dwell_s = '50'", "number"),
    ("stop outside the room", _set("waypoints.1.x", 50.0), "waypoints[1] = [50.0", "outside the plan's reachable"),
    ("stop off the reachable region", _outside_reachable, "waypoints[2] = [0.05, 1.0]", "outside the plan's reachable"),
    ("order out of range", _set("route.order.0", 999), "route.order", "each of the"),
    ("a leg missing", lambda d: d["route"]["legs"].pop(), "route.legs", "one leg per stop"),
    ("room not a polygon", _set("room", {"type": "Point", "coordinates": [1, 1]}), "room = 'Point'", "Polygon"),
    ("summary figure as text", _set("summary.travel_s", "fast"), "summary.travel_s = 'fast'", "number"),
]


@pytest.mark.parametrize("what,edit,field,reason", BAD, ids=[b[0] for b in BAD])
def test_read_plan_names_file_field_and_value(
    tmp_path: Path, planned: tuple[Path, dict[str, Any]], what: str, edit: Callable[[dict[str, Any]], None],
    field: str, reason: str,
) -> None:
    doc = copy.deepcopy(planned[1])
    edit(doc)
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as info:
        read_plan(path)
    text = str(info.value)
    assert text.startswith(f"{path}: {field}") and reason in text and "\n" not in text


def test_the_plan_as_written_reads_back(tmp_path: Path, planned: tuple[Path, dict[str, Any]]) -> None:
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(planned[1]))
    saved = read_plan(path)
    assert len(saved.stops_xy) == len(planned[1]["waypoints"]) and (saved.dwell_s >= 0).all()


def _mission_with_plan(tmp_path: Path, doc: dict[str, Any]) -> tuple[Path, Path]:
    plan = tmp_path / "saved" / "plan.json"
    plan.parent.mkdir(parents=True)
    plan.write_text(json.dumps(doc))
    mission = tiny_mission(tmp_path / "m", replace={"eps_m = 0.5": f"plan = {json.dumps(str(plan))}\neps_m = 0.5"})
    return mission, plan


@pytest.mark.parametrize("what,edit,field,reason", [BAD[0], BAD[4], BAD[6]], ids=[BAD[0][0], BAD[4][0], BAD[6][0]])
def test_uvc_run_refuses_a_bad_saved_plan_before_journalling(
    tmp_path: Path, planned: tuple[Path, dict[str, Any]], capsys: pytest.CaptureFixture[str],
    what: str, edit: Callable[[dict[str, Any]], None], field: str, reason: str,
) -> None:
    doc = copy.deepcopy(planned[1])
    edit(doc)
    mission, plan = _mission_with_plan(tmp_path, doc)
    run = tmp_path / "run"
    assert main(["run", str(mission), "--dry-run", "--headless", "-o", str(run)]) == ExitCode.INPUT
    err = capsys.readouterr().err.strip()
    assert err == err.splitlines()[0] and err.startswith(f"uvc: error: {plan}: {field}") and reason in err
    assert not (run / "journal.jsonl").exists() and not (run / "report.json").exists()


def test_uvc_run_refuses_a_saved_plan_made_on_another_room(
    tmp_path: Path, planned: tuple[Path, dict[str, Any]], capsys: pytest.CaptureFixture[str]
) -> None:
    doc = copy.deepcopy(planned[1])
    _room_moved(doc)  # the hash still says "the mission's inputs"
    mission, plan = _mission_with_plan(tmp_path, doc)
    assert main(["run", str(mission), "--dry-run", "--headless", "-o", str(tmp_path / "run")]) == ExitCode.INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uvc: error: {plan}: room = ") and "not the mission's room" in err
    assert "0.75 m^2" in err
    # the unedited plan runs
    good, _ = _mission_with_plan(tmp_path / "good", copy.deepcopy(planned[1]))
    assert main(["run", str(good), "--dry-run", "--headless", "-o", str(tmp_path / "run2")]) == ExitCode.OK
    assert json.loads((tmp_path / "run2" / "report.json").read_text())["plan_source"] == "saved"


def test_a_damaged_cached_plan_is_replanned(tmp_path: Path, planned: tuple[Path, dict[str, Any]]) -> None:
    mission = planned[0]
    run = tmp_path / "run"
    (run / "plan").mkdir(parents=True)
    doc = copy.deepcopy(planned[1])
    doc["waypoints"][1]["dwell_s"] = -50.0  # the hash still matches the mission
    (run / "plan" / "plan.json").write_text(json.dumps(doc))
    assert main(["run", str(mission), "--dry-run", "--headless", "-o", str(run)]) == ExitCode.OK
    rep = json.loads((run / "report.json").read_text())
    assert rep["plan_source"] == "planned"
    assert all(s["planned_s"] >= 0 for s in rep["stops"])
    assert "ignoring an unreadable cached plan" in (run / "run.log").read_text()
    read_plan(run / "plan" / "plan.json")  # the cache is whole again
    shutil.rmtree(run)
