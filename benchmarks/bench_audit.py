"""Benchmark of the independent dose audit (planning.dose.audit).

Synthetic plans: a square grid of stops in the room shrunk by the robot radius
(0.4 m), equal dwells adding up to 38,000 s. Each configuration runs in a fresh
Python process so that its peak RSS is its own.

    python benchmarks/bench_audit.py            # the table
    python benchmarks/bench_audit.py --quick    # 5 cm and 2 cm only
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planning.dose.audit import audit_dose, sample_room  # noqa: E402
from planning.dose.lamp import LampModel  # noqa: E402
from planning.dose.vispoly import visibility_polygon  # noqa: E402

log = logging.getLogger(__name__)

TOTAL_DWELL_S = 38_000.0


def _room(name: str) -> shapely.Polygon:
    if name == "hri_lab":
        data = json.loads((REPO / "sim_fixtures/maps/hri_lab_polygon.geojson").read_text())
        return shapely.geometry.shape(data["features"][0]["geometry"])
    if name == "pillars":  # 10 x 8 m hall with 12 square pillars (holes)
        holes = [
            list(shapely.box(x, y, x + 0.4, y + 0.4).exterior.coords)[::-1]
            for x in (1.8, 3.8, 5.8, 7.8)
            for y in (1.8, 3.8, 5.8)
        ]
        return shapely.Polygon(shapely.box(0, 0, 10, 8).exterior.coords, holes)
    raise SystemExit(f"unknown room {name!r}")


def _stops(room: shapely.Polygon, step_m: float) -> np.ndarray:
    inner = room.buffer(-0.4)
    minx, miny, maxx, maxy = inner.bounds
    gx, gy = np.meshgrid(np.arange(minx, maxx, step_m), np.arange(miny, maxy, step_m))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return pts[shapely.contains_xy(inner, pts[:, 0], pts[:, 1])]


def run_one(room_name: str, spacing_m: float, step_m: float) -> dict[str, float | int | str]:
    room = _room(room_name)
    stops = _stops(room, step_m)
    dwell = np.full(len(stops), TOTAL_DWELL_S / len(stops))
    lamp = LampModel()
    t0 = time.perf_counter()
    samples = sample_room(room, spacing_m)
    sample_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for p in stops[:20]:
        visibility_polygon(room, tuple(p))
    vis_ms = 1000 * (time.perf_counter() - t0) / min(20, len(stops))
    t0 = time.perf_counter()
    audit = audit_dose(room, stops, dwell, lamp, spacing_m=spacing_m)
    total_s = time.perf_counter() - t0
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "room": room_name,
        "spacing_m": spacing_m,
        "samples": audit.n_samples,
        "stops": len(stops),
        "sample_s": sample_s,
        "vis_ms": vis_ms,
        "audit_s": total_s,
        "coverage_pct": audit.coverage_pct,
        "peak_mib": peak_mib,
        "boundary": int(samples.is_boundary.sum()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--one", nargs=3, metavar=("ROOM", "SPACING_M", "STEP_M"))
    args = parser.parse_args()
    if args.one:
        name, spacing, step = args.one
        print(json.dumps(run_one(name, float(spacing), float(step))))
        return
    configs = [
        ("hri_lab", 0.05, 0.7),
        ("hri_lab", 0.02, 0.7),
        ("hri_lab", 0.02, 0.5),
        ("pillars", 0.02, 0.7),
    ]
    if not args.quick:
        configs.append(("hri_lab", 0.01, 0.7))
    header = (
        f"{'room':<9} {'spacing':>8} {'samples':>9} {'(bndry)':>8} {'stops':>6} "
        f"{'sample s':>9} {'vis ms':>7} {'audit s':>8} {'cover %':>8} {'peak RSS':>9}"
    )
    print(header)
    print("-" * len(header))
    for name, spacing, step in configs:
        out = subprocess.run(
            [sys.executable, __file__, "--one", name, str(spacing), str(step)],
            check=True,
            capture_output=True,
            text=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"{r['room']:<9} {r['spacing_m']:>6.2f} m {r['samples']:>9,} {r['boundary']:>8,} "
            f"{r['stops']:>6} {r['sample_s']:>9.2f} {r['vis_ms']:>7.1f} {r['audit_s']:>8.2f} "
            f"{r['coverage_pct']:>8.3f} {r['peak_mib']:>5.0f} MiB"
        )
    print(
        "audit s: the whole audit_dose call (sampling, visibility per stop, dose,"
        " statistics, under-dosed map, raster); vis ms: one visibility polygon."
    )


if __name__ == "__main__":
    main()
