"""The mission's plan: the config's room, planner and robot settings as a plan request,
and the plan itself: the saved one (``planner.plan``), the run directory's cached one
when its hash matches the inputs, or a new one (written to the run directory for the
next run, and taken as it would be read back)."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import shapely

from drivers.ros2.settings import MAP_PREFIX
from mission.config import MissionConfig
from mission.errors import ConfigError
from planning.dose.grids import GridTooLarge
from planning.dose.lamp import LampModel
from planning.dose.planner import PlanSettings
from planning.errors import InputError
from planning.maps.occupancy import OccupancyGrid
from planning.pipeline import PlanRequest, RoomSpec, load_room, make_plan, plan_hash
from planning.planfile import check_plan_room, plan_document, plan_from_document, read_plan, write_plan
from planning.route.planner import MotionLimits
from trees.context import MissionPlan

__all__ = ["PreparedPlan", "lamp_model", "plan_request", "prepare_plan"]

log = logging.getLogger(__name__)


def lamp_model(cfg: MissionConfig) -> LampModel:
    lamp = cfg.lamp
    return LampModel(
        power_w=lamp.power_w,
        height_m=lamp.height_m,
        dose_j_m2=lamp.dose_j_m2,
        shadow_radius_m=lamp.shadow_radius_m,
        robot_radius_m=cfg.robot.radius_m,
    )


def plan_request(cfg: MissionConfig) -> PlanRequest:
    room = cfg.room
    robot = cfg.robot
    planner = cfg.planner
    spec = RoomSpec(
        source=Path(room.source),
        seed_xy=None if room.seed is None else (room.seed[0], room.seed[1]),
        zone_path=None if room.zone is None else Path(room.zone),
        closing_radius_m=room.closing_m,
        tolerance_m=room.tolerance_m,
        simplify=room.simplify,
        min_area_m2=room.min_area_m2,
        avoid_unknown=room.avoid_unknown,
        robot_radius_m=robot.radius_m,
        grid=_ros2_map(cfg),
    )
    try:
        settings = PlanSettings(
            method=planner.method,
            eps_m=planner.eps_m,
            room_eps_m=planner.room_eps_m,
            lamp=lamp_model(cfg),
            walls=planner.walls,
            position_error_m=cfg.position_error_m,
            max_cell_dwell_s=planner.max_cell_dwell_s,
            max_grid_mib=planner.max_grid_mib,
        )
    except InputError as err:  # the config's name for the field, on one line
        raise ConfigError(err.reason, file=cfg.path, field=f"planner.{err.field}" if err.field else "[planner]",
                          **({"value": err.value} if err.has_value else {})) from err
    start = cfg.start.pose
    limits = MotionLimits(
        max_speed_mps=robot.max_speed_mps,
        max_accel_mps2=robot.max_accel_mps2,
        max_turn_rate_radps=robot.max_turn_rate_radps,
    )
    return PlanRequest(
        room=spec, settings=settings, start_xy=(start[0], start[1]), limits=limits,
        audit_spacing_m=planner.audit_spacing_m, audit_edge_levels=planner.audit_edge_levels,
    )


def _ros2_map(cfg: MissionConfig) -> OccupancyGrid | None:
    """``room.map = "ros2:TOPIC"``: the map server's map (None: the map is a file)."""
    source = cfg.room.map
    if source is None or not source.startswith(MAP_PREFIX):
        return None
    from mission.ros2 import fetch_room_grid

    return fetch_room_grid(cfg, source[len(MAP_PREFIX):])


@dataclass
class PreparedPlan:
    mission_plan: MissionPlan
    planned_coverage_pct: float | None
    region: shapely.Geometry
    source: str  # "saved", "cache" or "planned"


def prepare_plan(cfg: MissionConfig, run_dir: Path, *, log_note: Callable[[str], None] = log.info,
                 progress: Callable[[str, float], None] | None = None) -> PreparedPlan:
    """The mission's plan: the saved one (``planner.plan``), the run directory's cached
    one when its hash matches the inputs, or a new one (``progress`` gets the planner's
    stages, as for :func:`planning.pipeline.make_plan`)."""
    request = plan_request(cfg)
    loaded = load_room(request.room)
    start = request.start_xy
    if start is None:  # plan_request always sets it from start.pose
        raise RuntimeError("the plan request has no start position")
    digest = plan_hash(request, loaded.polygon, start)
    saved_path = cfg.planner.plan
    cache = run_dir / "plan" / "plan.json"
    source = "planned"
    saved = None
    if saved_path is not None:
        saved = read_plan(Path(saved_path))
        if saved.plan_hash != digest:
            raise ConfigError(
                f"was made for other inputs (plan hash {saved.plan_hash}, these inputs give {digest});"
                " re-plan with `uvc plan` or remove planner.plan",
                file=cfg.path, field="planner.plan", value=saved_path,
            )
        check_plan_room(saved, loaded.polygon)
        source = "saved"
    elif cache.exists():
        try:
            candidate = read_plan(cache)
        except InputError as err:
            log.warning("ignoring an unreadable cached plan: %s", err)
        else:
            try:
                check_plan_room(candidate, loaded.polygon)
            except InputError as err:
                log.warning("ignoring a cached plan made for another room: %s", err)
            else:
                if candidate.plan_hash == digest:
                    saved, source = candidate, "cache"
    if saved is None:
        log_note(f"planning {Path(request.room.source).name} ({request.settings.method}, "
                 f"eps {request.settings.eps_m} m, room cells {request.settings.room_eps_m} m)")
        try:
            result = make_plan(request, loaded=loaded, progress=progress)
        except GridTooLarge as err:  # told with the config's names
            raise err.renamed({k: f"planner.{k}" for k in ("eps_m", "room_eps_m")} | {"search_eps_m": "planner.eps_m"},
                              "planner.max_grid_mib", file=str(cfg.path)) from None
        except InputError as err:
            if err.file is None and err.field in ("start", "start_xy"):  # the config's start pose
                raise ConfigError(err.reason, file=cfg.path, field="start.pose", value=cfg.start.pose) from err
            raise
        document = plan_document(result)
        write_plan(cache.parent, result, document=document)
        saved = plan_from_document(document, cache)
    order = saved.order
    stops = saved.stops_xy[order] if len(order) else saved.stops_xy
    dwell = saved.dwell_s[order] if len(order) else saved.dwell_s
    plan = MissionPlan(
        plan_hash=saved.plan_hash,
        stops_xy=stops,
        dwell_s=dwell,
        legs=saved.legs,
        room=saved.room,
        reachable=saved.reachable,
        extra={"travel_s": float(saved.summary.get("travel_s") or 0.0), "summary": saved.summary},
        not_doseable=saved.not_doseable,
    )
    coverage = saved.summary.get("audited_coverage_pct")
    claimed = saved.summary.get("coverage_pct")
    planned = min(v for v in (coverage, claimed) if v is not None) if (coverage or claimed) is not None else None
    return PreparedPlan(plan, planned, saved.reachable, source)
