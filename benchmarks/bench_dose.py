"""Dose planner benchmark: the acceptance table of issue 3.

Run from the repository root::

    python benchmarks/bench_dose.py                 # everything (several minutes)
    python benchmarks/bench_dose.py --quick         # naive + both grids at 0.2 m, HRI polygon only
    python benchmarks/bench_dose.py --rooms hri_polygon --methods naive,pessimistic
    python benchmarks/bench_dose.py --no-audit      # skip the independent audit column

Each case runs in a fresh child process so that its peak RSS is its own. Columns:
room, method, stop eps, room-cell eps, total dwell s, claimed coverage %, audited
coverage % (planning.dose.audit at 2 cm, when available), solve s, peak RSS MiB.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MAPS = REPO / "sim_fixtures" / "maps"
ROOMS = ("hri_polygon", "hri_lab", "tenbenham", "small_house")

#: (method, stop eps, room-cell eps, extra settings)
CASES: list[tuple[str, float, float, dict[str, Any]]] = [
    ("naive", 0.2, 0.2, {}),
    ("pessimistic", 0.2, 0.2, {}),
    ("pessimistic", 0.2, 0.2, {"search": False}),
    ("point", 0.2, 0.2, {}),
    ("pessimistic", 0.2, 0.025, {}),
    ("pessimistic", 0.2, 0.025, {"search": False}),
    ("lower-bound", 0.2, 0.025, {}),
    ("bnb", 0.2, 0.2, {"bnb_max_triangles": 50_000}),
]
QUICK = [CASES[0], CASES[1], CASES[3]]


def load_room(name: str) -> tuple[Any, Any]:
    """The room polygon and the reachable region (robot radius 0.4 m)."""
    import shapely
    from shapely.geometry import shape

    if name == "hri_polygon":
        doc = json.loads((MAPS / "hri_lab_polygon.geojson").read_text())
        room = shape(doc["features"][0]["geometry"])
        return room, room.buffer(-0.4)
    from planning.maps.extract import extract_room, reachable_region
    from planning.maps.loader import load_map

    grid = load_map(MAPS / f"{name}.yaml")
    room = extract_room(grid).polygon
    reach = reachable_region(room, grid).region
    return room, shapely.union_all(reach)


def run_case(
    room_name: str, method: str, eps: float, room_eps: float, extra: dict[str, Any], audit: bool
) -> dict[str, Any]:
    from planning.dose.planner import PlanSettings, plan_dose

    room, reach = load_room(room_name)
    settings = PlanSettings(method=method, eps_m=eps, room_eps_m=room_eps, **extra)
    t0 = time.perf_counter()
    plan = plan_dose(room, reach, settings)
    wall_s = time.perf_counter() - t0
    audited: float | None = None
    if audit and not plan.is_bound:
        try:
            from planning.dose.audit import audit_dose

            keep = plan.dwell_s > 0
            audited = audit_dose(room, plan.stops_xy[keep], plan.dwell_s[keep], settings.lamp).coverage_pct
        except ImportError:
            audited = None
    return {
        "room": room_name,
        "method": method + ("" if not extra else " " + ",".join(f"{k}={v}" for k, v in extra.items())),
        "eps": eps,
        "room_eps": room_eps,
        "dwell_s": plan.total_dwell_s,
        "claimed_pct": plan.claimed_coverage_pct,
        "audited_pct": audited,
        "solve_s": wall_s,
        "rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "is_bound": plan.is_bound,
        "stops": len(plan.stops_xy),
    }


def _child(q: Any, args: tuple[Any, ...]) -> None:
    try:
        q.put(run_case(*args))
    except Exception as err:  # report, do not crash the table
        q.put({"room": args[0], "method": args[1], "error": f"{type(err).__name__}: {err}"})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="naive, pessimistic and point at 0.2 m on the HRI polygon")
    ap.add_argument("--rooms", default=",".join(ROOMS), help=f"comma list from {','.join(ROOMS)}")
    ap.add_argument("--methods", default="", help="comma list of methods to keep (default: all cases)")
    ap.add_argument("--no-audit", action="store_true", help="skip the independent audit")
    args = ap.parse_args(argv)
    cases = QUICK if args.quick else CASES
    rooms = ["hri_polygon"] if args.quick else [r for r in args.rooms.split(",") if r]
    if args.methods:
        keep = set(args.methods.split(","))
        cases = [c for c in cases if c[0] in keep]
    ctx = mp.get_context("spawn")
    header = (f"{'room':12} {'method':28} {'eps':>5} {'room eps':>8} {'dwell s':>10} {'claimed %':>9} {'audited %':>9}"
              f" {'solve s':>8} {'RSS MiB':>8}")
    print(header)
    print("-" * len(header))
    results: list[dict[str, Any]] = []
    for room in rooms:
        for method, eps, room_eps, extra in cases:
            q = ctx.Queue()
            p = ctx.Process(target=_child, args=(q, (room, method, eps, room_eps, extra, not args.no_audit)))
            p.start()
            res = q.get()
            p.join()
            results.append(res)
            if "error" in res:
                print(f"{room:12} {res['method']:28} ERROR {res['error']}")
                continue
            aud = "-" if res["audited_pct"] is None else f"{res['audited_pct']:.2f}"
            tag = " (bound)" if res["is_bound"] else ""
            print(
                f"{room:12} {res['method']:28} {eps:5.3g} {room_eps:8.3g} {res['dwell_s']:10.0f} "
                f"{res['claimed_pct']:9.2f} {aud:>9} {res['solve_s']:8.1f} {res['rss_mib']:8.0f}{tag}",
                flush=True,
            )
    # Ratios pessimistic / lower bound at the same room-cell resolution.
    for room in rooms:
        lb = [r for r in results if r.get("room") == room and r.get("is_bound")]
        for b in lb:
            for r in results:
                if r.get("room") == room and r.get("method") == "pessimistic" and r.get("room_eps") == b["room_eps"]:
                    ratio = r["dwell_s"] / b["dwell_s"]
                    print(f"{room}: pessimistic / lower bound at room eps {b['room_eps']}: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
