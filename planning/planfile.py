"""Plan files: ``plan.json``, ``waypoints.csv``, ``route.png`` and ``dose.png``.

``plan.json`` (format ``uvc-plan/1``)::

    {"format": "uvc-plan/1", "plan_hash": "...",
     "parameters": {... every planning parameter, units in the names ...},
     "room": GeoJSON Polygon (map metres): the geometry planned and audited on (for a map
             room its free cells' exact outline, every non-free cell a hole),
     "outline": the simplified room polygon (map rooms only; display and fidelity),
     "reachable": GeoJSON (the component planned in),
     "waypoints": [{"x": .., "y": .., "dwell_s": ..}, ...],     # plan order
     "summary": {"method", "eps_m", "room_eps_m", "dwell_s", "coverage_pct" (claimed),
                 "audited_coverage_pct", "audited_free_coverage_pct" (map rooms, else null),
                 "audited_doseable_coverage_pct", "not_doseable_area_m2", "not_doseable_parts",
                 "free_outside_outline_m2", "unreachable_pct", "lower_bound_s", "solve_s",
                 "position_error_m", ...},
     "route": {"start": [x, y], "order": [indices into waypoints], "legs": [{"path": [[x, y]..],
               "length_m"}, ...], "length_m", "travel_s", ...}}

``waypoints.csv``: header ``x,y,time,orient``, one row per stop in visiting order
(``time`` the dwell in seconds, the robot's format in the paper; ``orient`` the heading
on arrival in radians).
"""

from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import mapping, shape
from shapely.geometry.base import BaseGeometry

from planning.atomicfile import write_json_atomic
from planning.dose.render import render_dose_png
from planning.errors import InputError
from planning.pipeline import PlanResult, finite_or_none, summary
from planning.route.planner import render_route_png

log = logging.getLogger(__name__)

FORMAT = "uvc-plan/1"


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return finite_or_none(value)
    if isinstance(value, Path):
        return str(value)
    return value


def plan_document(result: PlanResult) -> dict[str, Any]:
    req = result.request
    settings = asdict(req.settings)
    params = {
        "source": str(req.room.source),
        "seed_xy": req.room.seed_xy,
        "zone": None if req.room.zone_path is None else str(req.room.zone_path),
        "closing_radius_m": req.room.closing_radius_m,
        "tolerance_m": req.room.tolerance_m,
        "simplify": req.room.simplify,
        "robot_radius_m": req.room.robot_radius_m,
        "avoid_unknown": req.room.avoid_unknown,
        **{k: v for k, v in settings.items() if k != "lamp"},
        **{f"lamp_{k}": v for k, v in settings["lamp"].items()},
        "audit_spacing_m": req.audit_spacing_m,
        "start_xy": list(result.start_xy),
        "start_is_default": result.start_is_default,
        "end_xy": None if req.end_xy is None else list(req.end_xy),
        "closed": req.closed,
        **{f"motion_{k}": v for k, v in asdict(req.limits).items()},
    }
    doc: dict[str, Any] = {
        "format": FORMAT,
        "plan_hash": result.plan_hash,
        "parameters": params,
        "room": mapping(result.loaded.polygon),
        "outline": mapping(result.loaded.outline) if result.loaded.is_map else None,
        "reachable": mapping(result.region),
        # the room the plan does not dose (no candidate stop can): not part of its claim
        "not_doseable": _not_doseable(result),
        "waypoints": [
            {"x": float(x), "y": float(y), "dwell_s": float(t)}
            for (x, y), t in zip(result.stops_xy, result.dwell_s, strict=True)
        ],
        "summary": summary(result),
        "timings_s": result.timings_s,
    }
    if result.route is not None:
        doc["route"] = result.route.to_json()
    cleaned: dict[str, Any] = _clean(doc)
    return cleaned


def write_waypoints_csv(path: Path, result: PlanResult) -> None:
    order = result.visiting_order
    headings = result.route.arrival_heading_rad if result.route is not None else [0.0] * len(order)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "time", "orient"])
        for k, i in enumerate(order):
            x, y = result.stops_xy[i]
            w.writerow([f"{x:.4f}", f"{y:.4f}", f"{result.dwell_s[i]:.2f}", f"{headings[k]:.4f}"])


