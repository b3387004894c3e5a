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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from planning.planfile import write_json_atomic
from planning.audit import audit_dose, sample_room
from planning.dose_render import render_dose_png
from planning.errors import InputError
from planning.lamp import LampModel
from trees.progress import MissionProgress, StopStatus

log = logging.getLogger(__name__)


#: A dwell pose must be this far inside the room to be audited (the audit refuses
#: points on a wall; a pose there is a localisation fault).
POSE_INSIDE_M = 1e-3


@dataclass(frozen=True)
class DwellPoints:
    """Every stop's dwell poses, flattened: where the dose was delivered."""

    xy: NDArray[np.float64]  # (n, 2)
    dwell_s: NDArray[np.float64]  # (n,)
    stop: NDArray[np.int64]  # (n,) visit position of each pose's stop
    #: poses outside the room (credited nothing): (visit position, x, y, dwell_s)
    outside_room: list[tuple[int, float, float, float]]


def dwell_points(progress: MissionProgress, room: shapely.Geometry) -> DwellPoints:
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
    position_error_m: float | None = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Audit the delivered dose at the dwell poses and write ``report.json``
    (atomically) and ``dose.png``. ``position_error_m``: the radius of each stop's disc
    (None: no stop is flagged)."""
    planned_xy = np.array([[s.x_m, s.y_m] for s in progress.stops], dtype=np.float64).reshape(-1, 2)
    delivered = np.array([s.delivered_s for s in progress.stops], dtype=np.float64)
    points = dwell_points(progress, room)
    t0 = time.perf_counter()
    samples = sample_room(room, audit_spacing_m)
    audit = audit_dose(room, points.xy, points.dwell_s, lamp, spacing_m=audit_spacing_m, samples=samples)
    audit_s = time.perf_counter() - t0
    try:
        at_planned: Any = audit_dose(room, planned_xy, delivered, lamp, spacing_m=audit_spacing_m, samples=samples)
    except InputError as err:  # a planned point the audit refuses: the as-driven audit stands
        log.warning("no audit at the planned points: %s", err)
        at_planned = None
    outside = [] if position_error_m is None else progress.outside_disc(position_error_m)
    outcome = progress.outcome or "interrupted"
    if (
        outcome == "complete"
        and planned_coverage_pct is not None
        and audit.coverage_pct < planned_coverage_pct - 0.2
    ):
        outcome = (
            f"partial: delivered dose covers {audit.coverage_pct:.2f} % of the floor,"
            f" less than the planned {planned_coverage_pct:.2f} %"
        )
    under = audit.under_dosed
    report: dict[str, Any] = {
        "run_id": progress.run_id,
        "plan_hash": progress.plan_hash,
        "outcome": outcome,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "room": shapely.geometry.mapping(room),
        "position_error_m": position_error_m,
        "stops": [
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
        ],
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
        "audit": {
            "spacing_m": audit.spacing_m,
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
        },
    }
    if extra:
        report.update(extra)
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


def report_summary(report: dict[str, Any]) -> str:
    a = report["audit"]
    lines = [
        f"outcome: {report['outcome']}",
        f"delivered dwell: {report['delivered_dwell_s']:.0f} s of {report['planned_dwell_s']:.0f} s planned",
        f"audited coverage of the delivered dose: {a['audited_coverage_pct']:.2f} %"
        + (f" (planned {report['planned_coverage_pct']:.2f} %)" if report["planned_coverage_pct"] is not None else "")
        + ", at the dwell poses"
        + (f" ({a['at_planned_coverage_pct']:.2f} % at the planned points)" if a["at_planned_coverage_pct"] is not None else ""),
        f"interruptions: {len(report['interruptions'])}; skipped stops: {len(report['skipped_stops'])};"
        f" stops dwelt outside their {report['position_error_m'] or 0:g} m disc: {len(report['outside_disc_stops'])}",
        f"lamp on {report['lamp_on_s']:.0f} s ({report['lamp_on_driving_s']:.0f} s while driving)",
        f"mission time {report['sim_time_s']:.0f} s in {report['wall_time_s']:.1f} s wall",
    ]
    return "\n".join(lines)

