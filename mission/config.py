"""Mission configuration: one TOML file, validated up front by typed models.

:func:`load_config` reads the file into :class:`MissionConfig`, a pydantic model with a
section model per table (``cfg.lamp.power_w`` is a ``float``). Every bad key or value
raises :class:`ConfigError`, one line naming the file, the key (``section.key``), the
value and what was expected; unknown sections and keys are errors with a "did you
mean" (a typo must not be ignored); a value of the wrong type is refused (a bool is
not a number, ``"10"`` is not a number; an integer is taken for a float). Paths are
relative to the TOML file's folder and are held resolved. The common machinery is
:mod:`drivers.settings`.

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

See ``sim_fixtures/missions/*.toml`` for complete examples. The README's table of every
key is this module's :func:`markdown_table` (``python -m mission.config --markdown``;
a test keeps them equal). ``[drivers.ROLE]`` tables are validated by the driver
registry when the drivers are built; ``[navigator]``, ``[schedule]`` and ``[sim]``
(:class:`drivers.sim.settings.SimSettings`, whose keys that default to other sections a
dry run fills in) here.

Retired keys are refused with a hint: ``robot.nav_timeout_s`` (never read) and
``safety.power_w`` (renamed ``safety.robot_draw_w``: the robot's draw, not the lamp's).

Where the robot really dwells (issue 12, "as driven"): ``robot.localisation_error_m``
(how far the robot's own map pose may be from the truth) and
``planner.position_error_m`` (default ``robot.arrival_tolerance_m +
robot.localisation_error_m``, below ``robot.radius_m``), the radius of the disc around
each planned stop in which the robot may dwell; the planner plans for it
(``PlanSettings.position_error_m``), the run report flags a stop whose journalled dwell
pose lies farther, and the compensation pass covers what it left short.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, PrivateAttr, ValidationInfo, model_validator

from drivers.pursuit import PursuitSettings
from drivers.ros2.settings import MAP_PREFIX, Ros2Section
from drivers.settings import (
    Bool,
    Expect,
    Fraction,
    NonNegativeFloat,
    NonNegativeInt,
    PositiveFloat,
    Settings,
    Words,
    computed_default,
    parse,
    refuse,
    setting_rows,
)
from drivers.sim.settings import SimSettings
from mission.errors import ConfigError
from mission.window import ScheduleSettings

#: What a robot id may hold: it names the robot's lock file.
_ROBOT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_ROBOT_ID_BAD = re.compile(r"[^A-Za-z0-9._-]+")
_WORDS = Words(sections=True)

Metres = Annotated[NonNegativeFloat, Expect("a non-negative number (metres)")]
Pose = Annotated[list[float], Expect("[x, y, yaw] (metres, radians)", lambda v: len(v) == 3)]
Point = Annotated[list[float], Expect("[x, y] in metres", lambda v: len(v) == 2)]
RobotId = Annotated[
    str, Expect("1-64 letters, digits, '.', '_' or '-', starting with a letter or digit",
                lambda v: _ROBOT_ID.fullmatch(v) is not None)
]


class MissionSection(Settings):
    """``[mission]``"""

    name: str = Field(default="mission", description="the mission's name (run folder, journal, default robot id)")
    run_dir: Annotated[str, Expect("a folder path")] = Field(
        default="runs/{name}", description="the run folder; `{name}` is the mission name"
    )
    tick_hz: PositiveFloat = Field(default=20.0, description="mission loop rate (Hz)")
    dry_run_max_step_s: PositiveFloat = Field(default=5.0, description="a dry run's largest jump of the sim clock (s)")
    checkpoint_s: PositiveFloat = Field(
        default=5.0, description="credits are made durable every this many seconds of mission time"
    )


class RoomSection(Settings):
    """``[room]``: exactly one of ``map`` and ``polygon``."""

    map: Annotated[str, Expect("a map YAML path, or ros2:TOPIC")] | None = Field(
        default=None, description="an occupancy map (ROS map YAML), or `ros2:/map`: the map server's topic"
    )
    polygon: Annotated[str, Expect("a GeoJSON path")] | None = Field(
        default=None, description="the room as a GeoJSON polygon"
    )
    seed: Point | None = Field(default=None, description="[x, y]: the part of the map around this point")
    zone: Annotated[str, Expect("a GeoJSON path")] | None = Field(
        default=None, description="a GeoJSON polygon: the part of the map inside it (not with seed)"
    )
    closing_m: NonNegativeFloat = Field(default=0.1, description="map extraction: closing radius (m)")
    tolerance_m: PositiveFloat = Field(default=0.1, description="map extraction: outline simplification tolerance (m)")
    simplify: Annotated[Literal["rectilinear", "dp", "none"], Expect("rectilinear, dp or none")] = Field(
        default="rectilinear", description="outline simplification"
    )
    min_area_m2: NonNegativeFloat = Field(
        default=0.1, description="map extraction: holes smaller than this are filled (m^2)"
    )
    avoid_unknown: Bool = Field(default=False, description="treat unknown map cells as walls")

    @property
    def source(self) -> str:
        """The room's file: ``map`` or ``polygon`` (the config holds exactly one)."""
        source = self.map if self.map is not None else self.polygon
        if source is None:
            raise RuntimeError("a room with neither map nor polygon (load_config refuses it)")
        return source


