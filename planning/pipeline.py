"""From a map or room file to an audited plan with a route: the one pipeline that
``uvc map``, ``uvc plan`` and the mission runner share.

1. Room: a map_server YAML is loaded and its room extracted (seed / zone / largest
   region); a GeoJSON polygon is used as given.
   **What is planned on.** For a map room the plan's geometry is the *free region as
   scanned*: the exact pixel-edge outline of the selected free cells after closing,
   before simplification, with every non-free cell inside it a hole (specks included;
   unknown cells block sight as occupied ones do). The dose rows cover every free cell
   and sight is blocked by every non-free cell, so the guarantee holds on the floor as
   scanned. The simplified polygon (:attr:`LoadedRoom.outline`) is for display and
   fidelity only. A room given as a polygon is planned on as given.
2. Reachable region: the planning geometry eroded by the robot radius
   (:func:`planning.maps.extract.room_reachable`: for a map room every non-free cell lies
   outside it, so the erosion keeps the radius from each).
   Stops are planned only in the component the robot can drive to (the one holding
   the start; the largest without a start); other components are reported.
3. Dose plan (:mod:`planning.dose.planner`), stops with zero dwell dropped.
4. Route (:mod:`planning.route.planner`) from the start through the stops.
5. Independent audit (:mod:`planning.dose.audit`) of the plan's dose on the planning
   geometry (for a map room: every free cell, sight blocked by the scan's non-free
   cells), split into the cells some stop can dose (the rest, the plan's ``unseen``,
   reported by part) and, for a map room, the free cells outside the simplified outline.

``plan_hash`` identifies a plan by its inputs (room geometry, parameters, start): a
saved plan with the same hash is the same plan.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from planning.dose.audit import AuditResult, audit_dose, sample_room
from planning.dose.audit_edges import DEFAULT_EDGE_LEVELS
from planning.dose.coverage import CoverageBreakdown, coverage_breakdown
from planning.dose.planner import DosePlan, PlanSettings, plan_dose
from planning.dose.robust_audit import AsStoppedAudit, as_stopped_summary, audit_as_stopped
from planning.errors import GeometryError, InputError
from planning.maps.extract import Reachable, Room, extract_room, room_from_polygon, room_reachable
from planning.maps.loader import DEFAULT_MAX_PIXELS, load_map, load_room_geojson
from planning.maps.occupancy import OccupancyGrid
from planning.maps.rooms import RoomZone, room_by_label, room_for_seed, room_zones
from planning.route.planner import MotionLimits, Route, plan_route

log = logging.getLogger(__name__)

Progress = Callable[[str, float], None]

#: Stops with less dwell than this are dropped from a plan (LP round-off).
MIN_DWELL_S = 1e-6


@dataclass(frozen=True)
class RoomSpec:
    """Where the room comes from and how it is extracted."""

    source: Path
    seed_xy: tuple[float, float] | None = None
    zone_path: Path | None = None
    closing_radius_m: float = 0.1
    tolerance_m: float = 0.1
    simplify: str = "rectilinear"
    min_area_m2: float = 0.1
    avoid_unknown: bool = False
    robot_radius_m: float = 0.4
    max_pixels: int = DEFAULT_MAX_PIXELS
    #: The map already loaded (e.g. received from a map server, not read from ``source``).
    grid: OccupancyGrid | None = None
    #: with ``seed_xy`` (or ``room_label``), the room holding the seed (or so labelled): a rooms
    #: file (:mod:`planning.maps.rooms`) or ``"auto"`` (the map segmented with the defaults);
    #: None: the seed's whole free region
    rooms: str | None = None
    #: with ``rooms``: the room of this label (how a floor's rooms are planned one by one)
    room_label: str | None = None


@dataclass(frozen=True)
class LoadedRoom:
    room: Room
    reachable: Reachable  #: computed from :attr:`polygon`
    grid: OccupancyGrid | None

    @property
    def polygon(self) -> shapely.Polygon:
        """The geometry plans are made, audited and hashed on: for a map room the free
        cells' exact outline (every non-free cell a hole), for a polygon room the polygon."""
        return self.room.exact

    @property
    def outline(self) -> shapely.Polygon:
        """The simplified room polygon (display and fidelity; the same as
        :attr:`polygon` for a polygon room)."""
        return self.room.polygon

    @property
    def is_map(self) -> bool:
        """True when the room was extracted from a map (planned on its free cells)."""
        return self.grid is not None


