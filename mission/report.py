"""The run report: ``report.json`` and ``dose.png`` of the dose actually delivered.

The delivered dose is what the journal credited, stop by stop (lamp confirmed on,
robot at the stop, warm-up excluded), audited by the independent dense audit *at the
poses where it was delivered*: each stop's dwell is split over its journalled dwell
poses (:meth:`trees.progress.StopProgress.dwell_poses`), each pose credited for the
time spent there. A pose outside the room (a localisation fault) is credited nothing.
Each stop in the report keeps its planned ``x``, ``y`` and lists its ``poses``
(``x``, ``y``, ``yaw``, ``dwell_s``); a stop that dwelt farther than
``position_error_m`` from its planned point is flagged ``outside_disc``. The audit at
the planned points is reported beside it (``audit.at_planned_coverage_pct``). Dose
delivered while driving between stops is reported as lamp-on time, never credited to
coverage.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.atomicfile import write_json_atomic
from planning.dose.audit import DOSE_REL_TOL, MIN_RATIO_AREA_M2, AuditResult, audit_dose, sample_room
from planning.dose.audit_edges import DEFAULT_EDGE_LEVELS
from planning.dose.lamp import LampModel
from planning.dose.render import render_dose_png
from planning.errors import InputError
from trees.progress import MissionProgress, Outcome, StopStatus

log = logging.getLogger(__name__)


#: A dwell pose must be this far inside the room to be audited (the audit refuses
#: points on a wall; a pose there is a localisation fault).
POSE_INSIDE_M = 1e-3
#: Under-dosed parts listed one by one in the report (the rest are summed).
MAX_PARTS = 20

CAUSE_UNREACHABLE = "unreachable"
CAUSE_INTERRUPTED = "interrupted"
CAUSE_OUTSIDE_DISC = "outside disc"
CAUSE_NOT_DOSEABLE = "not doseable"
CAUSE_AS_DRIVEN = "as driven"
#: What each cause means, for the report's reader.
CAUSE_TEXT = {
    CAUSE_UNREACHABLE: "stops that would have dosed it were skipped (unreachable)",
    CAUSE_INTERRUPTED: "the mission ended before the dwell that would have dosed it",
    CAUSE_OUTSIDE_DISC: "stops that would have dosed it dwelt outside their disc",
    CAUSE_NOT_DOSEABLE: "the plan itself does not dose it (no stop position can)",
    CAUSE_AS_DRIVEN: "short at the poses where the robot really dwelt",
}


@dataclass(frozen=True)
class DwellPoints:
    """Every stop's dwell poses, flattened: where the dose was delivered."""

    xy: NDArray[np.float64]  # (n, 2)
    dwell_s: NDArray[np.float64]  # (n,)
    stop: NDArray[np.int64]  # (n,) visit position of each pose's stop
    #: poses outside the room (credited nothing): (visit position, x, y, dwell_s)
    outside_room: list[tuple[int, float, float, float]]


def dwell_points(progress: MissionProgress, room: shapely.Polygon) -> DwellPoints:
    """The delivered dwell at the poses where it was delivered (see the module doc)."""
    rows = [(pos, p.x_m, p.y_m, p.dwell_s) for pos, s in enumerate(progress.stops) for p in s.dwell_poses()]
    arr = np.array([r[1:] for r in rows], dtype=np.float64).reshape(-1, 3)
    owner = np.array([r[0] for r in rows], dtype=np.int64)
    inside = shapely.contains_xy(room, arr[:, 0], arr[:, 1])
    if inside.any():
        far = shapely.distance(room.boundary, shapely.points(arr[inside, :2])) >= POSE_INSIDE_M
        inside[np.flatnonzero(inside)[~far]] = False
    out = [(int(owner[k]), float(arr[k, 0]), float(arr[k, 1]), float(arr[k, 2])) for k in np.flatnonzero(~inside)]
    for pos, x, y, t in out:
        log.warning("stop %d: %.1f s of dwell at (%.3f, %.3f), outside the room: credited nothing", pos, t, x, y)
    return DwellPoints(xy=arr[inside, :2], dwell_s=arr[inside, 2], stop=owner[inside], outside_room=out)