#: Files :func:`write_plan` may write besides ``plan.json``.
PLAN_FILES: tuple[str, ...] = ("waypoints.csv", "dose.png", "route.png")


def write_plan(out_dir: Path, result: PlanResult) -> dict[str, Path]:
    """Write the plan's files into ``out_dir``; returns their paths by name.

    Files of :data:`PLAN_FILES` this plan does not have (a bound has no waypoints, an
    unaudited plan no dose.png) are removed if an earlier plan left them in ``out_dir``,
    so that every file there belongs to the plan in ``plan.json``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = _write_files(out_dir, result)
    for name in PLAN_FILES:
        stale = out_dir / name
        if stale not in paths.values() and stale.exists():
            log.info("removing %s (not part of this plan)", stale)
            stale.unlink()
    return paths


def _write_files(out_dir: Path, result: PlanResult) -> dict[str, Path]:
    paths = {
        "plan": out_dir / "plan.json",
        "waypoints": out_dir / "waypoints.csv",
    }
    write_json_atomic(paths["plan"], plan_document(result), indent=1)
    if result.dose.is_bound:
        return {"plan": paths["plan"]}
    write_waypoints_csv(paths["waypoints"], result)
    if result.audit is not None:
        paths["dose"] = out_dir / "dose.png"
        unseen = result.dose.unseen
        render_dose_png(
            paths["dose"], result.loaded.polygon, result.audit, result.stops_xy, result.dwell_s,
            lamp=result.request.settings.lamp,
            unreachable=(
                unseen if isinstance(unseen, (shapely.Polygon, shapely.MultiPolygon)) and not unseen.is_empty else None
            ),
            title=f"{result.dose.method}: {result.total_dwell_s:,.0f} s, audited {result.audit.coverage_pct:.2f} %"
                  + (" of the free cells" if result.loaded.is_map else ""),
            outline=result.loaded.outline if result.loaded.is_map else None,
            beyond_outline=_beyond(result),
        )
    if result.route is not None:
        paths["route"] = out_dir / "route.png"
        render_route_png(paths["route"], result.region, result.route, title=f"{result.dose.method} plan")
    return paths


def _not_doseable(result: PlanResult) -> dict[str, Any] | None:
    unseen = result.dose.unseen
    parts = [g for g in shapely.get_parts(unseen) if isinstance(g, shapely.Polygon) and not g.is_empty]
    return mapping(shapely.MultiPolygon(parts)) if parts else None


def _beyond(result: PlanResult) -> tuple[float, float | None] | None:
    b = result.breakdown
    if b is None or b.outside_outline_area_m2 is None:
        return None
    return (b.outside_outline_area_m2, b.outside_outline_coverage_pct)


@dataclass(frozen=True)
class SavedPlan:
    """A plan read back from ``plan.json``."""

    path: Path
    plan_hash: str
    room: shapely.Polygon
    reachable: BaseGeometry
    stops_xy: np.ndarray
    dwell_s: np.ndarray
    order: list[int]
    legs: list[np.ndarray]
    summary: dict[str, Any]
    parameters: dict[str, Any]
    #: a map room's simplified outline (display only), None for a polygon room
    outline: shapely.Polygon | None = None
    #: the room the plan does not dose (not claimed); None: none, or a plan from before
    not_doseable: BaseGeometry | None = None


#: A stop may lie this far outside the reachable region or the room (float noise).
STOP_TOLERANCE_M = 1e-6
#: A saved room differing from the mission's by more than this area is another room.
ROOM_MATCH_M2 = 1e-6


def _number(
    value: Any, path: Path, field: str, *, minimum: float | None = None, what: str = "a finite number"
) -> float:
    """``value`` as a finite float (at least ``minimum``), else a one-line InputError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"must be {what}", file=path, field=field, value=value)
    if minimum is not None and value < minimum:
        raise InputError(f"must be {what}", file=path, field=field, value=value)
    return float(value)


_G = TypeVar("_G", bound=BaseGeometry)


