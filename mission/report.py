"""The run report: ``report.json`` and ``dose.png`` of the dose actually delivered.

The delivered dose is what the journal credited, stop by stop (lamp confirmed on,
robot at the stop, warm-up excluded), audited by the independent dense audit. Dose
delivered while driving between stops is reported as lamp-on time, never credited to
coverage.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from planning.planfile import write_json_atomic
from planning.audit import audit_dose
from planning.dose_render import render_dose_png
from planning.lamp import LampModel
from trees.progress import MissionProgress, StopStatus

log = logging.getLogger(__name__)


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
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Audit the delivered dose and write ``report.json`` (atomically) and ``dose.png``."""
    xy = np.array([[s.x_m, s.y_m] for s in progress.stops], dtype=np.float64).reshape(-1, 2)
    delivered = np.array([s.delivered_s for s in progress.stops], dtype=np.float64)
    t0 = time.perf_counter()
    audit = audit_dose(room, xy, delivered, lamp, spacing_m=audit_spacing_m)
    audit_s = time.perf_counter() - t0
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
        "stops": [
            {
                "x": s.x_m,
                "y": s.y_m,
                "planned_s": s.planned_s,
                "delivered_s": s.delivered_s,
                "status": s.status.value,
                **({"reason": s.reason} if s.reason else {}),
                **({"compensation": True} if s.compensation else {}),
            }
            for s in progress.stops
        ],
        "skipped_stops": [pos for pos, s in enumerate(progress.stops) if s.status is StopStatus.SKIPPED],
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
            "note": "dose delivered while driving is not credited",
        },
    }
    if extra:
        report.update(extra)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run_dir / "report.json", report, indent=1)
    try:
        render_dose_png(
            run_dir / "dose.png", room, audit, xy, delivered, lamp=lamp,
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
        + (f" (planned {report['planned_coverage_pct']:.2f} %)" if report["planned_coverage_pct"] is not None else ""),
        f"interruptions: {len(report['interruptions'])}; skipped stops: {len(report['skipped_stops'])}",
        f"lamp on {report['lamp_on_s']:.0f} s ({report['lamp_on_driving_s']:.0f} s while driving)",
        f"mission time {report['sim_time_s']:.0f} s in {report['wall_time_s']:.1f} s wall",
    ]
    return "\n".join(lines)

