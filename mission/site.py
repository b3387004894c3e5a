"""The site file, ``SITE.toml``: the rooms of a site, the robots of its fleet, and the API.

A site names each room by a label (what Open-RMF sends with the ``disinfect`` activity)
and maps it to a mission file; it lists the robots the fleet server answers for, and the
server's settings::

    [site]
    name = "ward-3"
    map_name = "L1"                  # the Open-RMF map (level) the robots report

    [api]
    host = "127.0.0.1"               # loopback unless told otherwise
    port = 22011
    credentials = "/etc/uvc/credentials.toml"   # not world-readable (see mission.auth)

    [rooms.room_101]
    mission = "missions/room_101.toml"

    [robots.uvc1]
    dry_run = true                   # sim drivers and clock (false: the mission's drivers)
    start = [1.0, 1.0, 0.0]          # where it is before its first mission
    scenario = "scenarios/door.toml" # dry run only: scripted sim events in its missions

Every bad key or value is one line naming the file, the key and the value (exit 3), as
for a mission file (:mod:`drivers.settings`). :func:`check_site` also loads every room's
mission file and the credentials file (``uvc site check``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

from pydantic import Field, PrivateAttr, ValidationInfo, model_validator

from drivers.settings import Bool, Expect, NonEmptyStr, PositiveFloat, Settings, Words, parse, refuse
from mission.config import read_toml
from mission.errors import ConfigError

_LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_WORDS = Words(sections=True)

LABEL_RULE = "1-64 letters, digits, '.', '_' or '-', starting with a letter or digit"
Port = Annotated[int, Expect("a port number (0-65535; 0: any free port)", lambda v: 0 <= v <= 65535)]
Pose = Annotated[list[float], Expect("[x, y, yaw] (metres, radians)", lambda v: len(v) == 3)]


class SiteSection(Settings):
    """``[site]``"""

    name: NonEmptyStr = Field(default="site", description="the site's name")
    map_name: NonEmptyStr = Field(default="L1", description="the Open-RMF map (level) name robots report")
    runs_dir: NonEmptyStr = Field(
        default="runs", description="run folders: RUNS_DIR/ROBOT/ROOM (relative to the site file)"
    )
    preplan: Bool = Field(
        default=True, description="uvc serve makes every robot's plan of every room when it starts (cached)"
    )


class ApiSection(Settings):
    """``[api]``"""

    host: NonEmptyStr = Field(default="127.0.0.1", description="address to bind (loopback unless told otherwise)")
    port: Port = Field(default=22011, description="TCP port")
    credentials: NonEmptyStr | None = Field(
        default=None, description="the credentials file (token and/or user, password); not world-readable"
    )


class RoomEntry(Settings):
    """``[rooms.LABEL]``"""

    mission: NonEmptyStr = Field(description="the room's mission file (relative to the site file)")


class RobotEntry(Settings):
    """``[robots.NAME]``"""

    dry_run: Bool = Field(default=False, description="sim drivers and clock instead of the mission's drivers")
    speed: PositiveFloat | None = Field(
        default=None, description="dry run: sim seconds per wall second (unset: as fast as possible)"
    )
    start: Pose | None = Field(default=None, description="[x, y, yaw] before the first mission (unset: [0, 0, 0])")
    map_name: NonEmptyStr | None = Field(default=None, description="its map name (unset: site.map_name)")
    nav_speed_mps: PositiveFloat = Field(default=0.3, description="dry run: speed of a navigate request (m/s)")
    scenario: NonEmptyStr | None = Field(
        default=None, description="dry run: a scenario file scripting its sim world in every mission it runs"
                                  " (sim_fixtures/scenarios/README.md; relative to the site file)"
    )


class SiteConfig(Settings):
    """A validated site file; paths resolved against its folder."""

    site: SiteSection = Field(default_factory=SiteSection)
    api: ApiSection = Field(default_factory=ApiSection)
    rooms: Annotated[dict[str, RoomEntry], Expect("a table of rooms")] = Field(default_factory=dict)
    robots: Annotated[dict[str, RobotEntry], Expect("a table of robots")] = Field(default_factory=dict)

    _path: Path = PrivateAttr(default_factory=lambda: Path("SITE.toml"))

    @property
    def path(self) -> Path:
        return self._path

    @property
    def runs_dir(self) -> Path:
        return Path(self.site.runs_dir)

    def run_dir(self, robot: str, room: str) -> Path:
        return self.runs_dir / robot / room

    def map_name(self, robot: str) -> str:
        return self.robots[robot].map_name or self.site.map_name

    @model_validator(mode="after")
    def _resolve(self, info: ValidationInfo) -> SiteConfig:
        base = Path((info.context or {}).get("base", "."))
        if not self.rooms:
            raise refuse("rooms", "a site needs at least one room ([rooms.LABEL] with mission = FILE)")
        if not self.robots:
            raise refuse("robots", "a site needs at least one robot ([robots.NAME])")
        for table, names in (("rooms", self.rooms), ("robots", self.robots)):
            for name in names:
                if _LABEL.fullmatch(name) is None:
                    raise refuse(f"{table}.{name}", f"a name must be {LABEL_RULE}")
        for label, room in self.rooms.items():
            path = (base / room.mission).resolve()
            if not path.is_file():
                raise refuse(f"rooms.{label}.mission", f"no such file: {path}", room.mission)
            room.mission = str(path)
        for name, robot in self.robots.items():
            if robot.scenario is None:
                continue
            if not robot.dry_run:
                raise refuse(f"robots.{name}.scenario", "a scenario scripts a dry run's sim world: it needs"
                             " dry_run = true", robot.scenario)
            path = (base / robot.scenario).resolve()
            if not path.is_file():
                raise refuse(f"robots.{name}.scenario", f"no such file: {path}", robot.scenario)
            robot.scenario = str(path)
        self.site.runs_dir = str((base / self.site.runs_dir).resolve())
        if self.api.credentials is not None:
            self.api.credentials = str((base / self.api.credentials).resolve())
        return self


def load_site(path: str | Path) -> SiteConfig:
    """``path`` read and validated (:class:`ConfigError`, one line, on any problem)."""
    file = Path(path)
    doc = read_toml(file, "a SITE.toml file")
    site = parse(SiteConfig, doc, error=ConfigError, file=file, words=_WORDS, context={"base": file.parent})
    site._path = file
    return site


def check_site(site: SiteConfig, credentials: Path | None = None) -> list[str]:
    """Every room's mission file loaded (a bad one raises its one-line error) and the
    credentials file read (:func:`mission.auth.load_credentials`); the lines to print."""
    from mission.auth import load_credentials
    from mission.config import load_config

    lines = [f"site {site.site.name}: {len(site.rooms)} room(s), {len(site.robots)} robot(s)"]
    for label, room in site.rooms.items():
        cfg = load_config(room.mission)
        lines.append(f"room {label}: {room.mission} (mission {cfg.name}; unattended = "
                     f"{str(cfg.safety.unattended).lower()})")
        if not cfg.safety.unattended:
            lines.append(f"warning: room {label}: safety.unattended is false in {room.mission}:"
                         " a disinfect request from the fleet will be refused (nobody there confirms)")
    for name, robot in site.robots.items():
        drivers = "dry run" if robot.dry_run else "the missions' drivers"
        scenario = ""
        if robot.scenario is not None:
            from drivers.sim.scenario import load_scenario

            scenario = f", scenario {load_scenario(Path(robot.scenario)).name}"
        lines.append(f"robot {name}: {drivers}, map {site.map_name(name)}{scenario}")
    cred_file = credentials or (Path(site.api.credentials) if site.api.credentials else None)
    if cred_file is None:
        raise ConfigError("no credentials file: set api.credentials or give --credentials", file=site.path,
                          field="api.credentials")
    creds = load_credentials(cred_file)
    lines.append(f"credentials {cred_file}: {creds.describe()}")
    lines.append(f"api: http://{site.api.host}:{site.api.port}")
    return lines