def _geometry(doc: dict[str, Any], key: str, path: Path, kinds: tuple[type[_G], ...]) -> _G:
    raw = doc.get(key)
    if not isinstance(raw, dict):
        raise InputError("must be a GeoJSON geometry", file=path, field=key, value=raw)
    try:
        geom = shape(raw)
    except Exception as err:  # shapely raises many kinds for a malformed GeoJSON
        raise InputError(f"is not a readable GeoJSON geometry ({type(err).__name__}: {err})", file=path,
                         field=key, value=raw.get("type")) from err
    names = " or ".join(k.__name__ for k in kinds)
    if not isinstance(geom, kinds) or geom.is_empty:
        raise InputError(f"must be a non-empty {names}", file=path, field=key, value=geom.geom_type)
    coords = shapely.get_coordinates(geom)
    if not np.isfinite(coords).all():
        raise InputError("has a coordinate that is not a finite number", file=path, field=key, value=geom.geom_type)
    if not geom.is_valid:
        raise InputError(f"is not a valid {geom.geom_type} ({shapely.is_valid_reason(geom)})", file=path, field=key,
                         value=geom.geom_type)
    return geom


def read_plan(path: Path) -> SavedPlan:
    """Read ``plan.json`` back and validate it in full: a plan's hash covers the inputs
    it was made from, not its contents, so an edited or damaged file must not reach the
    robot. Every problem is an :class:`InputError` naming the file, the field and the
    value: the room and reachable region valid geometries; every waypoint's ``x``, ``y``
    finite and inside the reachable region and the room, its ``dwell_s`` finite and
    non-negative; the route's order a permutation of the waypoints, one finite leg per
    stop; the summary figures the mission reads finite."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("no such file", file=path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"not a readable plan: {err}", file=path) from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(
            f"not a {FORMAT} plan", file=path, field="format",
            value=doc.get("format") if isinstance(doc, dict) else None
        )
    plan_hash = doc.get("plan_hash")
    if not isinstance(plan_hash, str) or not plan_hash:
        raise InputError("must be the plan's hash (a string)", file=path, field="plan_hash", value=plan_hash)
    room = _geometry(doc, "room", path, (shapely.Polygon,))
    reachable = _geometry(doc, "reachable", path, (shapely.Polygon, shapely.MultiPolygon))
    outline = None
    if doc.get("outline") is not None:
        outline = _geometry(doc, "outline", path, (shapely.Polygon,))
    not_doseable = None
    if doc.get("not_doseable") is not None:
        not_doseable = _geometry(doc, "not_doseable", path, (shapely.Polygon, shapely.MultiPolygon))

    stops, dwell = _waypoints(doc, path, room, reachable)
    order, legs = _route(doc, path, len(stops))
    summary, parameters = _summary_and_parameters(doc, path)
    return SavedPlan(path, plan_hash, room, reachable, stops, dwell, order, legs,
                     dict(summary), dict(parameters), outline, not_doseable)


def _waypoints(
    doc: dict[str, Any], path: Path, room: shapely.Polygon, reachable: BaseGeometry
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The waypoints' ``(x, y)`` and dwell, each checked (finite, inside the reachable
    region and the room; dwell non-negative)."""
    waypoints = doc.get("waypoints")
    if not isinstance(waypoints, list):
        raise InputError("must be a list of {x, y, dwell_s}", file=path, field="waypoints", value=waypoints)
    rows = []
    for k, w in enumerate(waypoints):
        if not isinstance(w, dict):
            raise InputError("must be an object {x, y, dwell_s}", file=path, field=f"waypoints[{k}]", value=w)
        for key in ("x", "y", "dwell_s"):
            if key not in w:
                raise InputError("is missing", file=path, field=f"waypoints[{k}].{key}")
        rows.append((
            _number(w["x"], path, f"waypoints[{k}].x", what="a finite number (metres)"),
            _number(w["y"], path, f"waypoints[{k}].y", what="a finite number (metres)"),
            _number(w["dwell_s"], path, f"waypoints[{k}].dwell_s", minimum=0.0,
                    what="a finite, non-negative number of seconds"),
        ))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 3)
    stops, dwell = arr[:, :2].copy(), arr[:, 2].copy()
    if len(stops):
        points = cast(NDArray[np.object_], shapely.points(stops))  # (n, 2) in, n points out
        for geom, what in ((reachable, "reachable region"), (room, "room")):
            far = shapely.distance(geom, points) > STOP_TOLERANCE_M
            if far.any():
                k = int(np.flatnonzero(far)[0])
                away = float(shapely.distance(geom, points[k]))
                raise InputError(
                    f"lies outside the plan's {what} ({away:.3f} m from it)"
                    + (f"; {int(far.sum())} waypoints do" if far.sum() > 1 else ""),
                    file=path, field=f"waypoints[{k}]", value=[float(stops[k, 0]), float(stops[k, 1])],
                )
    return stops, dwell


