"""Mission configuration: one TOML file, validated up front.

Every bad key or value raises :class:`ConfigError`, one line naming the file, the key
(``section.key``) and the value. Unknown sections and keys are errors (a typo must not
be ignored). Paths are relative to the TOML file's folder.

A minimal mission::

    [mission]
    name = "hri-lab"

    [room]
    polygon = "../maps/hri_lab_polygon.geojson"   # or: map = "../maps/hri_lab.yaml"

    [start]
    pose = [0.0, -3.0, 0.0]

    [drivers.drive]
    kind = "sim"
    ...

See ``sim_fixtures/missions/*.toml`` for complete examples and the README for every key.

Where the robot really dwells (issue 12, "as driven"):

* ``robot.localisation_error_m`` (default 0.05): how far the robot's own map pose may be
  from the truth (AMCL on a good map: about 5 cm);
* ``planner.position_error_m`` (default ``robot.arrival_tolerance_m +
  robot.localisation_error_m``, 0.15 m with the defaults): the radius of the disc around
  each planned stop in which the robot may dwell. The planner plans for it
  (``PlanSettings.position_error_m``); the run report flags a stop whose journalled dwell
  pose lies farther than this from its planned point, and the compensation pass covers
  what it left short. Must be below ``robot.radius_m``.
* ``[sim] arrival_error_m`` (default ``robot.arrival_tolerance_m``): in a dry run the sim
  navigator stops at a random point (seeded by ``[sim] seed``, uniform in the disc)
  within this distance of each goal. Validated with the rest of ``[sim]`` by
  :meth:`drivers.sim.world.SimWorld.from_settings`.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mission.errors import ConfigError


# ------------------------------------------------------------------------- checks
def _positive(v: float) -> bool:
    return v > 0


def _non_negative(v: float) -> bool:
    return v >= 0


def _fraction(v: float) -> bool:
    return 0.0 <= v <= 1.0


@dataclass(frozen=True)
class Key:
    kind: type | tuple[type, ...]
    default: Any = ...  # ... = required
    check: Callable[[Any], bool] | None = None
    what: str = ""


_NUM = (int, float)
#: What a robot id may hold: it names the robot's lock file.
_ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_ROBOT_ID_BAD = re.compile(r"[^A-Za-z0-9._-]+")

SCHEMA: dict[str, dict[str, Key]] = {
    "mission": {
        "name": Key(str, "mission"),
        "run_dir": Key(str, "runs/{name}", what="a folder path"),
        "tick_hz": Key(_NUM, 20.0, _positive, "a positive number"),
        "dry_run_max_step_s": Key(_NUM, 5.0, _positive, "a positive number"),
        "checkpoint_s": Key(_NUM, 5.0, _positive, "a positive number"),
    },
    "room": {
        "map": Key(str, None, what="a map YAML path"),
        "polygon": Key(str, None, what="a GeoJSON path"),
        "seed": Key(list, None, what="[x, y]"),
        "zone": Key(str, None, what="a GeoJSON path"),
        "closing_m": Key(_NUM, 0.1, _non_negative, "a non-negative number"),
        "tolerance_m": Key(_NUM, 0.1, _positive, "a positive number"),
        "simplify": Key(str, "rectilinear", lambda v: v in ("rectilinear", "dp", "none"), "rectilinear, dp or none"),
        "min_area_m2": Key(_NUM, 0.1, _non_negative, "a non-negative number"),
        "avoid_unknown": Key(bool, False),
    },
    "planner": {
        "method": Key(str, "pessimistic", lambda v: v in ("pessimistic", "point", "naive", "bnb"),
                      "pessimistic, point, naive or bnb"),
        "eps_m": Key(_NUM, 0.2, _positive, "a positive number"),
        "room_eps_m": Key(_NUM, 0.025, _positive, "a positive number"),
        "audit_spacing_m": Key(_NUM, 0.02, _positive, "a positive number"),
        "walls": Key(bool, False),
        "plan": Key(str, None, what="a saved plan.json path"),
        # default: robot.arrival_tolerance_m + robot.localisation_error_m (see _check_position_error)
        "position_error_m": Key(_NUM, None, _non_negative, "a non-negative number (metres)"),
        # default: no limit (PlanSettings.max_cell_dwell_s)
        "max_cell_dwell_s": Key(_NUM, None, _positive, "a positive number of seconds"),
        # the compensation pass's cap on extra dwell; default: COMPENSATION_PLAN_FRACTION of
        # the plan's dwell (mission.runner); the battery's reach caps it too; 0: no pass
        "compensation_max_s": Key(_NUM, None, _non_negative, "a non-negative number (seconds)"),
        # memory cap of one planning grid (MiB); default a quarter of the machine's memory
        "max_grid_mib": Key(_NUM, None, _positive, "a positive number of MiB"),
    },
    "robot": {
        # the robot's lock (one run at a time per robot, whatever the run directory):
        # default id the mission name; lock folder UVC_LOCK_DIR, else this, else
        # /run/lock/uvc (see mission.runlock.robot_lock_path)
        "id": Key(str, None, lambda v: _ROBOT_ID.fullmatch(v) is not None,
                  "1-64 letters, digits, '.', '_' or '-', starting with a letter or digit"),
        "lock_dir": Key(str, None, lambda v: bool(v.strip()), "a folder path"),
        "radius_m": Key(_NUM, 0.4, _non_negative, "a non-negative number"),
        "max_speed_mps": Key(_NUM, 0.3, _positive, "a positive number"),
        "max_accel_mps2": Key(_NUM, 0.3, _positive, "a positive number"),
        "max_turn_rate_radps": Key(_NUM, 0.8, _positive, "a positive number"),
        "arrival_tolerance_m": Key(_NUM, 0.1, _positive, "a positive number"),
        "localisation_error_m": Key(_NUM, 0.05, _non_negative, "a non-negative number (metres)"),
        "nav_timeout_s": Key(_NUM, 120.0, _positive, "a positive number"),
        "nav_retries": Key(int, 2, _non_negative, "a non-negative integer"),
    },
    "lamp": {
        "power_w": Key(_NUM, 55.0, _positive, "a positive number"),
        "height_m": Key(_NUM, 1.2192, _positive, "a positive number"),
        "dose_j_m2": Key(_NUM, 1206.0, _positive, "a positive number"),
        "shadow_radius_m": Key(_NUM, 0.4, _non_negative, "a non-negative number"),
        "warmup_s": Key(_NUM, 60.0, _non_negative, "a non-negative number"),
        "max_continuous_on_s": Key(_NUM, 4 * 3600.0, _positive, "a positive number"),
        "cooldown_s": Key(_NUM, 300.0, _non_negative, "a non-negative number"),
        "hours_limit": Key(_NUM, 9000.0, _positive, "a positive number"),
        "credit_unconfirmed": Key(bool, False),
    },
    "safety": {
        "clear_time_s": Key(_NUM, 30.0, _non_negative, "a non-negative number"),
        "countdown_s": Key(_NUM, 10.0, _non_negative, "a non-negative number"),
        "unattended": Key(bool, False),
        "unattended_resume": Key(str, "refuse", lambda v: v in ("refuse", "resume"), "refuse or resume"),
        "battery_reserve_fraction": Key(_NUM, 0.15, _fraction, "a number within [0, 1]"),
        "battery_low_fraction": Key(_NUM, 0.10, _fraction, "a number within [0, 1]"),
        "battery_wh": Key(_NUM, 600.0, _positive, "a positive number"),
        "power_w": Key(_NUM, 80.0, _non_negative, "a non-negative number"),
        "watchdog_periods": Key(_NUM, 3.0, _positive, "a positive number"),
        "max_hold_s": Key(_NUM, 3600.0, _positive, "a positive number"),
    },
    "start": {"pose": Key(list, ..., what="[x, y, yaw]")},
    "dock": {"pose": Key(list, None, what="[x, y, yaw]")},
    "schedule": {
        "not_before": Key(str, None, what="HH:MM"),
        "not_after": Key(str, None, what="HH:MM"),
    },
}

#: Sections that may be left out entirely.
OPTIONAL_SECTIONS = {"mission", "planner", "robot", "lamp", "safety", "dock", "schedule", "drivers"}
#: Tables passed on as they are, validated by their consumers with one-line errors:
#: ``[drivers.ROLE]`` by the driver registry, ``[sim]`` (the dry-run world, see
#: ``drivers.sim.world.SimWorld.from_settings``) and ``[navigator]``
#: (``drivers.navigator.PursuitSettings.from_mapping``).
PASS_THROUGH = ("drivers", "sim", "navigator")


@dataclass(frozen=True)
class MissionConfig:
    """A validated mission. ``sections`` holds every section's values (defaults filled);
    paths are resolved against the TOML's folder."""

    path: Path
    sections: dict[str, dict[str, Any]]
    drivers: dict[str, dict[str, Any]] = field(default_factory=dict)
    sim: dict[str, Any] = field(default_factory=dict)
    navigator: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.sections[section]

    @property
    def name(self) -> str:
        return str(self.sections["mission"]["name"])

    @property
    def run_dir(self) -> Path:
        return Path(self.sections["mission"]["run_dir"])


