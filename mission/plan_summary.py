"""What ``uvc plan`` prints: the summary of a plan (one ``label  value`` line each) and the
``--compare`` table of methods side by side, with what robustness costs in dwell."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planning.dose.robust_audit import as_stopped_text
from planning.pipeline import PlanResult, summary

log = logging.getLogger(__name__)

#: Not-doseable parts named in the printed summary (plan.json lists more).
NOT_DOSEABLE_SHOWN = 3
#: Dearest cells (by their share of the dwell, from the LP duals) shown in the summary.
DEAREST_SHOWN_SHARE = 0.10


def _fmt(value: float | None, spec: str, unit: str = "") -> str:
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{spec}}{unit}"


def _hours(seconds: float) -> str:
    return f"{seconds:,.0f} s ({seconds / 3600:.1f} h)"


def _method_text(s: dict[str, Any]) -> str:
    if s["method"] == "naive":
        return "naive (one stop, dwell until its farthest visible point has the dose)"
    searched = "" if s.get("search_eps_m") is None else f", searched every {s['search_eps_m']:g} m"
    if s.get("open_room"):
        return (f"{s['method']} (open room: stops every {s['open_lattice_m']:g} m and every {s['ring_spacing_m']:g} m"
                f" along the reachable boundary{searched}, room cells {s['room_eps_m']:g} m)")
    return f"{s['method']} (stops every {s['eps_m']:g} m{searched}, room cells {s['room_eps_m']:g} m)"


def summary_lines(result: PlanResult) -> list[str]:
    """The summary ``uvc plan`` prints (one ``label  value`` per line)."""
    s = summary(result)
    room = result.loaded.room
    if result.loaded.is_map:
        room_text = (f"{room.selection}: free cells {s['room_area_m2']:.2f} m^2 (simplified outline"
                     f" {s['outline_area_m2']:.2f} m^2), reachable {s['reachable_area_m2']:.2f} m^2")
    else:
        room_text = f"{room.selection}: {s['room_area_m2']:.2f} m^2, reachable {s['reachable_area_m2']:.2f} m^2"
    rows: list[tuple[str, str]] = [
        ("room", room_text),
        ("method", _method_text(s)),
    ]
    if result.dose.is_bound:
        rows.append(("lower bound", f"{_hours(s['dwell_s'])} of dwell: a bound no plan can beat, not a plan"))
        rows.append(("constrained", f"{s['coverage_pct']:.2f} % of the room"))
    else:
        start = result.start_xy
        rows += [
            ("start", f"({start[0]:.3f}, {start[1]:.3f})" + (" (default)" if result.start_is_default else "")),
            ("stops", f"{s['stops']}"),
            ("dwell", _hours(s["dwell_s"])),
            ("position error", _position_error_text(s)),
            ("claimed coverage", f"{s['coverage_pct']:.2f} %" + (" of the free cells" if result.loaded.is_map else "")),
        ]
        rows += audit_rows(result, s)
    rows.append(("unreachable", f"{s['unreachable_pct']:.2f} % of the room no stop can dose"))
    rows += _left_rows(s)
    wall_pct = result.dose.stats.get("wall_coverage_pct")
    if isinstance(wall_pct, (int, float)):
        rows.append(("walls", f"{wall_pct:.2f} % of the wall length can be dosed (lowest points)"))
    if not result.dose.is_bound and s.get("lower_bound_s") is not None:
        rows.append(("lower bound", _hours(s["lower_bound_s"])))
    if result.route is not None:
        r = result.route
        rows.append(("route", f"{r.length_m:.2f} m, {r.travel_s:,.0f} s travel"))
        rows.append(("mission", f"{_hours(s['mission_s'])} (dwell + travel)"))
        if r.unreachable:
            rows.append(("not visited", f"{len(r.unreachable)} stop(s) no path reaches from the start"))
    if result.other_components:
        areas = ", ".join(f"{a:.2f}" for a in s["unreachable_components_m2"])
        rows.append(
            ("cut off", f"{len(result.other_components)} reachable part(s) the robot cannot drive to ({areas} m^2)")
        )
    rows.append(("solve", f"{s['solve_s']:.2f} s (total {result.timings_s.get('total_s', math.nan):.2f} s)"))
    rows.append(("plan hash", result.plan_hash))
    width = max(len(k) for k, _ in rows)
    return [f"{k:<{width}}  {v}" for k, v in rows]


def audit_rows(result: PlanResult, s: dict[str, Any]) -> list[tuple[str, str]]:
    """The audit's rows of the summary (a plan's, not a bound's)."""
    rows: list[tuple[str, str]] = []
    if result.audit is not None:
        a = result.audit
        rows.append((
            "audited coverage",
            f"{a.coverage_pct:.2f} %" + (" of the free cells, sight blocked by the scan's occupied and unknown"
                                         " cells" if result.loaded.is_map else "")
            + f" (min dose ratio {a.min_ratio:.3f}, 1st percentile {a.p1_ratio:.3f},"
            f" {100 * a.spacing_m:g} cm samples"
            + (f", {1000 * a.finest_spacing_m:g} mm along the dose edge"
               if a.finest_spacing_m is not None and a.finest_spacing_m < a.spacing_m else "") + ")",
        ))
        if s["audited_doseable_coverage_pct"] is not None:
            rows.append((
                "doseable cells",
                f"{s['audited_doseable_coverage_pct']:.3f} % audited of the {s['doseable_area_m2']:.2f} m^2"
                " some stop can dose",
            ))
        if s.get("audited_as_stopped_coverage_pct") is not None:
            rows.append(("as stopped", as_stopped_text(s)))
        if s["free_outside_outline_audited_pct"] is not None:
            rows.append((
                "beyond outline",
                f"{s['free_outside_outline_m2']:.2f} m^2 of free cells outside the simplified outline,"
                f" {s['free_outside_outline_audited_pct']:.2f} % of them dosed",
            ))
        elif s["free_outside_outline_m2"] is not None:
            rows.append(("beyond outline", "none: the simplified outline holds every free cell"))
    else:
        rows.append(("audited coverage", "- (--no-audit)"))
    return rows