def _fault_dose(room: shapely.Polygon, progress: MissionProgress, positions: list[int], dwell_s: list[float],
                lamp: LampModel, samples: Any, spacing_m: float) -> NDArray[np.float64] | None:
    """Dose at every audit sample from ``dwell_s`` at the planned points of the stops at
    ``positions`` (what they would have given); None when there is none."""
    keep = [(pos, t) for pos, t in zip(positions, dwell_s, strict=True) if t > 0]
    if not keep:
        return None
    xy = np.array([[progress.stops[pos].x_m, progress.stops[pos].y_m] for pos, _ in keep], dtype=np.float64)
    try:
        return audit_dose(room, xy, np.array([t for _, t in keep]), lamp, spacing_m=spacing_m,
                          samples=samples).dose_j_m2
    except InputError as err:  # a planned point the audit refuses: that cause is not told apart
        log.warning("cannot attribute under-dosed area to %d stop(s): %s", len(keep), err)
        return None


def under_dosed_breakdown(room: shapely.Polygon, progress: MissionProgress, audit: Any, at_planned: Any,
                          samples: Any, lamp: LampModel, outside: list[int], outcome: str,
                          not_doseable: BaseGeometry | None = None) -> dict[str, Any]:
    """What the delivered dose left under-dosed, and why: the under-dosed audit samples
    split into connected parts (area, centroid, bounding box, least dose ratio), each
    sample given the cause whose missing dose reaches it, in this order: stops skipped
    (unreachable), dwell never delivered (the mission ended first), stops dwelt outside
    their disc; else, when its sample cell meets the region the plan said it does not
    dose (``not_doseable``, from plan.json: never claimed), or when the dwell delivered
    at the planned points leaves it short too, the plan itself does not dose it (not
    doseable); else it is short at the as-driven dwell poses. The compensation pass's own
    account (its budget and what it left) is in the report beside this (``compensation``)."""
    threshold = audit.threshold_j_m2
    ratio = audit.dose_j_m2 / threshold
    area = audit.sample_area_m2
    # numerical slivers of clipped cells (their point sits on a wall) are left out, as
    # the audit's minimum leaves them out
    under = np.flatnonzero((ratio < 1.0 - DOSE_REL_TOL) & (area >= MIN_RATIO_AREA_M2))
    out: dict[str, Any] = {"area_m2": float(area[under].sum()), "min_dose_ratio": audit.min_ratio,
                           "causes": {}, "parts": []}
    if under.size == 0:
        return out
    spacing = audit.spacing_m
    stops = progress.stops
    skipped = [pos for pos, st in enumerate(stops) if st.status is StopStatus.SKIPPED]
    unfinished = [pos for pos, st in enumerate(stops)
                  if st.status in (StopStatus.PENDING, StopStatus.ACTIVE) and st.remaining_s > 0]
    cause = np.full(under.size, CAUSE_AS_DRIVEN, dtype=object)
    decided = np.zeros(under.size, dtype=bool)
    for name, positions, dwell in (
        (CAUSE_UNREACHABLE, skipped, [stops[p].planned_s for p in skipped]),
        (CAUSE_INTERRUPTED, unfinished, [stops[p].remaining_s for p in unfinished]),
        (CAUSE_OUTSIDE_DISC, outside, [stops[p].planned_s for p in outside]),
    ):
        dose = _fault_dose(room, progress, positions, dwell, lamp, samples, spacing)
        if dose is None:
            continue
        hit = ~decided & (dose[under] > 0)
        cause[hit] = name
        decided |= hit
    if not_doseable is not None and not not_doseable.is_empty:
        near = not_doseable.buffer(spacing * math.sqrt(0.5))  # the sample's cell meets it
        xy = audit.samples_xy[under]
        hit = ~decided & shapely.intersects_xy(near, xy[:, 0], xy[:, 1])
        cause[hit] = CAUSE_NOT_DOSEABLE
        decided |= hit
    if at_planned is not None:
        hit = ~decided & (at_planned.dose_j_m2[under] < threshold * (1.0 - DOSE_REL_TOL))
        cause[hit] = CAUSE_NOT_DOSEABLE
        decided |= hit
    for name in CAUSE_TEXT:
        got = float(area[under][cause == name].sum())
        if got > 0:
            out["causes"][name] = {"area_m2": got, "why": CAUSE_TEXT[name]}
    if CAUSE_UNREACHABLE in out["causes"]:
        reasons = sorted({stops[p].reason for p in skipped if stops[p].reason})
        out["causes"][CAUSE_UNREACHABLE]["stops"] = skipped
        out["causes"][CAUSE_UNREACHABLE]["reasons"] = reasons[:5]
    if CAUSE_INTERRUPTED in out["causes"]:
        out["causes"][CAUSE_INTERRUPTED]["stops"] = unfinished
        out["causes"][CAUSE_INTERRUPTED]["outcome"] = outcome
    _add_parts(out, audit, under, cause)
    return out