def load_config(path: str | Path) -> MissionConfig:
    file = Path(path)
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such file", file=file) from None
    except IsADirectoryError:
        raise ConfigError("is a directory, expected a mission TOML file", file=file) from None
    except OSError as err:
        raise ConfigError(f"cannot read: {err}", file=file) from err
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError(f"not UTF-8 text: {err}", file=file) from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", file=file) from err
    return parse_config(doc, file)


def parse_config(doc: Mapping[str, Any], file: Path) -> MissionConfig:
    base = file.parent
    for section in doc:
        if section not in SCHEMA and section not in PASS_THROUGH:
            raise ConfigError(
                f"unknown section (expected one of {', '.join(sorted([*SCHEMA, *PASS_THROUGH]))})",
                file=file, field=f"[{section}]",
            )
    sections: dict[str, dict[str, Any]] = {}
    for section, keys in SCHEMA.items():
        given = doc.get(section, {})
        if not isinstance(given, dict):
            raise ConfigError("must be a table", file=file, field=section, value=given)
        if section not in doc and section not in OPTIONAL_SECTIONS:
            raise ConfigError("missing required section", file=file, field=f"[{section}]")
        for key in given:
            if key not in keys:
                raise ConfigError(
                    f"unknown key (expected one of {', '.join(keys)})", file=file, field=f"{section}.{key}",
                    value=given[key],
                )
        values: dict[str, Any] = {}
        for key, spec in keys.items():
            name = f"{section}.{key}"
            if key not in given:
                if spec.default is ... and (section in doc or section not in OPTIONAL_SECTIONS):
                    raise ConfigError("missing required key", file=file, field=name)
                values[key] = None if spec.default is ... else spec.default
                continue
            values[key] = _check(given[key], spec, file, name)
        sections[section] = values

    _check_room(sections, file, base)
    _check_poses(sections, file)
    _check_schedule(sections, file)
    _check_position_error(sections, file)
    mission = sections["mission"]
    mission["run_dir"] = str((base / mission["run_dir"].format(name=mission["name"])).resolve())
    robot = sections["robot"]
    if robot["id"] is None:  # one robot per mission unless the config names it
        robot["id"] = _ROBOT_ID_BAD.sub("_", mission["name"]).strip("._-")[:64] or "robot"
    if robot["lock_dir"] is not None:
        robot["lock_dir"] = str((base / robot["lock_dir"]).resolve())
    for section, key in (("planner", "plan"),):
        if sections[section][key] is not None:
            sections[section][key] = str(_existing(base, sections[section][key], file, f"{section}.{key}"))
    if sections["safety"]["battery_low_fraction"] > sections["safety"]["battery_reserve_fraction"]:
        raise ConfigError(
            "must not exceed safety.battery_reserve_fraction", file=file, field="safety.battery_low_fraction",
            value=sections["safety"]["battery_low_fraction"],
        )

    drivers = doc.get("drivers", {})
    if not isinstance(drivers, dict):
        raise ConfigError("must be a table of driver tables", file=file, field="drivers", value=drivers)
    for role, table in drivers.items():
        if not isinstance(table, dict):
            raise ConfigError("must be a table", file=file, field=f"drivers.{role}", value=table)
    tables: dict[str, dict[str, Any]] = {}
    for name in ("sim", "navigator"):
        table = doc.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError("must be a table", file=file, field=name, value=table)
        tables[name] = dict(table)
    return MissionConfig(
        path=file, sections=sections, drivers={k: dict(v) for k, v in drivers.items()},
        sim=tables["sim"], navigator=tables["navigator"],
    )


