"""Map rooms planned on their free cells: the acceptance table of issue 12, part 2.

For each scanned room (``hri_lab``, ``tenbenham``: GMapping scans, largest region) and
noisy synthetic rooms (``sim_fixtures.synthetic.noisy_room``, selected by the seed in
the room), the default plan through :func:`planning.pipeline.make_plan` (planned on
the free cells' exact outline, every non-free cell a hole) and its map-mode audit:

* ``claim %``: the plan's guaranteed share of the free cells;
* ``free %``: ``audited_free_coverage_pct``, the independent audit over every free
  cell of the region, sight blocked by the scan's non-free cells (2 cm samples,
  refined twice along the dose edge: :mod:`planning.dose.audit_edges`;
  ``--audit-spacing-m``, ``--audit-edge-levels``);
* ``doseable %``: the audit over the free cells some candidate stop can dose;
* ``stopped %`` / ``st.dose %``: the as-stopped audit (:mod:`planning.dose.robust_audit`:
  the robot anywhere within the position error of each stop, worst of 33 poses per stop)
  over the free cells and over the doseable ones; ``--no-as-stopped`` skips it (it takes
  ~30x the point audit's time); ``gap``: ``stopped %`` minus ``claim %`` (the claim's
  margin below the robot as it really stops);
* ``not doseable``: the rest (m^2 and % of the free area) and its largest part;
* ``beyond``: free cells outside the simplified outline (m^2) and the share dosed;
* ``plan s``: the dose planner's time; ``total s``: room, plan, route and audit.

``--outline`` adds, for comparison, the plan made on the simplified outline (today's
construction before this change: rows on the outline, specks filled) audited on the
same free cells. ``--position-error-m`` (default 0.15 m, the default of ``uvc plan`` and
of a mission: arrival tolerance 0.1 m + localisation error 0.05 m) is passed to the planner.

``--max-cell-dwell-s S`` leaves out the cells no single stop could dose within S seconds
(``planner.max_cell_dwell_s``); ``left out`` then gives their area, not claimed.

    python benchmarks/bench_mapmode.py [--noisy 101,202,303] [--outline] [--position-error-m 0.15]
                                       [--max-cell-dwell-s 7200] [--rooms hri_lab,tenbenham]
                                       [--audit-spacing-m 0.01] [--audit-edge-levels 2]
                                       [--no-as-stopped]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planning.dose.audit import audit_dose  # noqa: E402
from planning.dose.audit_edges import DEFAULT_EDGE_LEVELS  # noqa: E402
from planning.dose.coverage import coverage_breakdown  # noqa: E402
from planning.dose.planner import PlanSettings, plan_dose  # noqa: E402
from planning.maps.extract import reachable_region  # noqa: E402
from planning.pipeline import PlanRequest, RoomSpec, load_room, make_plan, summary  # noqa: E402
from sim_fixtures import synthetic  # noqa: E402

MAPS = REPO / "sim_fixtures" / "maps"


def cases(folder: Path, noisy: list[int]) -> list[tuple[str, RoomSpec]]:
    out = [(name, RoomSpec(source=MAPS / f"{name}.yaml")) for name in ("hri_lab", "tenbenham")]
    for seed in noisy:
        m = synthetic.noisy_room(seed)
        out.append((f"noisy_room {seed}", RoomSpec(source=m.write(folder, f"noisy_{seed}"), seed_xy=m.seeds_xy[0])))
    return out


def outline_row(spec: RoomSpec, settings: PlanSettings, not_doseable: shapely.Geometry) -> str:
    """The plan on the simplified outline, audited on the free cells (doseable: those
    the free-cell plan can dose)."""
    loaded = load_room(spec)
    outline = loaded.outline
    reach = reachable_region(outline, loaded.grid, robot_radius_m=spec.robot_radius_m)
    t0 = time.perf_counter()
    plan = plan_dose(outline, reach.components[0], settings)
    plan_s = time.perf_counter() - t0
    keep = plan.dwell_s > 1e-6
    stops = plan.stops_xy[keep]
    inside = shapely.contains_xy(loaded.polygon, stops[:, 0], stops[:, 1])
    audit = audit_dose(loaded.polygon, stops[inside], plan.dwell_s[keep][inside], settings.lamp)
    b = coverage_breakdown(audit, not_doseable=not_doseable)
    return (f"  outline plan: dwell {plan.total_dwell_s:,.0f} s, claim {plan.claimed_coverage_pct:.2f} % of the"
            f" outline; on the free cells audited {audit.coverage_pct:.2f} %, doseable {b.doseable_coverage_pct:.3f} %"
            f" ({int((~inside).sum())} stop(s) off the free cells dropped), plan {plan_s:.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--noisy", default="101,202,303", help="noisy synthetic room seeds (comma-separated)")
    ap.add_argument("--outline", action="store_true", help="also plan on the simplified outline (comparison)")
    ap.add_argument("--position-error-m", type=float, default=0.15)
    ap.add_argument("--max-cell-dwell-s", type=float, default=None)
    ap.add_argument("--rooms", default=None, help="only these rooms (comma-separated names as printed)")
    ap.add_argument("--no-as-stopped", action="store_true", help="skip the as-stopped audit")
    ap.add_argument("--audit-spacing-m", type=float, default=0.02, help="audit sample spacing (both audits)")
    ap.add_argument("--audit-edge-levels", type=int, default=DEFAULT_EDGE_LEVELS,
                    help="times both audits cut their cells in four along the dose edge (default 2; 0: none)")
    args = ap.parse_args(argv)
    noisy = [int(s) for s in args.noisy.split(",") if s.strip()]
    settings = PlanSettings(position_error_m=args.position_error_m, max_cell_dwell_s=args.max_cell_dwell_s)
    only = None if args.rooms is None else {r.strip() for r in args.rooms.split(",")}
    head = (f"{'room':<16} {'free m2':>8} {'dwell s':>11} {'stops':>5} {'claim %':>8} {'free %':>7} "
            f"{'doseable %':>10} {'stopped %':>9} {'gap':>6} {'st.dose %':>9} {'as-st s':>7}"
            f" {'not doseable':>16} {'largest part':>24} {'beyond':>16} {'left out m2':>11}"
            f" {'plan s':>7} {'total s':>7}")
    cap = args.max_cell_dwell_s if args.max_cell_dwell_s is not None else "none"
    print(f"position error {args.position_error_m:g} m, room cells {settings.room_eps_m:g} m,"
          f" stops {settings.eps_m:g} m, audit {100 * args.audit_spacing_m:g} cm refined {args.audit_edge_levels}"
          f" times along the dose edge, max cell dwell {cap}")
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        for name, spec in cases(Path(tmp), noisy):
            if only is not None and name not in only:
                continue
            t0 = time.perf_counter()
            result = make_plan(PlanRequest(room=spec, settings=settings, as_stopped_audit=not args.no_as_stopped,
                                           audit_spacing_m=args.audit_spacing_m,
                                           audit_edge_levels=args.audit_edge_levels))
            total_s = time.perf_counter() - t0
            s = summary(result)
            parts = s["not_doseable_parts"] or []
            largest = "-" if not parts else f"{parts[0]['area_m2']:.2f} at ({parts[0]['x']:.1f}, {parts[0]['y']:.1f})"
            nd = f"{s['not_doseable_area_m2']:.2f} ({100 * s['not_doseable_area_m2'] / s['room_area_m2']:.1f} %)"
            beyond_pct = s["free_outside_outline_audited_pct"]
            beyond_pct = beyond_pct if beyond_pct is not None else float("nan")
            beyond = f"{s['free_outside_outline_m2']:.2f} ({beyond_pct:.1f} %)"
            st = s["audited_as_stopped_coverage_pct"]
            st_d = s["audited_doseable_as_stopped_coverage_pct"]
            stopped = ("-" if st is None else f"{st:.2f}", "-" if st_d is None else f"{st_d:.3f}",
                       f"{result.timings_s.get('as_stopped_audit_s', 0.0):.1f}",
                       "-" if st is None else f"{st - s['coverage_pct']:.3f}")
            print(f"{name:<16} {s['room_area_m2']:>8.2f} {s['dwell_s']:>11,.0f} {s['stops']:>5}"
                  f" {s['coverage_pct']:>8.2f}"
                  f" {s['audited_free_coverage_pct']:>7.2f} {s['audited_doseable_coverage_pct']:>10.3f}"
                  f" {stopped[0]:>9} {stopped[3]:>6} {stopped[1]:>9} {stopped[2]:>7} {nd:>16}"
                  f" {largest:>24} {beyond:>16} {s.get('left_out_area_m2', 0.0):>11.3f}"
                  f" {result.timings_s['dose_s']:>7.1f} {total_s:>7.1f}", flush=True)
            if args.outline:
                print(outline_row(spec, settings, result.dose.unseen), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