def _where(part: dict[str, Any]) -> str:
    return f"{part['area_m2']:.3f} m^2 at ({part['x']:.2f}, {part['y']:.2f})"


def honest_outcome(not_dosed: dict[str, Any]) -> str:
    """The outcome of a mission that ran to its end but left floor under-dosed: never a
    plain ``complete``. When the plan itself could not dose what is short (it said so
    when planned: ``not_doseable_parts``), the mission did all it could:
    ``complete except not doseable: ...`` (exit 0); else ``partial: ...`` (exit 10)."""
    causes = not_dosed["causes"]
    total = not_dosed["area_m2"]
    parts = not_dosed["parts"]
    largest = f"; largest {_where(parts[0])}" if parts else ""
    n = len(parts) + int(not_dosed.get("more_parts", 0))
    if set(causes) == {CAUSE_NOT_DOSEABLE}:
        return Outcome.COMPLETE_EXCEPT_NOT_DOSEABLE.text(f"{total:.3f} m^2 in {n} part(s) no stop can dose{largest}")
    by_area = sorted(causes.items(), key=lambda kv: -kv[1]["area_m2"])
    why = ", ".join(f"{name} {c['area_m2']:.3f} m^2" for name, c in by_area)
    return Outcome.PARTIAL.text(f"{total:.3f} m^2 under-dosed in {n} part(s) ({why}){largest}")


