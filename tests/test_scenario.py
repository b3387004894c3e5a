"""Scenario files: the shipped fixtures parse; every bad key or value is one line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from drivers.errors import DriverConfigError
from drivers.sim.scenario import KIND_FIELDS, Event, ScenarioError, Trigger, load_scenario, parse_scenario
from tests.conftest import FIXTURES

SCENARIOS = FIXTURES / "scenarios"
SHIPPED = [
    "nominal",
    "door_open_mid_dwell",
    "motion_in_countdown",
    "estop",
    "driver_silent",
    "unreachable_stop",
    "battery_low",
    "localisation_jump",
]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_load(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    assert scenario.name
    assert scenario.description
    assert scenario.file == str(SCENARIOS / f"{name}.toml")
    assert (len(scenario.events) == 0) == (name == "nominal")
    for event in scenario.events:
        assert event.describe()


def test_every_shipped_scenario_is_documented() -> None:
    readme = (SCENARIOS / "README.md").read_text()
    on_disk = sorted(p.stem for p in SCENARIOS.glob("*.toml"))
    assert on_disk == sorted(SHIPPED)
    for name in on_disk:
        assert f"`{name}.toml`" in readme


def test_shipped_fixture_contents() -> None:
    jump = load_scenario(SCENARIOS / "localisation_jump.toml").events[0]
    assert (jump.kind, jump.trigger, jump.dx_m, jump.dy_m, jump.duration_s) == (
        "localisation_jump", Trigger(at_phase="dwell", after_s=60.0), 0.2, 0.2, None)
    door = load_scenario(SCENARIOS / "door_open_mid_dwell.toml").events[0]
    assert (door.kind, door.trigger, door.duration_s) == ("door_open", Trigger(at_stop=1, at_dwell_frac=0.5), 20.0)
    block = load_scenario(SCENARIOS / "unreachable_stop.toml").events[0]
    assert (block.kind, block.stop, block.radius_m, block.name, block.trigger.at_s) == ("block", 39, 0.3, "cart", 0.0)
    silent = load_scenario(SCENARIOS / "driver_silent.toml").events[0]
    assert (silent.kind, silent.role, silent.duration_s) == ("driver_silent", "safety", 5.0)
    motion = load_scenario(SCENARIOS / "motion_in_countdown.toml").events[0]
    assert motion.trigger == Trigger(at_phase="countdown", after_s=1.0)
    battery = load_scenario(SCENARIOS / "battery_low.toml").events[0]
    assert (battery.kind, battery.fraction, battery.trigger) == (
        "battery_set", 0.08, Trigger(at_stop=2, at_dwell_frac=0.5)
    )


def test_every_kind_parses() -> None:
    events: list[dict[str, Any]] = [
        {"kind": "door_open", "at_s": 1.0, "duration_s": 2.0},
        {"kind": "door_close", "at_s": 1},
        {"kind": "motion", "at_phase": "countdown"},
        {"kind": "motion_clear", "at_phase": "countdown", "after_s": 4.0},
        {"kind": "estop_press", "at_stop": 0, "after_s": 1.5},
        {"kind": "estop_release", "at_stop": 3},
        {"kind": "block", "at_s": 0.0, "x_m": 1.0, "y_m": -2, "radius_m": 0.25, "name": "cart", "duration_s": 9.0},
        {"kind": "block", "at_s": 0.0, "stop": 2, "radius_m": 0.3},
        {"kind": "unblock", "at_s": 5.0, "name": "cart"},
        {"kind": "unblock", "at_s": 6.0},
        {"kind": "driver_silent", "at_s": 1.0, "role": "lamp", "duration_s": 0.5},
        {"kind": "driver_unplug", "at_stop": 1, "after_dwell_s": 0.0, "role": "drive"},
        {"kind": "battery_set", "at_s": 3.0, "fraction": 0},
        {
            "kind": "localisation_jump", "at_phase": "dwell", "after_s": 60.0, "dx_m": 0.2, "dy_m": -0.1,
            "duration_s": 30.0
        },
        {"kind": "localisation_jump", "at_s": 2.0, "dyaw_rad": 0.5},
    ]
    scenario = parse_scenario({"name": "all", "event": events}, file="x.toml")
    assert [e.kind for e in scenario.events] == [e["kind"] for e in events]
    assert {e.kind for e in scenario.events} == set(KIND_FIELDS)
    block = scenario.events[6]
    assert (block.x_m, block.y_m, block.radius_m, block.name) == (1.0, -2.0, 0.25, "cart")
    assert scenario.events[7].name == "block7"  # default name from the event index
    assert scenario.events[12].fraction == 0.0
    jump = scenario.events[13]
    assert (jump.dx_m, jump.dy_m, jump.dyaw_rad, jump.duration_s) == (0.2, -0.1, None, 30.0)
    assert "by (0.2, -0.1) m" in jump.describe()
    assert scenario.events[14].dyaw_rad == 0.5 and scenario.events[14].dx_m is None
    assert scenario.events[1].trigger.at_s == 1.0 and isinstance(scenario.events[1].trigger.at_s, float)
    assert all(isinstance(e, Event) and e.index == i for i, e in enumerate(scenario.events))


def test_default_name_is_the_file_stem(tmp_path: Path) -> None:
    path = tmp_path / "quiet_night.toml"
    path.write_text("")
    assert load_scenario(path).name == "quiet_night"


def _err(data: dict[str, Any]) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, file="s.toml")
    message = str(info.value)
    assert "\n" not in message
    assert isinstance(info.value, DriverConfigError)
    return message


def _ev(**fields: Any) -> dict[str, Any]:
    return {"event": [fields]}


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        ({"events": []}, "s.toml: events = []: unknown key"),
        ({"name": 3}, "s.toml: name = 3: must be a non-empty string"),
        ({"description": ["x"]}, "s.toml: description = ['x']: must be a string"),
        ({"event": {"kind": "door_open"}}, "s.toml: event = {'kind': 'door_open'}: must be an array of tables"),
        ({"event": [5]}, "s.toml: event[0] = 5: must be a table"),
        (_ev(at_s=1.0), "s.toml: event[0].kind: missing"),
        (_ev(kind="flood", at_s=1.0), "s.toml: event[0].kind = 'flood': unknown kind"),
        (
            _ev(kind="door_open", at_s=1.0, role="lamp"),
            "s.toml: event[0].role = 'lamp': unknown field for kind 'door_open'"
        ),
        (_ev(kind="door_open"), "s.toml: event[0].at_s: missing trigger (one of at_s, at_stop, at_phase)"),
        (
            _ev(kind="door_open", at_s=1.0, at_stop=2),
            "s.toml: event[0].at_stop = 2: only one trigger allowed, at_s is given too"
        ),
        (_ev(kind="door_open", at_s=-1.0), "s.toml: event[0].at_s = -1.0: must be a number >= 0"),
        (_ev(kind="door_open", at_s="soon"), "s.toml: event[0].at_s = 'soon': must be a number >= 0"),
        (_ev(kind="door_open", at_s=float("nan")), "s.toml: event[0].at_s = nan: must be a finite number"),
        (_ev(kind="door_open", at_s=True), "s.toml: event[0].at_s = True: must be a number >= 0"),
        (_ev(kind="door_open", at_stop=-1), "s.toml: event[0].at_stop = -1: must be an integer >= 0"),
        (_ev(kind="door_open", at_stop=1.5), "s.toml: event[0].at_stop = 1.5: must be an integer >= 0"),
        (_ev(kind="door_open", at_phase=""), "s.toml: event[0].at_phase = '': must be a non-empty string"),
        (
            _ev(kind="door_open", at_s=1.0, after_dwell_s=3.0),
            "s.toml: event[0].after_dwell_s = 3.0: only allowed with at_stop"
        ),
        (
            _ev(kind="door_open", at_phase="x", after_dwell_s=3.0),
            "s.toml: event[0].after_dwell_s = 3.0: only allowed with at_stop"
        ),
        (
            _ev(kind="door_open", at_s=1.0, after_s=3.0),
            "s.toml: event[0].after_s = 3.0: only allowed with at_stop or at_phase"
        ),
        (
            _ev(kind="door_open", at_stop=1, after_s=3.0, after_dwell_s=1.0),
            "s.toml: event[0].after_s = 3.0: give either after_dwell_s or after_s, not both",
        ),
        (_ev(kind="door_open", at_stop=1, after_s=-3.0), "s.toml: event[0].after_s = -3.0: must be a number >= 0"),
        (_ev(kind="door_open", at_s=1.0, duration_s=0), "s.toml: event[0].duration_s = 0.0: must be a number > 0"),
        (
            _ev(kind="driver_silent", at_s=1.0),
            "s.toml: event[0].role: missing (one of drive, lamp, safety, battery, beacon)"
        ),
        (_ev(kind="driver_unplug", at_s=1.0, role="wheels"), "s.toml: event[0].role = 'wheels': unknown role"),
        (_ev(kind="driver_unplug", at_s=1.0, role=7), "s.toml: event[0].role = 7: must be a non-empty string"),
        (
            _ev(kind="block", at_s=1.0, y_m=1.0, radius_m=0.2),
            "s.toml: event[0].x_m: missing (a block needs x_m and y_m, or stop)"
        ),
        (
            _ev(kind="block", at_s=1.0, x_m=1.0, radius_m=0.2),
            "s.toml: event[0].y_m: missing (a block needs x_m and y_m, or stop)"
        ),
        (_ev(kind="block", at_s=1.0, x_m=1.0, y_m=1.0), "s.toml: event[0].radius_m: missing"),
        (_ev(kind="block", at_s=1.0, x_m=1.0, y_m=1.0, radius_m=-0.2),
         "s.toml: event[0].radius_m = -0.2: must be a number > 0"),
        (
            _ev(kind="block", at_s=1.0, x_m=1.0, y_m=1.0, stop=2, radius_m=0.2),
            "s.toml: event[0].stop = 2: give either x_m and y_m or stop, not both",
        ),
        (_ev(kind="block", at_s=1.0, stop=-2, radius_m=0.2), "s.toml: event[0].stop = -2: must be an integer >= 0"),
        (
            _ev(kind="block", at_s=1.0, stop=1, radius_m=0.2, name=""),
            "s.toml: event[0].name = '': must be a non-empty string"
        ),
        (
            _ev(kind="block", at_s=1.0, x_m=float("inf"), y_m=0.0, radius_m=0.2),
            "s.toml: event[0].x_m = inf: must be a finite number"
        ),
        (_ev(kind="battery_set", at_s=1.0), "s.toml: event[0].fraction: missing"),
        (_ev(kind="battery_set", at_s=1.0, fraction=1.5),
         "s.toml: event[0].fraction = 1.5: must be a number within [0, 1]"),
        (_ev(kind="battery_set", at_s=1.0, fraction=-0.1),
         "s.toml: event[0].fraction = -0.1: must be a number within [0, 1]"),
        (
            _ev(kind="localisation_jump", at_s=1.0),
            "s.toml: event[0].dx_m: missing (a jump needs dx_m, dy_m or dyaw_rad)"
        ),
        (_ev(kind="localisation_jump", at_s=1.0, dx_m="far"), "s.toml: event[0].dx_m = 'far': must be a finite number"),
        (_ev(kind="localisation_jump", at_s=1.0, dyaw_rad=4.0),
         "s.toml: event[0].dyaw_rad = 4.0: must be a number within [-3.14159, 3.14159]"),
        (_ev(kind="localisation_jump", at_s=1.0, dx_m=0.1, radius_m=0.2),
         "s.toml: event[0].radius_m = 0.2: unknown field for kind 'localisation_jump'"),
        (_ev(kind="block", at_s=1.0, x_m=1.0, y_m=1.0, radius_m=0.2, dx_m=0.1),
         "s.toml: event[0].dx_m = 0.1: unknown field for kind 'block'"),
    ],
)
def test_bad_scenarios_are_one_line_errors(data: dict[str, Any], expected: str) -> None:
    message = _err(data)
    assert message.startswith(expected), message


def test_error_names_the_failing_event_index() -> None:
    data = {"event": [{"kind": "door_open", "at_s": 1.0}, {"kind": "door_open", "at_s": -2.0}]}
    assert _err(data).startswith("s.toml: event[1].at_s = -2.0: must be a number >= 0")


@pytest.mark.parametrize(
    ("third", "expected"),
    [
        ({"kind": "block", "at_s": 1.0, "x_m": True, "y_m": 1.0, "radius_m": 0.2},
         "s.toml: event[2].x_m = True: must be a finite number"),
        ({"kind": "block", "at_s": 1.0, "x_m": 1.0, "y_m": 1.0, "radius": 0.2},
         "s.toml: event[2].radius = 0.2: unknown field for kind 'block' (did you mean radius_m?)"),
        ({"kind": "driver_silent", "at_stop": True, "role": "lamp"},
         "s.toml: event[2].at_stop = True: must be an integer >= 0"),
    ],
)
def test_a_bad_field_names_its_event_and_key(third: dict[str, Any], expected: str) -> None:
    ok = {"kind": "door_open", "at_s": 1.0}
    assert _err({"event": [ok, ok, third]}) == expected


def test_invalid_toml_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('[[event]]\nkind = "door_open\nat_s = 1\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: invalid TOML:")
    assert "\n" not in message


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: cannot read:")


def test_toml_file_errors_name_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text('[[event]]\nkind = "motion"\nat_s = 10.0\nduraton_s = 5.0\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == (
        f"{path}: event[0].duraton_s = 5.0: unknown field for kind 'motion' (did you mean duration_s?)"
    )
