"""Mission TOML validation: every bad key or value is one line naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission.config import load_config
from mission.errors import ConfigError

from .conftest import MAPS

BASE = f"""
[mission]
name = "t"

[room]
polygon = "{MAPS / 'hri_lab_polygon.geojson'}"

[start]
pose = [0.0, -3.0, 0.0]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return path


def test_minimal_config_fills_defaults(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE))
    assert cfg.name == "t"
    assert cfg["planner"]["method"] == "pessimistic"
    assert cfg["lamp"]["power_w"] == 55.0
    assert cfg["safety"]["countdown_s"] == 10.0
    assert cfg["start"]["pose"] == [0.0, -3.0, 0.0]
    assert cfg.run_dir == (tmp_path / "runs" / "t").resolve()


def test_int_accepted_for_float(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE + "\n[lamp]\npower_w = 60\n"))
    assert cfg["lamp"]["power_w"] == 60.0 and isinstance(cfg["lamp"]["power_w"], float)


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("[lamp]\npower_w = -5\n", "lamp.power_w = -5.0"),
        ("[lamp]\npowr_w = 5\n", "lamp.powr_w = 5: unknown key"),
        ("[lamps]\npower_w = 5\n", "[lamps]: unknown section"),
        ("[planner]\nmethod = \"magic\"\n", "planner.method = 'magic'"),
        ("[safety]\ncountdown_s = \"ten\"\n", "safety.countdown_s = 'ten'"),
        ("[safety]\nunattended = 1\n", "safety.unattended = 1"),
        ("[schedule]\nnot_before = \"25:00\"\n", "schedule.not_before = '25:00'"),
        ("[dock]\npose = [1, 2]\n", "dock.pose = [1, 2]"),
        ("[safety]\nbattery_low_fraction = 0.5\n", "safety.battery_low_fraction = 0.5"),
        ("[robot]\nradius_m = nan\n", "robot.radius_m = nan"),
        ("[planner]\nplan = \"missing.json\"\n", "planner.plan = 'missing.json': file not found"),
    ],
)
def test_bad_values_are_one_line(tmp_path: Path, extra: str, needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE + "\n" + extra))
    text = str(exc.value)
    assert "\n" not in text
    assert "mission.toml" in text
    assert needle in text


def test_room_needs_exactly_one_source(tmp_path: Path) -> None:
    text = BASE.replace("[room]\n", f"[room]\nmap = \"{MAPS / 'hri_lab.yaml'}\"\n")
    with pytest.raises(ConfigError, match="exactly one of room.map and room.polygon"):
        load_config(write(tmp_path, text))


def test_missing_start_pose(tmp_path: Path) -> None:
    text = BASE.replace("[start]\npose = [0.0, -3.0, 0.0]\n", "")
    with pytest.raises(ConfigError, match=r"\[start\]: missing required section"):
        load_config(write(tmp_path, text))


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[mission\nname = 1"))


def test_relative_paths_resolve_against_the_toml(tmp_path: Path) -> None:
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "room.geojson").write_text((MAPS / "hri_lab_polygon.geojson").read_text())
    text = BASE.replace(str(MAPS / "hri_lab_polygon.geojson"), "maps/room.geojson")
    cfg = load_config(write(tmp_path, text))
    assert cfg["room"]["polygon"] == str((tmp_path / "maps" / "room.geojson").resolve())


def test_drivers_tables_are_kept_for_the_registry(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE + "\n[drivers.lamp]\nkind = \"sim\"\n"))
    assert cfg.drivers == {"lamp": {"kind": "sim"}}
    with pytest.raises(ConfigError, match="drivers.lamp"):
        load_config(write(tmp_path, BASE + "\n[drivers]\nlamp = 3\n"))


# ---------------------------------------------------------------- as driven (issue 12)
def test_position_error_defaults_to_arrival_tolerance_plus_localisation_error(tmp_path: Path) -> None:
    from mission.plan import plan_request

    cfg = load_config(write(tmp_path, BASE))
    assert cfg["robot"]["localisation_error_m"] == 0.05
    assert cfg["planner"]["position_error_m"] == 0.15
    assert plan_request(cfg).settings.position_error_m == 0.15
    cfg = load_config(write(tmp_path, BASE + "\n[robot]\narrival_tolerance_m = 0.2\nlocalisation_error_m = 0.02\n"))
    assert cfg["planner"]["position_error_m"] == 0.22
    cfg = load_config(write(tmp_path, BASE + "\n[planner]\nposition_error_m = 0\n"))
    assert cfg["planner"]["position_error_m"] == 0.0
    assert plan_request(cfg).settings.position_error_m == 0.0


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        ("[planner]\nposition_error_m = -0.1\n", "planner.position_error_m = -0.1: must be a non-negative number"),
        ("[planner]\nposition_error_m = \"big\"\n", "planner.position_error_m = 'big': must be a non-negative number"),
        ("[planner]\nposition_error_m = 0.4\n", "planner.position_error_m = 0.4: must be below robot.radius_m (0.4 m)"),
        ("[robot]\nlocalisation_error_m = -1\n", "robot.localisation_error_m = -1.0: must be a non-negative number"),
        (
            "[robot]\nradius_m = 0.12\n",
            "planner.position_error_m = 0.15: must be below robot.radius_m (0.12 m) (the default:"
            " robot.arrival_tolerance_m + robot.localisation_error_m)",
        ),
    ],
)
def test_bad_position_errors_are_one_line(tmp_path: Path, extra: str, needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE + "\n" + extra))
    text = str(exc.value)
    assert "\n" not in text and "mission.toml" in text
    assert needle in text, text


def test_a_planner_setting_refused_by_the_planner_names_the_config_key(tmp_path: Path) -> None:
    from mission.plan import plan_request

    cfg = load_config(write(tmp_path, BASE))
    cfg["planner"]["position_error_m"] = 0.5  # as if the config check let it through
    with pytest.raises(ConfigError) as exc:
        plan_request(cfg)
    text = str(exc.value)
    assert text.startswith(f"{tmp_path / 'mission.toml'}: planner.position_error_m = 0.5: must be a number >= 0"), text