class PlannerSection(Settings):
    """``[planner]``"""

    method: Annotated[
        Literal["pessimistic", "point", "naive", "bnb"], Expect("pessimistic, point, naive or bnb")
    ] = Field(default="pessimistic", description="the dose planner")
    eps_m: PositiveFloat = Field(default=0.2, description="stop lattice spacing (m)")
    room_eps_m: PositiveFloat = Field(default=0.025, description="room cell spacing (m)")
    audit_spacing_m: PositiveFloat = Field(default=0.02, description="spacing of the dose audit's sample points (m)")
    audit_edge_levels: Annotated[int, Expect("a whole number from 0 to 6", lambda v: 0 <= v <= 6)] = Field(
        default=2, description="times the audits cut their cells in four where the dose crosses the threshold"
    )
    walls: Bool = Field(default=False, description="also dose the lowest wall points")
    plan: Annotated[str, Expect("a saved plan.json path")] | None = Field(
        default=None, description="run this saved plan (`uvc plan`) instead of planning"
    )
    position_error_m: Metres | None = Field(
        default=None, description="radius of the disc around each stop the robot may dwell in (below robot.radius_m)",
        json_schema_extra=computed_default("arrival_tolerance_m + localisation_error_m"),
    )
    max_cell_dwell_s: Annotated[PositiveFloat, Expect("a positive number of seconds")] | None = Field(
        default=None, description="cap on one cell's dwell (s)", json_schema_extra=computed_default("no limit")
    )
    compensation_max_s: Annotated[NonNegativeFloat, Expect("a non-negative number (seconds)")] | None = Field(
        default=None, description="cap on the compensation pass's extra dwell (s); 0: no pass",
        json_schema_extra=computed_default("a share of the plan's dwell"),
    )
    max_grid_mib: Annotated[PositiveFloat, Expect("a positive number of MiB")] | None = Field(
        default=None, description="memory cap of one planning grid (MiB)",
        json_schema_extra=computed_default("a quarter of the memory")
    )