def _check(value: Any, spec: Key, file: Path, name: str) -> Any:
    kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
    what = spec.what or " or ".join(k.__name__ for k in kinds)
    if isinstance(value, bool) and bool not in kinds:
        raise ConfigError(f"must be {what}", file=file, field=name, value=value)
    if not isinstance(value, kinds):
        raise ConfigError(f"must be {what}", file=file, field=name, value=value)
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError("must be a finite number", file=file, field=name, value=value)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if spec.check is not None and not spec.check(value):
        raise ConfigError(f"must be {what}", file=file, field=name, value=value)
    return value


def _existing(base: Path, rel: str, file: Path, name: str) -> Path:
    path = (base / rel).resolve()
    if not path.exists():
        raise ConfigError("file not found", file=file, field=name, value=rel)
    return path


def _numbers(value: Any, n: int, file: Path, name: str, what: str) -> list[float]:
    if not (isinstance(value, list) and len(value) == n):
        raise ConfigError(f"must be {what}", file=file, field=name, value=value)
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"must be {what}", file=file, field=name, value=value)
        out.append(float(v))
    return out


def _check_room(sections: dict[str, dict[str, Any]], file: Path, base: Path) -> None:
    room = sections["room"]
    if (room["map"] is None) == (room["polygon"] is None):
        raise ConfigError("give exactly one of room.map and room.polygon", file=file, field="[room]")
    if room["map"] is not None:
        room["map"] = str(_existing(base, room["map"], file, "room.map"))
    else:
        room["polygon"] = str(_existing(base, room["polygon"], file, "room.polygon"))
    if room["zone"] is not None:
        if room["seed"] is not None:
            raise ConfigError("give room.seed or room.zone, not both", file=file, field="room.zone", value=room["zone"])
        room["zone"] = str(_existing(base, room["zone"], file, "room.zone"))
    if room["seed"] is not None:
        room["seed"] = _numbers(room["seed"], 2, file, "room.seed", "[x, y] in metres")


