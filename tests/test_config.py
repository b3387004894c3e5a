"""Mission TOML validation: every bad key or value is one line naming it."""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.sim.settings import SimSettings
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
    assert cfg.planner.method == "pessimistic"
    assert cfg.lamp.power_w == 55.0
    assert cfg.safety.countdown_s == 10.0
    assert cfg.start.pose == [0.0, -3.0, 0.0]
    assert cfg.run_dir == (tmp_path / "runs" / "t").resolve()


def test_int_accepted_for_float(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE + "\n[lamp]\npower_w = 60\n"))
    assert cfg.lamp.power_w == 60.0 and isinstance(cfg.lamp.power_w, float)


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
        ("[planner]\naudit_edge_levels = 9\n", "planner.audit_edge_levels = 9: must be a whole number from 0 to 6"),
        ("[planner]\naudit_edge_levels = -1\n", "planner.audit_edge_levels = -1"),
        ("[planner]\naudit_edge_levels = 1.5\n", "planner.audit_edge_levels = 1.5"),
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
    assert cfg.room.polygon == str((tmp_path / "maps" / "room.geojson").resolve())


def test_drivers_tables_are_kept_for_the_registry(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE + "\n[drivers.lamp]\nkind = \"sim\"\n"))
    assert cfg.drivers == {"lamp": {"kind": "sim"}}
    with pytest.raises(ConfigError, match="drivers.lamp"):
        load_config(write(tmp_path, BASE + "\n[drivers]\nlamp = 3\n"))


# ---------------------------------------------------------------- as driven (issue 12)
def test_position_error_defaults_to_arrival_tolerance_plus_localisation_error(tmp_path: Path) -> None:
    from mission.plan import plan_request

    cfg = load_config(write(tmp_path, BASE))
    assert cfg.robot.localisation_error_m == 0.05
    assert cfg.planner.position_error_m == 0.15
    assert plan_request(cfg).settings.position_error_m == 0.15
    cfg = load_config(write(tmp_path, BASE + "\n[robot]\narrival_tolerance_m = 0.2\nlocalisation_error_m = 0.02\n"))
    assert cfg.planner.position_error_m == 0.22
    cfg = load_config(write(tmp_path, BASE + "\n[planner]\nposition_error_m = 0\n"))
    assert cfg.planner.position_error_m == 0.0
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
    cfg.planner.position_error_m = 0.5  # as if the config check let it through
    with pytest.raises(ConfigError) as exc:
        plan_request(cfg)
    text = str(exc.value)
    assert text.startswith(f"{tmp_path / 'mission.toml'}: planner.position_error_m = 0.5: must be a number >= 0"), text


# ------------------------------------------------- typed models (issue 14, item 3)
@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        ("[lamp]\npowr_w = 5\n", "lamp.powr_w = 5: unknown key (did you mean power_w?)"),
        ("[lamps]\npower_w = 5\n", "[lamps]: unknown section (did you mean [lamp]?)"),
        ("[robot]\nradius = 0.3\n", "robot.radius = 0.3: unknown key (did you mean radius_m?)"),
        ("[lamp]\nzzz = 5\n", "lamp.zzz = 5: unknown key (expected one of power_w, height_m, dose_j_m2,"),
        ("[navigator]\nlookahead = 0.5\n", "navigator.lookahead = 0.5: unknown key (did you mean lookahead_m?)"),
        ("[schedule]\nnot_befor = \"22:00\"\n", "schedule.not_befor = '22:00': unknown key (did you mean not_before?)"),
        ("[sim]\nbattery_capacity = 900\n",
         "sim.battery_capacity = 900: unknown key (did you mean battery_capacity_wh?)"),
    ],
)
def test_unknown_keys_get_a_did_you_mean(tmp_path: Path, extra: str, expected: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE + "\n" + extra))
    assert str(exc.value).startswith(f"{tmp_path / 'mission.toml'}: {expected}"), str(exc.value)


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        ("[robot]\nmax_speed_mps = \"fast\"\n", "robot.max_speed_mps = 'fast': must be a positive number"),
        ("[robot]\nmax_speed_mps = true\n", "robot.max_speed_mps = True: must be a positive number"),
        ("[lamp]\nwarmup_s = false\n", "lamp.warmup_s = False: must be a non-negative number"),
        ("[robot]\nnav_retries = 2.0\n", "robot.nav_retries = 2.0: must be a non-negative integer"),
        ("[robot]\nnav_retries = true\n", "robot.nav_retries = True: must be a non-negative integer"),
        ("[safety]\nunattended = \"yes\"\n", "safety.unattended = 'yes': must be true or false"),
        ("[start]\npose = [0.0, true, 0.0]\n", "start.pose = [0.0, True, 0.0]: must be [x, y, yaw] (metres, radians)"),
        ("[room]\nseed = [1.0, \"a\"]\n", "room.seed = [1.0, 'a']: must be [x, y] in metres"),
        ("[lamp]\npower_w = inf\n", "lamp.power_w = inf: must be a finite number"),
        ("[robot]\nid = 3\n", "robot.id = 3: must be 1-64 letters, digits,"),
        ("[navigator]\nmax_speed_mps = true\n", "navigator.max_speed_mps = True: must be a positive number"),
        ("[navigator]\nmin_speed_mps = 0.5\n", "navigator.min_speed_mps = 0.5: must not exceed max_speed_mps (0.3)"),
        ("lamp = 3\n", "lamp = 3: must be a table"),
        ("[sim]\nwheel_base_m = true\n", "sim.wheel_base_m = True: must be a positive number"),
        ("[sim]\nseed = false\n", "sim.seed = False: must be an integer"),
        ("[sim]\nbattery_full_v = 20.0\n", "sim.battery_full_v = 20.0: must be above battery_empty_v"),
        ("sim = 3\n", "sim = 3: must be a table"),
        ("[mission]\nrun_dir = \"runs/{nme}\"\n", "mission.run_dir = 'runs/{nme}': must be a folder path"),
    ],
)
def test_values_of_the_wrong_type_are_refused(tmp_path: Path, extra: str, expected: str) -> None:
    if not extra.startswith("["):
        text = extra + BASE
    elif extra.startswith("[start]"):
        text = BASE.replace("[start]\npose = [0.0, -3.0, 0.0]\n", extra)
    elif extra.startswith(("[mission]", "[room]")):
        text = BASE.replace(extra.split("\n")[0] + "\n", extra)
    else:
        text = BASE + "\n" + extra
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, text))
    message = str(exc.value)
    assert "\n" not in message and "Traceback" not in message
    assert message.startswith(f"{tmp_path / 'mission.toml'}: {expected}"), message