def is_geojson(path: Path) -> bool:
    return path.suffix.lower() in (".geojson", ".json")


def load_room(spec: RoomSpec) -> LoadedRoom:
    source = Path(spec.source)
    if spec.rooms is not None and (
        (spec.seed_xy is None) == (spec.room_label is None) or spec.zone_path is not None or is_geojson(source)
    ):
        raise InputError("a rooms file needs a map and a seed or a room label (one), and no zone", field="rooms",
                         value=spec.rooms)
    if spec.room_label is not None and spec.rooms is None:
        raise InputError("a room label needs a rooms file", field="room_label", value=spec.room_label)
    if is_geojson(source):
        if spec.zone_path is not None:
            raise InputError("a zone applies to maps, not to a room polygon", field="--zone", value=str(spec.zone_path))
        polygon = load_room_geojson(source, seed_xy=spec.seed_xy)
        room = room_from_polygon(polygon, source=str(source))
        grid = None
    else:
        grid = spec.grid if spec.grid is not None else load_map(source, max_pixels=spec.max_pixels)
        zone = None
        if spec.zone_path is not None:
            zone = load_room_geojson(spec.zone_path)
        extract_kwargs = _extract_kwargs(spec)
        if spec.rooms is not None:
            zones, rooms_source = room_zones(grid, spec.rooms, spec.closing_radius_m)
            if spec.room_label is not None:
                return load_room_of_zones(spec, grid, zones, rooms_source)
            else:
                assert spec.seed_xy is not None  # checked above
                room = room_for_seed(grid, spec.seed_xy, zones, rooms_source=rooms_source, **extract_kwargs)
        else:
            room = extract_room(
                grid,
                seed_xy=spec.seed_xy,
                zone=zone,
                zone_file=None if spec.zone_path is None else str(spec.zone_path),
                **extract_kwargs,
            )
    reachable = room_reachable(room, robot_radius_m=spec.robot_radius_m, avoid_unknown=spec.avoid_unknown)
    return LoadedRoom(room=room, reachable=reachable, grid=grid)


def _extract_kwargs(spec: RoomSpec) -> dict[str, Any]:
    return {"closing_radius_m": spec.closing_radius_m, "min_area_m2": spec.min_area_m2, "simplify": spec.simplify,
            "tolerance_m": spec.tolerance_m}


def load_room_of_zones(spec: RoomSpec, grid: OccupancyGrid, zones: Sequence[RoomZone], rooms_source: str) -> LoadedRoom:
    """The room ``spec.room_label`` of ``zones`` (a rooms file's rooms, already read or
    segmented) on ``grid``, as :func:`load_room` loads it from ``spec.rooms``: the same
    geometry, so the same plan hash. How a floor's rooms are loaded without reading the
    rooms file (or segmenting the map) once per room."""
    if spec.room_label is None:
        raise InputError("a room of a rooms file is picked by its label", field="room_label", value=None)
    room = room_by_label(grid, spec.room_label, zones, rooms_source=rooms_source, **_extract_kwargs(spec))
    reachable = room_reachable(room, robot_radius_m=spec.robot_radius_m, avoid_unknown=spec.avoid_unknown)
    return LoadedRoom(room=room, reachable=reachable, grid=grid)


@dataclass(frozen=True)
class PlanRequest:
    room: RoomSpec
    settings: PlanSettings = field(default_factory=PlanSettings)
    start_xy: tuple[float, float] | None = None
    end_xy: tuple[float, float] | None = None
    closed: bool = False
    limits: MotionLimits = field(default_factory=MotionLimits)
    audit_spacing_m: float = 0.02
    #: times the audit cuts its cells along the dose edge in four (:mod:`planning.dose.audit_edges`)
    audit_edge_levels: int = DEFAULT_EDGE_LEVELS
    audit: bool = True
    route: bool = True
    #: also audit the plan for a robot stopping anywhere within its position error
    #: (:mod:`planning.dose.robust_audit`; 1 + 32 poses per stop, so ~30x the audit's time)
    as_stopped_audit: bool = False


