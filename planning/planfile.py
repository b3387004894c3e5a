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
import os
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import mapping, shape

from planning.dose_render import render_dose_png
from planning.errors import InputError
from planning.pipeline import PlanResult, finite_or_none, summary
from planning.route import render_route_png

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
        "waypoints": [
            {"x": float(x), "y": float(y), "dwell_s": float(t)} for (x, y), t in zip(result.stops_xy, result.dwell_s)
        ],
        "summary": summary(result),
        "timings_s": result.timings_s,
    }
    if result.route is not None:
        doc["route"] = result.route.to_json()
    return _clean(doc)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json_atomic(path: Path, doc: dict[str, Any], *, indent: int | None = None) -> None:
    """Write ``doc`` as JSON so that ``path`` is always complete: a temporary file
    (unique per process and thread) is fsync'd and renamed over it, then the folder is
    fsync'd. ``indent`` for files people read (the C encoder is used without it)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write(json.dumps(doc, indent=indent))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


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
            unreachable=unseen if isinstance(unseen, (shapely.Polygon, shapely.MultiPolygon)) and not unseen.is_empty else None,
            title=f"{result.dose.method}: {result.total_dwell_s:,.0f} s, audited {result.audit.coverage_pct:.2f} %"
                  + (" of the free cells" if result.loaded.is_map else ""),
            outline=result.loaded.outline if result.loaded.is_map else None,
            beyond_outline=_beyond(result),
        )
    if result.route is not None:
        paths["route"] = out_dir / "route.png"
        render_route_png(paths["route"], result.region, result.route)
    return paths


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
    reachable: shapely.Geometry
    stops_xy: np.ndarray
    dwell_s: np.ndarray
    order: list[int]
    legs: list[np.ndarray]
    summary: dict[str, Any]
    parameters: dict[str, Any]
    #: a map room's simplified outline (display only), None for a polygon room
    outline: shapely.Polygon | None = None


def read_plan(path: Path) -> SavedPlan:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("no such file", file=path) from None
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"not a readable plan: {err}", file=path) from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"not a {FORMAT} plan", file=path, field="format", value=doc.get("format") if isinstance(doc, dict) else None)
    try:
        room = shape(doc["room"])
        reachable = shape(doc["reachable"])
        stops = np.array([[w["x"], w["y"]] for w in doc["waypoints"]], dtype=np.float64).reshape(-1, 2)
        dwell = np.array([w["dwell_s"] for w in doc["waypoints"]], dtype=np.float64)
        route = doc.get("route")
        order = list(range(len(stops))) if route is None else [int(k) for k in route["order"]]
        legs = [] if route is None else [np.asarray(leg["path"], dtype=np.float64).reshape(-1, 2) for leg in route["legs"]]
        outline = None if doc.get("outline") is None else shape(doc["outline"])
    except (KeyError, TypeError, ValueError) as err:
        raise InputError(f"malformed plan: {type(err).__name__}: {err}", file=path) from err
    if not room.is_valid or len(order) != len(legs) and route is not None:
        raise InputError("malformed plan: invalid room or route", file=path)
    if outline is not None and not (isinstance(outline, shapely.Polygon) and outline.is_valid):
        raise InputError("malformed plan: the outline is not a valid Polygon", file=path, field="outline")
    return SavedPlan(Path(path), str(doc.get("plan_hash", "")), room, reachable, stops, dwell, order, legs,
                     dict(doc.get("summary", {})), dict(doc.get("parameters", {})), outline)