class RobotSection(Settings):
    """``[robot]``"""

    retired = {
        "nav_timeout_s": "no longer read (it never was: a stuck drive ends at the navigator's progress_timeout_s"
                         " and stall_timeout_s, see [navigator]); remove it",
    }

    id: RobotId | None = Field(
        default=None, description="names the robot's lock (one run at a time per robot)",
        json_schema_extra=computed_default("the mission name"),
    )
    lock_dir: Annotated[str, Expect("a folder path", lambda v: bool(v.strip()))] | None = Field(
        default=None, description="folder of the robot's lock",
        json_schema_extra=computed_default("$UVC_LOCK_DIR, else /run/lock/uvc")
    )
    radius_m: NonNegativeFloat = Field(default=0.4, description="footprint radius (m)")
    max_speed_mps: PositiveFloat = Field(default=0.3, description="top speed (m/s)")
    max_accel_mps2: PositiveFloat = Field(default=0.3, description="acceleration (m/s^2), for travel-time estimates")
    max_turn_rate_radps: PositiveFloat = Field(default=0.8, description="top turn rate (rad/s)")
    arrival_tolerance_m: PositiveFloat = Field(default=0.1, description="a stop is reached within this (m)")
    localisation_error_m: Metres = Field(
        default=0.05, description="how far the robot's map pose may be from the truth (m)"
    )
    nav_retries: NonNegativeInt = Field(default=2, description="retries of a failed drive to a stop")


class LampSection(Settings):
    """``[lamp]``"""

    power_w: PositiveFloat = Field(default=55.0, description="the lamp's UVC output (W), for the dose")
    height_m: PositiveFloat = Field(default=1.2192, description="lamp height above the floor (m)")
    dose_j_m2: PositiveFloat = Field(default=1206.0, description="the dose every point must get (J/m^2)")
    shadow_radius_m: NonNegativeFloat = Field(default=0.4, description="radius of the robot's own shadow (m)")
    warmup_s: NonNegativeFloat = Field(default=60.0, description="lamp warm-up before a dwell counts (s)")
    max_continuous_on_s: PositiveFloat = Field(default=4 * 3600.0, description="longest time on before a cool-down (s)")
    cooldown_s: NonNegativeFloat = Field(default=300.0, description="cool-down after max_continuous_on_s (s)")
    hours_limit: PositiveFloat = Field(default=9000.0, description="lamp hours at which the preflight refuses the lamp")
    credit_unconfirmed: Bool = Field(
        default=False, description="credit dwell while the lamp is commanded on but its state is unknown"
    )


class SafetySection(Settings):
    """``[safety]``"""

    retired = {
        "power_w": "renamed: write safety.robot_draw_w (the robot's whole power draw, for the battery"
                   " estimate; the lamp's output is lamp.power_w)",
    }

    clear_time_s: NonNegativeFloat = Field(
        default=30.0, description="the room must stay clear this long before arming (s)"
    )
    countdown_s: NonNegativeFloat = Field(default=10.0, description="beacon countdown before the lamp goes on (s)")
    unattended: Bool = Field(default=False, description="a headless run confirms the room clear by itself")
    unattended_resume: Annotated[Literal["refuse", "resume"], Expect("refuse or resume")] = Field(
        default="refuse", description="whether a headless run may resume an interrupted run"
    )
    battery_reserve_fraction: Fraction = Field(
        default=0.15, description="battery share the preflight keeps in reserve (enough to dock)"
    )
    battery_low_fraction: Fraction = Field(
        default=0.10, description="at or below this the lamp goes off and the robot docks (at most the reserve)"
    )
    battery_wh: PositiveFloat = Field(default=600.0, description="battery capacity (Wh)")
    robot_draw_w: NonNegativeFloat = Field(
        default=80.0, description="the robot's whole power draw on a mission (W), for the battery estimate"
    )
    watchdog_periods: PositiveFloat = Field(
        default=3.0, description="the lamp watchdog trips after this many tick periods without a tick"
    )
    max_hold_s: PositiveFloat = Field(
        default=3600.0, description="longest continuous hazard before the mission is aborted (s)"
    )


class StartSection(Settings):
    """``[start]``"""

    pose: Pose = Field(description="[x, y, yaw]: where the robot starts (m, rad)")


class DockSection(Settings):
    """``[dock]``"""

    pose: Pose | None = Field(
        default=None, description="[x, y, yaw]: where it ends the mission (unset: back to the start)"
    )