@dataclass(frozen=True, eq=False)
class PlanResult:
    request: PlanRequest
    loaded: LoadedRoom
    region: shapely.Polygon  # the reachable component stops are planned in
    other_components: list[shapely.Polygon]  # reachable parts the robot cannot drive to
    start_xy: tuple[float, float]
    start_is_default: bool
    dose: DosePlan
    stops_xy: np.ndarray  # stops with positive dwell (plan order, not visiting order)
    dwell_s: np.ndarray
    route: Route | None
    audit: AuditResult | None
    plan_hash: str
    timings_s: dict[str, float]
    #: the audit split by doseable cells and (map rooms) cells outside the outline
    breakdown: CoverageBreakdown | None = None
    #: the audit as stopped anywhere within the position error, and its doseable cells
    as_stopped: AsStoppedAudit | None = None
    as_stopped_breakdown: CoverageBreakdown | None = None

    @property
    def total_dwell_s(self) -> float:
        return float(self.dwell_s.sum())

    @property
    def visiting_order(self) -> list[int]:
        return list(range(len(self.stops_xy))) if self.route is None else list(self.route.order)


def _component_for(reachable: Reachable, start_xy: tuple[float, float] | None) -> tuple[shapely.Polygon, bool]:
    """The reachable component holding the start (or the largest); and whether the start
    is a default."""
    if start_xy is None:
        return reachable.components[0], True
    point = shapely.Point(start_xy)
    for comp in reachable.components:
        if comp.buffer(1e-6).covers(point):
            return comp, False
    near = min(reachable.components, key=lambda c: c.distance(point))
    raise InputError(
        f"is not in the reachable region (the nearest reachable point is {near.distance(point):.2f} m away)",
        field="start",
        value=list(start_xy),
    )


