"""The drivers a run uses: the configured ones (serial, CAN, ROS...; built by the driver
registry, not opened) or, in a dry run, the sim world's, with the configured tables still
checked as a run on the robot would check them."""

from __future__ import annotations

import datetime as _dt
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import shapely

from drivers.base import Battery, Beacon, DriveBase, Lamp, Navigator, SafetyInputs
from drivers.clock import Clock, SimClock
from drivers.registry import DriverContext, create, resolve
from drivers.sim.scenario import load_scenario
from mission.config import MissionConfig
from mission.errors import ConfigError
from planning.atomicfile import write_json_atomic
from trees.context import Drivers, MissionPlan, SafetyPolicy

__all__ = [
    "SIM_FOOTPRINT_MARGIN_M",
    "build_drivers",
    "check_driver_tables",
    "lamp_hours_path",
    "make_navigator",
    "restore_lamp_hours",
    "safety_policy",
    "save_lamp_hours",
]

log = logging.getLogger(__name__)

#: In a dry run the sim robot's footprint is this much smaller than the planning
#: radius: planned legs graze the reachable region's edge.
SIM_FOOTPRINT_MARGIN_M = 0.05


def build_drivers(cfg: MissionConfig, clock: Clock, run_dir: Path, *, dry_run: bool,
                  room: shapely.Polygon, scenario: Path | None,
                  shared: dict[str, Any] | None = None) -> tuple[Drivers, Any]:
    """The drivers (not opened) and, in a dry run, the sim world. ``shared``: the
    ``DriverContext.shared`` of the run (its ROS 2 runtime, for one)."""
    if dry_run:
        from drivers.sim.devices import sim_drivers
        from drivers.sim.world import SimWorld

        check_driver_tables(cfg, clock, run_dir)

        if not isinstance(clock, SimClock):
            raise TypeError(f"a dry run needs the sim clock, not {type(clock).__name__}")
        pose = cfg.start.pose
        defaults = {
            "start_x_m": pose[0],
            "start_y_m": pose[1],
            "start_yaw_rad": pose[2],
            "robot_radius_m": max(0.05, cfg.robot.radius_m - SIM_FOOTPRINT_MARGIN_M),
            "battery_capacity_wh": cfg.safety.battery_wh,
            "arrival_error_m": cfg.robot.arrival_tolerance_m,
        }
        # [sim]'s keys that default to other sections (validated values: no re-validation)
        settings = cfg.sim.model_copy(update={k: v for k, v in defaults.items() if getattr(cfg.sim, k) is None})
        scen = load_scenario(scenario) if scenario is not None else None
        world = SimWorld.from_settings(clock, room, settings, file=str(cfg.path), scenario=scen)
        d = sim_drivers(world)
        drivers = Drivers(
            drive=d["drive"], lamp=d["lamp"], safety=d["safety"], battery=d["battery"], beacon=d["beacon"]
        )
        return drivers, world
    context = DriverContext(clock=clock, config_file=str(cfg.path), state_dir=run_dir,
                            shared=shared if shared is not None else {})
    built: dict[str, Any] = {}
    for role in ("drive", "lamp", "safety"):
        if role not in cfg.drivers:
            raise ConfigError("missing driver table (or run with --dry-run)", file=cfg.path, field=f"[drivers.{role}]")
    for role, table in cfg.drivers.items():
        built[role] = create(role, table, context)
    kinds = {"drive": DriveBase, "lamp": Lamp, "safety": SafetyInputs, "battery": Battery, "beacon": Beacon}
    for role, driver in built.items():
        if not isinstance(driver, kinds[role]):
            raise ConfigError(f"{type(driver).__name__} is not a {kinds[role].__name__}", file=cfg.path,
                              field=f"drivers.{role}.kind", value=cfg.drivers[role].get("kind"))
    drivers = Drivers(drive=built["drive"], lamp=built["lamp"], safety=built["safety"],
                      battery=built.get("battery"), beacon=built.get("beacon"))
    return drivers, None


def check_driver_tables(cfg: MissionConfig, clock: Clock, run_dir: Path) -> None:
    """A dry run drives the sim in place of the configured drivers; their tables are
    still checked, as a run on the robot would (role, kind, every setting; nothing is
    opened), so a typo does not wait for the first night on the robot."""
    context = DriverContext(clock=clock, config_file=str(cfg.path), state_dir=run_dir)
    for role, table in cfg.drivers.items():
        if table.get("kind") == "sim":
            resolve(role, "sim", config_file=str(cfg.path))  # the role must exist
            continue
        create(role, table, context)