def write_report(
    run_dir: Path,
    progress: MissionProgress,
    *,
    room: shapely.Polygon,
    lamp: LampModel,
    planned_coverage_pct: float | None,
    sim_time_s: float,
    wall_time_s: float,
    audit_spacing_m: float = 0.02,
    audit_edge_levels: int = DEFAULT_EDGE_LEVELS,
    position_error_m: float | None = None,
    not_doseable: BaseGeometry | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Audit the delivered dose at the dwell poses (refined ``audit_edge_levels`` times
    along the dose edge, :mod:`planning.dose.audit_edges`) and write ``report.json``
    (atomically) and ``dose.png``. ``position_error_m``: the radius of each stop's disc
    (None: no stop is flagged)."""
    planned_xy = np.array([[s.x_m, s.y_m] for s in progress.stops], dtype=np.float64).reshape(-1, 2)
    delivered = np.array([s.delivered_s for s in progress.stops], dtype=np.float64)
    points = dwell_points(progress, room)
    t0 = time.perf_counter()
    audit = audit_dose(room, points.xy, points.dwell_s, lamp, spacing_m=audit_spacing_m,
                       samples=sample_room(room, audit_spacing_m), edge_levels=audit_edge_levels)
    samples = audit.samples  # refined along the dose edge: every other dose below at these points
    audit_s = time.perf_counter() - t0
    try:
        at_planned: Any = audit_dose(room, planned_xy, delivered, lamp, spacing_m=audit_spacing_m, samples=samples)
    except InputError as err:  # a planned point the audit refuses: the as-driven audit stands
        log.warning("no audit at the planned points: %s", err)
        at_planned = None
    outside = [] if position_error_m is None else progress.outside_disc(position_error_m)
    outcome = progress.outcome or Outcome.INTERRUPTED.text()
    not_dosed = under_dosed_breakdown(room, progress, audit, at_planned, samples, lamp, outside, outcome, not_doseable)
    if Outcome.of(outcome) is Outcome.COMPLETE and not_dosed["area_m2"] > 0:
        outcome = honest_outcome(not_dosed)
    report: dict[str, Any] = {
        "run_id": progress.run_id,
        "plan_hash": progress.plan_hash,
        "outcome": outcome,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "room": shapely.geometry.mapping(room),
        "position_error_m": position_error_m,
        "stops": _stop_entries(progress, outside),
        "skipped_stops": [pos for pos, s in enumerate(progress.stops) if s.status is StopStatus.SKIPPED],
        "outside_disc_stops": outside,
        "interruptions": [i.to_json() for i in progress.interruptions],
        "planned_dwell_s": progress.planned_total_s,
        "delivered_dwell_s": progress.delivered_total_s,
        "lamp_on_s": progress.lamp_on_s,
        "lamp_on_driving_s": progress.lamp_on_driving_s,
        "lamp_warmup_s": progress.warmup_s_total,
        "resumed": progress.resumed,
        "planned_coverage_pct": planned_coverage_pct,
        "not_dosed": not_dosed,
        "compensation": progress.compensation_summary,
        "audit": _audit_entry(audit, audit_s, points, at_planned),
    }
    if extra:
        report.update(extra)
    report["warnings"] = report_warnings(report)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run_dir / "report.json", report, indent=1)
    try:
        render_dose_png(
            run_dir / "dose.png", room, audit, points.xy, points.dwell_s, lamp=lamp,
            title=f"delivered dose - {outcome}",
        )
    except Exception:  # the image is a convenience; the report stands without it
        log.exception("could not render dose.png")
    return report


def _add_parts(out: dict[str, Any], audit: Any, under: NDArray[np.intp], cause: NDArray[np.object_]) -> None:
    """``out["parts"]``: the under-dosed geometry's pieces, largest first (at most
    :data:`MAX_PARTS`; ``more_parts`` counts the rest), each under-dosed sample given to
    the nearest piece, with its area, centroid, bounding box, least dose ratio and causes."""
    area = audit.sample_area_m2
    ratio = audit.dose_j_m2 / audit.threshold_j_m2
    parts = shapely.get_parts(audit.under_dosed)
    parts = parts[(shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)] if len(parts) else parts
    if len(parts) == 0:
        return
    owner = shapely.STRtree(parts).query_nearest(shapely.points(audit.samples_xy[under]), return_distance=False)[1]
    part_area = np.bincount(owner, weights=area[under], minlength=len(parts))
    centres = shapely.get_coordinates(shapely.centroid(parts))
    bounds = shapely.bounds(parts)
    order = np.argsort(-part_area, kind="stable")
    for k in order[:MAX_PARTS]:
        mine = owner == k
        if not mine.any():
            continue
        by_cause: dict[str, float] = {}
        for name in CAUSE_TEXT:
            got = float(area[under][mine & (cause == name)].sum())
            if got > 0:
                by_cause[name] = got
        out["parts"].append({
            "area_m2": float(part_area[k]), "x": float(centres[k, 0]), "y": float(centres[k, 1]),
            "bbox": [float(v) for v in bounds[k]], "min_dose_ratio": float(ratio[under][mine].min()),
            "causes": sorted(by_cause, key=lambda c: -by_cause[c]),
        })
    if len(order) > MAX_PARTS:
        out["more_parts"] = int(len(order) - MAX_PARTS)
        out["more_parts_area_m2"] = float(part_area[order[MAX_PARTS:]].sum())


def _stop_entries(progress: MissionProgress, outside: list[int]) -> list[dict[str, Any]]:
    """The report's ``stops``: planned and delivered, with the dwell poses."""
    return [
        {
            "x": s.x_m,
            "y": s.y_m,
            "planned_s": s.planned_s,
            "delivered_s": s.delivered_s,
            "status": s.status.value,
            "poses": [p.to_json() for p in s.dwell_poses()],
            "max_offset_m": s.max_offset_m(),
            "outside_disc": pos in outside,
            **({"reason": s.reason} if s.reason else {}),
            **({"compensation": True} if s.compensation else {}),
        }
        for pos, s in enumerate(progress.stops)
    ]