def plan_hash(request: PlanRequest, room: shapely.Polygon, start_xy: tuple[float, float]) -> str:
    """A digest of everything the plan depends on."""
    h = hashlib.sha256()
    h.update(shapely.to_wkb(shapely.set_precision(room, 1e-6), output_dimension=2))
    params = {
        # the memory cap refuses settings, it never changes a plan: not part of the digest
        "settings": {k: (asdict(v) if hasattr(v, "__dataclass_fields__") else v)
                     for k, v in asdict(request.settings).items() if k != "max_grid_mib"},
        "robot_radius_m": request.room.robot_radius_m,
        "avoid_unknown": request.room.avoid_unknown,
        "start": [round(start_xy[0], 6), round(start_xy[1], 6)],
        "end": None if request.end_xy is None else [round(v, 6) for v in request.end_xy],
        "closed": request.closed,
        "limits": asdict(request.limits),
        "route": request.route,
    }
    h.update(json.dumps(params, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def plan_identity(
    request: PlanRequest, loaded: LoadedRoom
) -> tuple[shapely.Polygon, tuple[float, float], bool, str]:
    """What :func:`make_plan` plans in, before it plans: the reachable component, the
    start (given, or the component's representative point), whether that start is a
    default, and the plan's :func:`plan_hash`. A saved plan of this hash is this plan
    (how a floor plan knows a room's plan is already made)."""
    region, start_default = _component_for(loaded.reachable, request.start_xy)
    start_xy = request.start_xy
    if start_xy is None:
        p = region.representative_point()
        start_xy = (float(p.x), float(p.y))
    return region, start_xy, start_default, plan_hash(request, loaded.polygon, start_xy)


def make_plan(request: PlanRequest, *, progress: Progress | None = None,
              loaded: LoadedRoom | None = None) -> PlanResult:
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if loaded is None:
        if progress is not None:
            progress("room", 0.0)
        loaded = load_room(request.room)
        if progress is not None:
            progress("room", 1.0)
    timings["room_s"] = time.perf_counter() - t0
    region, start_xy, start_default, digest = plan_identity(request, loaded)
    others = [c for c in loaded.reachable.components if c is not region]

    t1 = time.perf_counter()
    dose = plan_dose(loaded.polygon, region, request.settings, progress=progress)
    timings["dose_s"] = time.perf_counter() - t1
    keep = np.asarray(dose.dwell_s) > MIN_DWELL_S
    stops = np.asarray(dose.stops_xy, dtype=np.float64)[keep]
    dwell = np.asarray(dose.dwell_s, dtype=np.float64)[keep]
    if dose.is_bound:
        timings["total_s"] = time.perf_counter() - t0
        return PlanResult(request, loaded, region, others, start_xy, start_default, dose, stops, dwell,
                          None, None, digest, timings)
    if len(stops) == 0:
        raise GeometryError("the plan has no stop with positive dwell (nothing to dose)")

    route = None
    if request.route:
        t2 = time.perf_counter()
        if progress is not None:
            progress("route", 0.0)
        route = plan_route(region, stops, start_xy, end_xy=request.end_xy, closed=request.closed,
                           limits=request.limits)
        timings["route_s"] = time.perf_counter() - t2
        if progress is not None:
            progress("route", 1.0)

    audit = None
    breakdown = None
    as_stopped = None
    as_breakdown = None
    if request.audit:
        t3 = time.perf_counter()
        if progress is not None:
            progress("audit", 0.0)
        samples = sample_room(loaded.polygon, request.audit_spacing_m)
        audit = audit_dose(loaded.polygon, stops, dwell, request.settings.lamp, spacing_m=request.audit_spacing_m,
                           samples=samples, edge_levels=request.audit_edge_levels)
        unseen = dose.unseen if isinstance(dose.unseen, (shapely.Polygon, shapely.MultiPolygon)) else None
        breakdown = coverage_breakdown(
            audit, not_doseable=unseen, outline=loaded.outline if loaded.is_map else None, reachable=region
        )
        timings["audit_s"] = time.perf_counter() - t3
        delta = float(dose.stats.get("position_error_m", 0.0))
        if request.as_stopped_audit and delta > 0:
            t4 = time.perf_counter()
            as_stopped = audit_as_stopped(loaded.polygon, stops, dwell, request.settings.lamp, position_error_m=delta,
                                          spacing_m=request.audit_spacing_m, samples=samples,
                                          edge_levels=request.audit_edge_levels)
            as_breakdown = coverage_breakdown(as_stopped.audit, not_doseable=unseen)
            timings["as_stopped_audit_s"] = time.perf_counter() - t4
        if progress is not None:
            progress("audit", 1.0)
    timings["total_s"] = time.perf_counter() - t0
    return PlanResult(request, loaded, region, others, start_xy, start_default, dose, stops, dwell,
                      route, audit, digest, timings, breakdown, as_stopped, as_breakdown)


def summary(result: PlanResult) -> dict[str, Any]:
    """The ``summary`` object of plan.json."""
    d = result.dose
    out: dict[str, Any] = {
        "method": d.method,
        "eps_m": d.eps_m,
        "room_eps_m": d.room_eps_m,
        "dwell_s": result.total_dwell_s if not d.is_bound else d.total_dwell_s,
        "stops": int(len(result.stops_xy)),
        "coverage_pct": d.claimed_coverage_pct,
        "audited_coverage_pct": None if result.audit is None else result.audit.coverage_pct,
        "audit_min_dose_ratio": None if result.audit is None else result.audit.min_ratio,
        "audit_spacing_m": None if result.audit is None else result.audit.spacing_m,
        "audit_edge_levels": None if result.audit is None else result.audit.edge_levels,
        "audit_finest_spacing_m": None if result.audit is None else result.audit.finest_spacing_m,
        "unreachable_pct": d.unseen_pct,
        "lower_bound_s": d.lower_bound_s,
        "search_eps_m": search_eps_m(result),
        "open_room": bool(result.dose.stats.get("open_room", False)),
        "open_lattice_m": result.dose.stats.get("open_lattice_m"),
        "ring_spacing_m": result.dose.stats.get("ring_spacing_m"),
        "is_bound": d.is_bound,
        "solve_s": d.solve_s,
        "room_area_m2": float(result.loaded.polygon.area),
        "reachable_area_m2": float(result.region.area),
        "room_kind": "map" if result.loaded.is_map else "polygon",
        "outline_area_m2": float(result.loaded.outline.area) if result.loaded.is_map else None,
        "position_error_m": position_error_used_m(result),
        "position_error_requested_m": float(result.request.settings.position_error_m),
    }
    out.update(audit_summary(result))
    if result.route is not None:
        out["travel_s"] = result.route.travel_s
        out["route_length_m"] = result.route.length_m
        out["mission_s"] = result.total_dwell_s + result.route.travel_s
    if result.other_components:
        out["unreachable_components_m2"] = [float(c.area) for c in result.other_components]
    if "edge_claimed_m2" in d.stats:
        # sub-cells at the edge of the not-doseable floor the plan doses (planning.dose.edge)
        out["edge_claimed_m2"] = d.stats["edge_claimed_m2"]
    dearest = d.stats.get("dearest_cells")
    if dearest:
        out["dearest_cells"] = dearest
    if "max_cell_dwell_s" in d.stats:
        # cells no single stop could dose within the limit, not dosed anyway: not claimed
        st = d.stats
        out["max_cell_dwell_s"] = st["max_cell_dwell_s"]
        out["left_out_area_m2"] = st["costly_area_m2"] - st["costly_dosed_anyway_m2"]
        out["left_out_parts"] = st["costly_parts"]
    return out


#: Not-doseable parts listed in plan.json (largest first; the count gives them all).
NOT_DOSEABLE_PARTS_LISTED = 20


def audit_summary(result: PlanResult) -> dict[str, Any]:
    """The map-mode and doseable-cell figures of the summary (None without an audit).

    ``audited_free_coverage_pct``: for a map room the audit over every free cell of the
    selected region, sight blocked by the scan's non-free cells (the plan's own
    geometry, so the same figure as ``audited_coverage_pct``); None for a polygon room.
    ``audited_doseable_coverage_pct``: the audit over the cells some candidate stop
    can dose (the room minus the plan's ``unseen``); ``not_doseable_*``: that rest,
    with its parts (area, centroid, distance to the reachable region), largest first.
    ``free_outside_outline_*``: the free cells outside the simplified outline and the
    share of them the audit finds dosed (map rooms).
    """
    a, b = result.audit, result.breakdown
    is_map = result.loaded.is_map
    out: dict[str, Any] = {
        "audited_free_coverage_pct": a.coverage_pct if a is not None and is_map else None,
        "audited_doseable_coverage_pct": None if b is None else b.doseable_coverage_pct,
        "doseable_area_m2": None if b is None else b.doseable_area_m2,
        "not_doseable_area_m2": None if b is None else b.not_doseable_area_m2,
        "not_doseable_part_count": None if b is None else len(b.not_doseable_parts),
        "not_doseable_parts": (
            None if b is None else [p.to_json() for p in b.not_doseable_parts[:NOT_DOSEABLE_PARTS_LISTED]]
        ),
        "free_outside_outline_m2": None if b is None else b.outside_outline_area_m2,
        "free_outside_outline_audited_pct": None if b is None else b.outside_outline_coverage_pct,
    }
    ab = result.as_stopped_breakdown
    out.update(as_stopped_summary(result.as_stopped, is_map=is_map,
                                  doseable_coverage_pct=None if ab is None else ab.doseable_coverage_pct))
    return out


def position_error_used_m(result: PlanResult) -> float:
    """The position error the planner made its stops robust to (``stats``; 0 for the
    methods that plan for exact stops)."""
    return float(result.dose.stats.get("position_error_m", 0.0))


def search_eps_m(result: PlanResult) -> float | None:
    """Spacing of the lattice the plan searched for better stops (None if it did not: not
    pessimistic, or no pass ran, as in an open room whose search budget was nil)."""
    if result.dose.method != "pessimistic" or result.dose.stats.get("search_passes", 1) == 0:
        return None
    return result.request.settings.search_spacing_m


def finite_or_none(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)