def test_the_dead_nav_timeout_is_refused_with_a_hint(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE + "\n[robot]\nnav_timeout_s = 120.0\n"))
    assert str(exc.value).startswith(f"{tmp_path / 'mission.toml'}: robot.nav_timeout_s = 120.0: no longer read")
    assert "progress_timeout_s" in str(exc.value) and "remove it" in str(exc.value)


def test_the_robot_draw_is_robot_draw_w_and_the_old_name_is_refused(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, BASE + "\n[safety]\nrobot_draw_w = 120\n"))
    assert cfg.safety.robot_draw_w == 120.0 and isinstance(cfg.safety.robot_draw_w, float)
    assert load_config(write(tmp_path, BASE)).safety.robot_draw_w == 80.0
    with pytest.raises(ConfigError) as exc:
        load_config(write(tmp_path, BASE + "\n[safety]\npower_w = 80.0\n"))
    assert str(exc.value).startswith(
        f"{tmp_path / 'mission.toml'}: safety.power_w = 80.0: renamed: write safety.robot_draw_w"
    ), str(exc.value)
    assert "lamp.power_w" in str(exc.value)


def test_sections_are_typed_models(tmp_path: Path) -> None:
    from drivers.pursuit import PursuitSettings
    from mission.window import ScheduleSettings

    cfg = load_config(write(tmp_path, BASE + "\n[navigator]\nlookahead_m = 0.5\n[schedule]\nnot_after = \"06:00\"\n"))
    assert isinstance(cfg.navigator, PursuitSettings) and cfg.navigator.lookahead_m == 0.5
    assert isinstance(cfg.schedule, ScheduleSettings) and cfg.schedule.not_after == "06:00"
    assert cfg.robot_id == "t" and cfg.robot.id == "t" and cfg.position_error_m == 0.15
    assert cfg.path == tmp_path / "mission.toml" and cfg.sim == SimSettings()


@pytest.mark.parametrize("mission", sorted((MAPS.parent / "missions").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_mission_loads(mission: Path) -> None:
    cfg = load_config(mission)
    assert cfg.name and cfg.start.pose


# ------------------------------------------------------------------ the README's table
def _readme_block() -> str:
    text = (MAPS.parents[1] / "README.md").read_text(encoding="utf-8")
    begin, end = "<!-- config-keys:begin -->\n", "<!-- config-keys:end -->"
    assert begin in text and end in text, "README.md lost its config-keys markers"
    return text[text.index(begin) + len(begin):text.index(end)]


def test_the_readme_table_is_the_models_table() -> None:
    from mission.config import markdown_table

    assert _readme_block() == markdown_table(), (
        "README.md's mission config table differs from the models: paste `python -m mission.config --markdown`"
    )


def test_every_model_key_has_a_description_and_a_readme_row() -> None:
    from drivers.settings import setting_rows
    from mission.config import DOCUMENTED

    block = _readme_block()
    for section, model in DOCUMENTED:
        for key, _default, description in setting_rows(model, section):
            assert description, f"{key} has no Field(description=...)"
            assert f"| `{key}` |" in block, f"{key} is missing from README.md"
    keys = {row.split("`")[1] for row in block.splitlines() if row.startswith("| `") and "." in row.split("`")[1]}
    known = {key for section, model in DOCUMENTED for key, _d, _t in setting_rows(model, section)}
    assert keys - known <= {"[drivers.ROLE]"}, f"README.md lists keys the models do not have: {keys - known}"


def test_markdown_command_prints_the_table() -> None:
    import subprocess
    import sys

    repo = MAPS.parents[1]
    proc = subprocess.run([sys.executable, "-m", "mission.config", "--markdown"], capture_output=True, text=True,
                          cwd=repo, timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == _readme_block()


def test_audit_edge_levels_take_what_the_audit_takes(tmp_path: Path) -> None:
    """The config's bound on planner.audit_edge_levels is the audit's own (MAX_EDGE_LEVELS)."""
    from planning.dose.audit import MAX_EDGE_LEVELS

    cfg = load_config(write(tmp_path, BASE + f"\n[planner]\naudit_edge_levels = {MAX_EDGE_LEVELS}\n"))
    assert cfg.planner.audit_edge_levels == MAX_EDGE_LEVELS
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, BASE + f"\n[planner]\naudit_edge_levels = {MAX_EDGE_LEVELS + 1}\n"))
    assert load_config(write(tmp_path, BASE)).planner.audit_edge_levels == 2