def _check_poses(sections: dict[str, dict[str, Any]], file: Path) -> None:
    for section in ("start", "dock"):
        pose = sections[section]["pose"]
        if pose is not None:
            sections[section]["pose"] = _numbers(pose, 3, file, f"{section}.pose", "[x, y, yaw] (metres, radians)")


def _check_position_error(sections: dict[str, dict[str, Any]], file: Path) -> None:
    """``planner.position_error_m``: how far from its planned point the robot may dwell
    (arrival tolerance plus localisation error by default); the planner needs it below
    the robot radius."""
    robot = sections["robot"]
    planner = sections["planner"]
    given = planner["position_error_m"] is not None
    if not given:
        planner["position_error_m"] = round(robot["arrival_tolerance_m"] + robot["localisation_error_m"], 9)
    delta = planner["position_error_m"]
    if not delta < robot["radius_m"]:
        how = "" if given else " (the default: robot.arrival_tolerance_m + robot.localisation_error_m)"
        raise ConfigError(
            f"must be below robot.radius_m ({robot['radius_m']:g} m){how}",
            file=file, field="planner.position_error_m", value=delta,
        )


def _check_schedule(sections: dict[str, dict[str, Any]], file: Path) -> None:
    for key in ("not_before", "not_after"):
        value = sections["schedule"][key]
        if value is None:
            continue
        parts = value.split(":")
        ok = len(parts) == 2 and all(p.isdigit() and len(p) == 2 for p in parts)
        if not ok or not (int(parts[0]) < 24 and int(parts[1]) < 60):
            raise ConfigError("must be a time of day HH:MM", file=file, field=f"schedule.{key}", value=value)