# ---------------------------------------------------------------- the tree's parts
def safety_policy(cfg: MissionConfig, *, unattended: bool) -> SafetyPolicy:
    """The arming, lamp and battery rules of the config's ``[safety]`` and ``[lamp]``."""
    safety = cfg.safety
    lamp = cfg.lamp
    return SafetyPolicy(
        clear_time_s=safety.clear_time_s,
        countdown_s=safety.countdown_s,
        warmup_s=lamp.warmup_s,
        max_continuous_on_s=lamp.max_continuous_on_s,
        cooldown_s=lamp.cooldown_s,
        unattended=unattended,
        credit_unconfirmed=lamp.credit_unconfirmed,
        battery_low_fraction=safety.battery_low_fraction,
        battery_reserve_fraction=safety.battery_reserve_fraction,
        battery_wh=safety.battery_wh,
        robot_draw_w=safety.robot_draw_w,
        hours_limit=lamp.hours_limit,
    )


def make_navigator(cfg: MissionConfig, drivers: Drivers, clock: Clock, world: Any,
                   plan: MissionPlan, ros2: Any = None) -> tuple[Navigator, Callable[[], Any] | None]:
    """The navigator that drives the plan: the sim's in a dry run (``world``), else
    ``[navigator] kind``: pure pursuit on the drive's odometry (its map transform following
    the ROS 2 localisation when there is one) or Nav2 (``ros2``: the run's
    :class:`mission.ros2.Ros2Parts`); and the map pose source for the dwell poses (None:
    the drive's odometry is the map pose, as the sim's is)."""
    navigator: Navigator
    pose_source: Callable[[], Any] | None = None  # the sim's odometry is its map pose
    if world is not None:
        from drivers.sim.navigator import SimNavigator

        navigator = SimNavigator(world, speed_mps=cfg.robot.max_speed_mps,
                                 turn_rate_radps=cfg.robot.max_turn_rate_radps)
        world.set_stops(plan.stops_xy)
    elif cfg.navigator.kind == "nav2":
        if ros2 is None:
            raise ConfigError("the nav2 navigator needs the mission's ROS 2 runtime", file=cfg.path,
                              field="navigator.kind", value="nav2")
        from mission.ros2 import nav2_navigator

        nav2 = nav2_navigator(cfg, ros2, drivers.drive, clock)
        ros2.navigator = nav2
        navigator, pose_source = nav2, nav2.pose
    else:
        from drivers.navigator import DiffDriveNavigator

        pursuit = DiffDriveNavigator(drivers.drive, clock, cfg.navigator)
        navigator, pose_source = pursuit, pursuit.pose
        if ros2 is not None and ros2.localisation is not None:
            from drivers.ros2.localisation import LocalisedNavigator

            localised = LocalisedNavigator(pursuit, ros2.localisation)
            navigator, pose_source = localised, localised.pose
    return navigator, pose_source


# ------------------------------------------------------------------ lamp hours
def lamp_hours_path(run_dir: Path, *, dry_run: bool) -> Path:
    """The lamp-hours counter of a mission's lamp (a dry run's sim lamp keeps its own)."""
    return run_dir / ("lamp_hours.sim.json" if dry_run else "lamp_hours.json")


def restore_lamp_hours(path: Path, lamp: Lamp) -> None:
    """Give ``lamp`` the hours the counter at ``path`` holds (none there: a new lamp); an
    unreadable counter is a :class:`ConfigError` (the hours limit cannot be kept)."""
    if not path.exists():
        return
    try:
        hours = float(json.loads(path.read_text(encoding="utf-8"))["lamp_hours"])
        lamp.restore_hours(hours)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"unreadable lamp-hours counter: {err}", file=path, field="lamp_hours") from err


def save_lamp_hours(path: Path, hours: float) -> None:
    """Write the counter (atomically); a failure is logged, the run's end goes on."""
    try:
        write_json_atomic(path, {"lamp_hours": hours, "updated": _dt.datetime.now().isoformat()})
    except OSError:
        log.exception("could not save the lamp-hours counter")