class MissionConfig(Settings):
    """A validated mission file: a model per section, defaults filled, paths resolved
    against the TOML's folder; :attr:`path` is the file."""

    mission: MissionSection = Field(default_factory=MissionSection)
    room: RoomSection
    planner: PlannerSection = Field(default_factory=PlannerSection)
    robot: RobotSection = Field(default_factory=RobotSection)
    lamp: LampSection = Field(default_factory=LampSection)
    safety: SafetySection = Field(default_factory=SafetySection)
    start: StartSection
    dock: DockSection = Field(default_factory=DockSection)
    schedule: ScheduleSettings = Field(default_factory=ScheduleSettings)
    #: ``[drivers.ROLE]``: checked by the driver registry when the drivers are built.
    drivers: Annotated[dict[str, dict[str, Any]], Expect("a table of driver tables")] = Field(default_factory=dict)
    #: ``[sim]``: the dry-run world (keys defaulting to other sections are filled by a dry run).
    sim: SimSettings = Field(default_factory=SimSettings)
    navigator: PursuitSettings = Field(default_factory=PursuitSettings)
    #: ``[ros2]``: read when the mission uses ROS 2 (see :attr:`uses_ros2`).
    ros2: Ros2Section = Field(default_factory=Ros2Section)

    _path: Path = PrivateAttr(default_factory=lambda: Path("mission.toml"))

    @property
    def path(self) -> Path:
        return self._path

    @property
    def name(self) -> str:
        return self.mission.name

    @property
    def run_dir(self) -> Path:
        return Path(self.mission.run_dir)

    @property
    def robot_id(self) -> str:
        """``robot.id``, default the mission name (other characters made ``_``)."""
        if self.robot.id is not None:
            return self.robot.id
        return _ROBOT_ID_BAD.sub("_", self.mission.name).strip("._-")[:64] or "robot"

    @property
    def uses_ros2(self) -> bool:
        """A ros2 driver kind, the nav2 navigator, a room map from a topic, or ROS time."""
        return (any(t.get("kind") == "ros2" for t in self.drivers.values()) or self.navigator.kind == "nav2"
                or (self.room.map or "").startswith(MAP_PREFIX) or self.ros2.use_sim_time)

    @property
    def position_error_m(self) -> float:
        """``planner.position_error_m``, default arrival tolerance plus localisation error."""
        if self.planner.position_error_m is not None:
            return self.planner.position_error_m
        return round(self.robot.arrival_tolerance_m + self.robot.localisation_error_m, 9)

    @model_validator(mode="after")
    def _resolve(self, info: ValidationInfo) -> MissionConfig:
        base = Path((info.context or {}).get("base", "."))
        _resolve_room(self.room, base)
        _check_position_error(self)
        mission = self.mission
        try:
            run_dir = mission.run_dir.format(name=mission.name)
        except (KeyError, IndexError, ValueError):
            raise refuse("mission.run_dir", "must be a folder path ({name} stands for the mission name)",
                         mission.run_dir) from None
        mission.run_dir = str((base / run_dir).resolve())
        self.robot.id = self.robot_id
        self.planner.position_error_m = self.position_error_m
        if self.robot.lock_dir is not None:
            self.robot.lock_dir = str((base / self.robot.lock_dir).resolve())
        if self.planner.plan is not None:
            self.planner.plan = _existing(base, self.planner.plan, "planner.plan")
        if self.safety.battery_low_fraction > self.safety.battery_reserve_fraction:
            raise refuse("safety.battery_low_fraction", "must not exceed safety.battery_reserve_fraction",
                         self.safety.battery_low_fraction)
        return self


def _existing(base: Path, rel: str, key: str) -> str:
    path = (base / rel).resolve()
    if not path.exists():
        raise refuse(key, "file not found", rel)
    return str(path)