def _left_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    """What the plan does not dose: the rows of the summary on the parts not doseable, left
    out and the dearest cells."""
    rows: list[tuple[str, str]] = []
    if s.get("not_doseable_part_count"):
        parts = s["not_doseable_parts"][:NOT_DOSEABLE_SHOWN]
        where = ", ".join(
            f"{p['area_m2']:.2f} m^2 at ({p['x']:.2f}, {p['y']:.2f})" for p in parts
        )
        more = s["not_doseable_part_count"] - len(parts)
        rows.append((
            "not doseable",
            f"{s['not_doseable_area_m2']:.2f} m^2 in {s['not_doseable_part_count']} part(s); largest {where}"
            + (f" and {more} more (plan.json)" if more > 0 else ""),
        ))
    if s.get("left_out_area_m2"):
        parts = s["left_out_parts"][:NOT_DOSEABLE_SHOWN]
        where = ", ".join(f"{p['area_m2']:.3f} m^2 at ({p['x']:.2f}, {p['y']:.2f})" for p in parts)
        rows.append((
            "left out",
            f"{s['left_out_area_m2']:.3f} m^2 no single stop could dose within {s['max_cell_dwell_s']:g} s"
            f" (--max-cell-dwell-s), not claimed; largest {where}",
        ))
    elif "max_cell_dwell_s" in s:
        rows.append(("left out", f"none: every cell is dosed within {s['max_cell_dwell_s']:g} s from some stop"))
    for cell in s.get("dearest_cells", []):
        if cell["dwell_share"] < DEAREST_SHOWN_SHARE:
            break
        what = f"{1e4 * cell['area_m2']:.1f} cm^2" if cell["kind"] == "floor" else "wall piece"
        rows.append((
            "dearest cell",
            f"({cell['x']:.3f}, {cell['y']:.3f}), {what}: {100 * cell['dwell_share']:.0f} % of the dwell"
            f" ({_hours(cell['dwell_s'])}, by the LP duals); dosed whole from {cell['stops_seeing']}"
            f" of {cell['candidate_stops']} candidate stops",
        ))
    return rows


def _position_error_text(s: dict[str, Any]) -> str:
    used, asked = s.get("position_error_m"), s["position_error_requested_m"]
    if used == 0 and asked > 0:
        return f"{asked:g} m requested; the {s['method']} method plans for exact stops (points)"
    if used == 0:
        return "0 m: the dose holds for a robot that stops exactly on each stop"
    return f"{used:g} m: the dose holds wherever the robot stands within it of each stop"


@dataclass
class CompareRow:
    method: str
    result: PlanResult | None
    error: str | None = None


def compare_lines(rows: Sequence[CompareRow]) -> list[str]:
    """The ``--compare`` table: one row per plan, its position error and ratio to the
    lower bound; then what robustness to the position error costs in dwell."""
    bound = next(
        (r.result.dose.total_dwell_s for r in rows if r.result is not None and r.result.dose.is_bound), None
    )
    bound_delta = next(
        (summary(r.result)["position_error_m"] for r in rows if r.result is not None and r.result.dose.is_bound), None
    )
    head = ("method", "delta m", "stops", "dwell s", "mission s", "claimed %", "audited %", "solve s", "/ bound")
    table: list[tuple[str, ...]] = [head]
    notes: list[str] = []
    for row in rows:
        if row.result is None:
            table.append((row.method, "-", "-", "-", "-", "-", "-", "-", "-"))
            notes.append(f"{row.method}: failed: {row.error}")
            continue
        s = summary(row.result)
        # a bound holds for plans made for the same position error only
        ratio = None if not bound or s["position_error_m"] != bound_delta else s["dwell_s"] / bound
        table.append((
            row.method,
            _fmt(s["position_error_m"], "g"),
            "-" if row.result.dose.is_bound else str(s["stops"]),
            _fmt(s["dwell_s"], ",.0f"),
            _fmt(s.get("mission_s"), ",.0f"),
            _fmt(s["coverage_pct"], ".2f"),
            _fmt(s["audited_coverage_pct"], ".2f"),
            _fmt(s["solve_s"], ".2f"),
            _fmt(ratio, ".3f"),
        ))
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    lines = [
        "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
        for r in table
    ]
    if bound is None:
        notes.append("no lower bound: the ratio column is empty")
    notes.extend(robustness_notes(rows))
    return lines + notes


def robustness_notes(rows: Sequence[CompareRow]) -> list[str]:
    """What the pessimistic plan's robustness to its position error costs against the
    same plan at position error 0 (the ``delta=0`` row)."""
    by = {r.method: r.result for r in rows}
    robust, point = by.get("pessimistic"), by.get("delta=0")
    if robust is None or point is None:
        return []
    delta = robust.request.settings.position_error_m
    extra_s = robust.total_dwell_s - point.total_dwell_s
    share = 100.0 * extra_s / point.total_dwell_s if point.total_dwell_s > 0 else math.nan
    return [f"robustness: position error {delta:g} m costs {extra_s:,.0f} s of dwell over delta = 0"
            f" ({_fmt(share, '+.1f', ' %')})"]