def _route(doc: dict[str, Any], path: Path, n_stops: int) -> tuple[list[int], list[np.ndarray]]:
    """The route's order (a permutation of the ``n_stops`` waypoints; in file order when
    there is no route) and its legs' paths (one finite polyline per stop)."""
    route = doc.get("route")
    order: list[int] = list(range(n_stops))
    legs: list[np.ndarray] = []
    if route is not None:
        if not isinstance(route, dict):
            raise InputError("must be an object", file=path, field="route", value=route)
        raw_order = route.get("order")
        if not isinstance(raw_order, list) or any(isinstance(k, bool) or not isinstance(k, int) for k in raw_order):
            raise InputError("must be a list of waypoint indices", file=path, field="route.order", value=raw_order)
        if sorted(raw_order) != list(range(n_stops)):
            raise InputError(f"must list each of the {n_stops} waypoints once", file=path, field="route.order",
                             value=raw_order)
        order = list(raw_order)
        raw_legs = route.get("legs")
        if not isinstance(raw_legs, list) or len(raw_legs) != len(order):
            raise InputError(f"must be one leg per stop ({len(order)})", file=path, field="route.legs",
                             value=len(raw_legs) if isinstance(raw_legs, list) else raw_legs)
        for k, leg in enumerate(raw_legs):
            try:
                xy = np.asarray(leg["path"], dtype=np.float64).reshape(-1, 2)
            except (KeyError, TypeError, ValueError) as err:
                raise InputError(f"must be a list of [x, y] ({type(err).__name__})", file=path,
                                 field=f"route.legs[{k}].path") from err
            if not len(xy) or not np.isfinite(xy).all():
                raise InputError("must be a non-empty list of finite [x, y]", file=path, field=f"route.legs[{k}].path")
            legs.append(xy)
    return order, legs


def _summary_and_parameters(doc: dict[str, Any], path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The summary (the figures a mission reads finite and non-negative) and parameters."""
    summary = doc.get("summary", {})
    if not isinstance(summary, dict):
        raise InputError("must be an object", file=path, field="summary", value=summary)
    for key in ("coverage_pct", "audited_coverage_pct", "travel_s"):  # the figures a mission reads
        value = summary.get(key)
        if value is not None:
            _number(value, path, f"summary.{key}", minimum=0.0, what="a finite, non-negative number")
    parameters = doc.get("parameters", {})
    if not isinstance(parameters, dict):
        raise InputError("must be an object", file=path, field="parameters", value=parameters)
    return summary, parameters


def check_plan_room(saved: SavedPlan, room: BaseGeometry) -> None:
    """The saved plan was made on ``room`` (the mission's room as loaded now), else an
    :class:`InputError` naming the plan file and by how much the rooms differ."""
    a = shapely.set_precision(saved.room, 1e-6)
    b = shapely.set_precision(room, 1e-6)
    if shapely.to_wkb(a) == shapely.to_wkb(b):
        return
    differ = float(shapely.symmetric_difference(a, b).area)
    if differ > ROOM_MATCH_M2:
        raise InputError(
            f"is not the mission's room (they differ by {differ:.3g} m^2); re-plan with `uvc plan`",
            file=saved.path, field="room", value=f"{saved.room.area:.3f} m^2",
        )