def _audit_entry(audit: AuditResult, audit_s: float, points: DwellPoints,
                 at_planned: AuditResult | None) -> dict[str, Any]:
    """The report's ``audit``: the delivered dose audited at the dwell poses (and, for
    comparison, at the planned points)."""
    under = audit.under_dosed
    return {
        "spacing_m": audit.spacing_m,
        "edge_levels": audit.edge_levels,
        "finest_spacing_m": audit.finest_spacing_m,
        "audited_coverage_pct": audit.coverage_pct,
        "min_dose_ratio": audit.min_ratio,
        "p1_dose_ratio": audit.p1_ratio,
        "under_dosed_area_m2": audit.under_dosed_area_m2,
        "under_dosed": shapely.geometry.mapping(under) if not under.is_empty else None,
        "audit_s": audit_s,
        "at": "dwell poses",
        "dwell_poses": int(len(points.xy)),
        "poses_outside_room": [
            {"stop": pos, "x": x, "y": y, "dwell_s": t} for pos, x, y, t in points.outside_room
        ],
        "at_planned_coverage_pct": None if at_planned is None else at_planned.coverage_pct,
        "at_planned_min_dose_ratio": None if at_planned is None else at_planned.min_ratio,
        "note": "audited at the journalled dwell poses; dose delivered while driving is not credited",
    }


def report_warnings(report: dict[str, Any]) -> list[str]:
    """One line per thing the reader must not miss (printed by the summary)."""
    out = []
    scenario = report.get("scenario") or {}
    for ev in scenario.get("unfired", []):
        out.append(f"scenario {ev['what']} never took effect: {ev['why']}")
    return out


def report_summary(report: dict[str, Any]) -> str:
    a = report["audit"]
    lines = [
        f"outcome: {report['outcome']}",
        f"delivered dwell: {report['delivered_dwell_s']:.0f} s of {report['planned_dwell_s']:.0f} s planned",
        f"audited coverage of the delivered dose: {a['audited_coverage_pct']:.2f} %"
        + (f" (planned {report['planned_coverage_pct']:.2f} %)" if report["planned_coverage_pct"] is not None else "")
        + ", at the dwell poses"
        + (f" ({a['at_planned_coverage_pct']:.2f} % at the planned points)"
           if a["at_planned_coverage_pct"] is not None else ""),
        f"interruptions: {len(report['interruptions'])}; skipped stops: {len(report['skipped_stops'])};"
        f" stops dwelt outside their {report['position_error_m'] or 0:g} m disc: {len(report['outside_disc_stops'])}",
        f"lamp on {report['lamp_on_s']:.0f} s ({report['lamp_on_driving_s']:.0f} s while driving)",
        f"mission time {report['sim_time_s']:.0f} s in {report['wall_time_s']:.1f} s wall",
    ]
    nd = report.get("not_dosed") or {}
    if nd.get("area_m2"):
        lines.append(f"not dosed: {nd['area_m2']:.3f} m^2 (least dose ratio {nd['min_dose_ratio']:.2f}):"
                     + "; ".join(f" {name} {c['area_m2']:.3f} m^2 ({c['why']})" for name, c in nd["causes"].items()))
        for part in nd["parts"][:5]:
            x0, y0, x1, y1 = part["bbox"]
            lines.append(f"  {_where(part)}, x {x0:.2f}..{x1:.2f}, y {y0:.2f}..{y1:.2f}: {', '.join(part['causes'])}")
        more = len(nd["parts"]) - 5 + int(nd.get("more_parts", 0))
        if more > 0:
            lines.append(f"  and {more} smaller part(s) (report.json: not_dosed)")
    comp = report.get("compensation")
    if comp and comp.get("left"):
        left = sum(p["area_m2"] for p in comp["left"])
        budget = comp.get("budget_s")
        lines.append(f"compensation: {comp['extra_s']:.0f} s extra covered {comp['covered_m2']:.3f} m^2 of"
                     f" {comp['short_m2']:.3f} m^2; {left:.3f} m^2 left"
                     + (f" (budget {budget:.0f} s: {comp['budget_from']}; covering all would take"
                        f" {comp['needed_s']:.0f} s)" if budget is not None else ""))
    lines.extend(f"warning: {w}" for w in report.get("warnings", []))
    return "\n".join(lines)

