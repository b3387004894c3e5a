"""Position-robust stops (issue 12): what a plan guarantees when the robot stops anywhere
within ``delta`` of each planned point, and what that costs.

For each position error ``delta`` the default pessimistic plan of the room (through
:func:`planning.pipeline.make_plan`: stops every 0.2 m plus the search, room cells
0.025 m, 2 cm audit) and the lower bound at the same ``delta``; then every stop is moved
to a random point of its disc (uniform in the disc, ``--trials`` draws per radius, seeded)
and the independent audit (:mod:`planning.dose.audit`, exact visibility, 2 cm samples) checks
the dose of the moved plan. Each plan runs in a fresh process, so its peak RSS is its own.

    python benchmarks/bench_robust.py                          # HRI Lab polygon, delta 0 and 0.15
    python benchmarks/bench_robust.py --deltas 0,0.05,0.15 --trials 5
    python benchmarks/bench_robust.py --no-lower-bound         # plans only
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from planning.dose.audit import audit_dose, sample_room  # noqa: E402
from planning.dose.planner import PlanSettings  # noqa: E402
from planning.pipeline import PlanRequest, RoomSpec, make_plan  # noqa: E402

ROOMS = {
    "hri_polygon": REPO / "sim_fixtures" / "maps" / "hri_lab_polygon.geojson",
    "hri_lab": REPO / "sim_fixtures" / "maps" / "hri_lab.yaml",
    "tenbenham": REPO / "sim_fixtures" / "maps" / "tenbenham.yaml",
}


def _moved(xy: np.ndarray, radius_m: float, rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0.0, 2.0 * math.pi, len(xy))
    r = radius_m * np.sqrt(rng.uniform(0.0, 1.0, len(xy)))
    return xy + np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def run_one(room: str, method: str, delta_m: float, trials: int, radii: list[float]) -> dict[str, Any]:
    settings = PlanSettings(method=method, position_error_m=delta_m)
    request = PlanRequest(room=RoomSpec(source=ROOMS[room]), settings=settings, audit=method != "lower-bound",
                          route=method != "lower-bound")
    t0 = time.perf_counter()
    result = make_plan(request)
    plan_s = time.perf_counter() - t0
    out: dict[str, Any] = {
        "room": room, "method": method, "delta_m": delta_m, "plan_s": plan_s,
        "dwell_s": result.total_dwell_s if not result.dose.is_bound else result.dose.total_dwell_s,
        "stops": int(len(result.stops_xy)), "claimed_pct": result.dose.claimed_coverage_pct,
        "audited_pct": None if result.audit is None else result.audit.coverage_pct,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "moved": {},
    }
    if method == "pessimistic":
        room_poly = result.loaded.polygon
        samples = sample_room(room_poly, 0.02)
        rng = np.random.default_rng(12)
        for radius in radii:
            covs = [
                audit_dose(room_poly, _moved(result.stops_xy, radius, rng), result.dwell_s, settings.lamp,
                           samples=samples).coverage_pct
                for _ in range(trials)
            ]
            out["moved"][f"{radius:g}"] = {"min": min(covs), "mean": float(np.mean(covs))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rooms", default="hri_polygon")
    ap.add_argument("--deltas", default="0,0.15")
    ap.add_argument("--radii", default="0.05,0.1,0.15", help="radii the stops are moved within")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--no-lower-bound", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--worker", nargs=3, metavar=("ROOM", "METHOD", "DELTA"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    radii = [float(v) for v in args.radii.split(",")]
    if args.worker:
        room, method, delta = args.worker
        print(json.dumps(run_one(room, method, float(delta), args.trials, radii)))
        return 0
    rows: list[dict[str, Any]] = []
    for room in args.rooms.split(","):
        for delta in (float(v) for v in args.deltas.split(",")):
            for method in ("pessimistic",) + (() if args.no_lower_bound else ("lower-bound",)):
                cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", room, method, str(delta),
                       "--trials", str(args.trials), "--radii", args.radii]
                proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO,
                                      env={**os.environ, "PYTHONPATH": str(REPO)})
                if proc.returncode != 0:
                    print(f"{room} {method} delta {delta}: failed: {proc.stderr.strip().splitlines()[-1:]}")
                    continue
                rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
                r = rows[-1]
                print(f"# {room} {method} delta {delta:g}: {r['dwell_s']:.0f} s in {r['plan_s']:.1f} s", flush=True)
    head = f"{'room':<12} {'method':<12} {'delta m':>7} {'dwell s':>10} {'stops':>5} {'claim %':>8} {'audit %':>8}"
    head += "".join(f" {'moved ' + r:>11}" for r in args.radii.split(","))
    head += f" {'vs LB':>6} {'plan s':>7} {'RSS MiB':>8}"
    print(head)
    for r in rows:
        lb = next((x for x in rows if x["room"] == r["room"] and x["method"] == "lower-bound"
                   and x["delta_m"] == r["delta_m"]), None)
        ratio = f"{r['dwell_s'] / lb['dwell_s']:.3f}" if lb and r["method"] == "pessimistic" else "-"
        moved = "".join(
            f" {r['moved'][k]['min']:>11.3f}" if k in r["moved"] else f" {'-':>11}" for k in (f"{x:g}" for x in radii)
        )
        audit = "-" if r["audited_pct"] is None else f"{r['audited_pct']:.3f}"
        print(f"{r['room']:<12} {r['method']:<12} {r['delta_m']:>7g} {r['dwell_s']:>10.0f} {r['stops']:>5} "
              f"{r['claimed_pct']:>8.3f} {audit:>8}{moved} {ratio:>6} {r['plan_s']:>7.1f} {r['peak_rss_mib']:>8.0f}")
    print("moved r: least audited coverage (%) over the trials with every stop moved to a random point within r")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