def _resolve_room(room: RoomSection, base: Path) -> None:
    if (room.map is None) == (room.polygon is None):
        raise refuse("[room]", "give exactly one of room.map and room.polygon")
    if room.map is not None and not room.map.startswith(MAP_PREFIX):  # "ros2:TOPIC": the map server's
        room.map = _existing(base, room.map, "room.map")
    if room.polygon is not None:
        room.polygon = _existing(base, room.polygon, "room.polygon")
    if room.zone is not None:
        if room.seed is not None:
            raise refuse("room.zone", "give room.seed or room.zone, not both", room.zone)
        room.zone = _existing(base, room.zone, "room.zone")


def _check_position_error(cfg: MissionConfig) -> None:
    """``planner.position_error_m``: how far from its planned point the robot may dwell;
    the planner needs it below the robot radius."""
    delta, radius = cfg.position_error_m, cfg.robot.radius_m
    if not delta < radius:
        how = "" if cfg.planner.position_error_m is not None else (
            " (the default: robot.arrival_tolerance_m + robot.localisation_error_m)")
        raise refuse("planner.position_error_m", f"must be below robot.radius_m ({radius:g} m){how}", delta)


def read_toml(file: Path, expected: str) -> dict[str, Any]:
    """The TOML document in ``file``; :class:`ConfigError` (one line) when it cannot be read
    or parsed (``expected`` names what the file should be, e.g. "a mission TOML file")."""
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such file", file=file) from None
    except IsADirectoryError:
        raise ConfigError(f"is a directory, expected {expected}", file=file) from None
    except OSError as err:
        raise ConfigError(f"cannot read: {err}", file=file) from err
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ConfigError(f"not UTF-8 text: {err}", file=file) from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", file=file) from err


def load_config(path: str | Path) -> MissionConfig:
    file = Path(path)
    return parse_config(read_toml(file, "a mission TOML file"), file)


def parse_config(doc: Mapping[str, Any], file: Path) -> MissionConfig:
    """``doc`` (a parsed mission TOML) validated; ``file`` names it in errors and is the
    folder relative paths start from."""
    cfg = parse(MissionConfig, doc, error=ConfigError, file=file, words=_WORDS, context={"base": file.parent})
    cfg._path = file
    return cfg


# ------------------------------------------------------------------ documentation
#: The sections of the README's table, in order, with their models.
DOCUMENTED: tuple[tuple[str, type[Settings]], ...] = (
    ("mission", MissionSection), ("room", RoomSection), ("planner", PlannerSection), ("robot", RobotSection),
    ("lamp", LampSection), ("safety", SafetySection), ("start", StartSection), ("dock", DockSection),
    ("schedule", ScheduleSettings), ("navigator", PursuitSettings), ("sim", SimSettings),
    ("ros2", Ros2Section),
)
#: Tables the mission file passes on to their consumers (one README row each).
PASSED_ON: tuple[tuple[str, str], ...] = (
    ("drivers.ROLE", "a driver per role (drive, lamp, safety, battery, beacon): `kind` = numato, lcus, roboteq,"
                     " odrive-can, ros2, sim or an entry point of group `uvc.drivers`, and its settings"),
)


def markdown_table() -> str:
    """The README's table of every mission key (between its ``config-keys`` markers)."""
    lines = ["| key | default | meaning |", "| --- | --- | --- |"]
    for section, model in DOCUMENTED:
        for key, default, description in setting_rows(model, section):
            lines.append(f"| `{key}` | {_cell(default)} | {description} |")
    for table, description in PASSED_ON:
        lines.append(f"| `[{table}]` | | {description} |")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    if text in ("", "required", "unset") or " " in text and not text.startswith('"'):
        return text
    return f"`{text}`"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mission.config", description="the mission file's keys")
    parser.add_argument("--markdown", action="store_true", help="print the README's table of every key")
    args = parser.parse_args(argv)
    if not args.markdown:
        parser.print_help()
        return 2
    sys.stdout.write(markdown_table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
