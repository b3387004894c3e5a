"""Benchmark of the whole planning pipeline (issue 3 acceptance table), end to end
through :func:`planning.pipeline.make_plan`: room, dose plan, route, 2 cm audit.

Rows per room (each in a fresh Python process, so that its peak RSS is its own):

``naive``        one stop at the reachable region's representative point (the paper's baseline)
``pessimistic``  the default guaranteed plan: stops every 0.2 m and the search for better
                 stops on a 0.05 m lattice, room cells 0.025 m, each stop a disc of the
                 default position error (0.15 m: arrival tolerance + localisation error)
``delta0``       the same for a robot that stops exactly on its points (position error 0)
``lower-bound``  the lower bound at the same room-cell resolution (0.025 m) and position
                 error, given up to an hour to converge (``lb_time_budget_s``; the
                 default is 600 s)
``coarse``       pessimistic with both grids at 0.2 m (the search as by default)
``lattice``      the same with stops on the 0.2 m lattice only (``search = False``): the
                 configuration of the authors' planner
``all-lattice``  pessimistic with ``open_room = False``: an open room planned like any
                 other (every lattice stop and the search; not a default row: slow)

The ``open`` column says whether the plan took an open room's candidates (the lattice at
0.4 m, a ring along the reachable boundary and a bounded search; ``PlanSettings.open_room``).

Rooms (default): ``hri_polygon`` (the paper's HRI Lab polygon), the ``hri_lab`` and ``tenbenham``
maps (largest free region), and the ``small_house`` map's three rooms. The rooms of
small_house open into each other through doorways 2-3 m wide, so a seed selects the
whole house; each room is selected with a zone rectangle along its walls (coordinates
read off the map: the dividing walls at x = -2.5 m and x = 4.75 m). ``small_house``
(the whole house, by the seed 0,0) is available with ``--rooms``, as are the synthetic
maps' rooms (``rectangle``, ``l_shape``, ``furniture``, ``noisy_room``: largest free
region; ``--rooms synthetic`` for all four).

    python benchmarks/bench_plan.py                               # every row, default rooms
    python benchmarks/bench_plan.py --rooms hri_polygon           # the paper's room only
    python benchmarks/bench_plan.py --rows naive,coarse --rooms hri_polygon,tenbenham
    python benchmarks/bench_plan.py --json results.json           # also save the rows
    python benchmarks/bench_plan.py --rooms synthetic --rows pessimistic   # the synthetic rooms
    python benchmarks/bench_plan.py --rooms hri_polygon --rows pessimistic --repeat 3

This machine's speed varies from hour to hour (the same plan of the same commit has taken
42.5 s in one hour and 65-72 s in another of the same night), so each run first times a fixed reference workload
(``ref s``: numpy sorting, searching and elementwise work on fixed data, the kind the
planner does, in the same process just before the plan): a run's times are comparable
with another's only together with their ``ref s``. ``--repeat N`` runs every row N times
(the rows in turn, so that a slow hour hits them alike) and prints the median run with
the range of the total times and the reference's.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planning.dose.planner import PlanSettings  # noqa: E402
from planning.pipeline import PlanRequest, RoomSpec, make_plan, summary  # noqa: E402

log = logging.getLogger(__name__)

MAPS = REPO / "sim_fixtures" / "maps"


@dataclass(frozen=True)
class BenchRoom:
    source: Path
    seed_xy: tuple[float, float] | None = None
    zone_box: tuple[float, float, float, float] | None = None  # x0, y0, x1, y1 (map metres)
    note: str = ""


ROOMS: dict[str, BenchRoom] = {
    "hri_polygon": BenchRoom(MAPS / "hri_lab_polygon.geojson", note="the paper's HRI Lab polygon"),
    "hri_lab": BenchRoom(MAPS / "hri_lab.yaml", note="largest free region"),
    "tenbenham": BenchRoom(MAPS / "tenbenham.yaml", note="largest free region"),
    "small_house_left": BenchRoom(MAPS / "small_house.yaml", zone_box=(-9.6, -5.8, -2.5, 3.5), note="zone: left room"),
    "small_house_middle": BenchRoom(
        MAPS / "small_house.yaml", zone_box=(-2.5, -5.8, 4.75, 5.8), note="zone: middle room"
    ),
    "small_house_right": BenchRoom(MAPS / "small_house.yaml", zone_box=(4.75, -5.8, 9.8, 3.5), note="zone: right room"),
    "small_house": BenchRoom(MAPS / "small_house.yaml", seed_xy=(0.0, 0.0), note="seed 0,0: the whole house"),
    # the synthetic maps (sim_fixtures/maps/synthetic): open rooms, furniture, a noisy scan
    "rectangle": BenchRoom(MAPS / "synthetic" / "rectangle.yaml", note="synthetic: an empty 52.6 m^2 rectangle"),
    "l_shape": BenchRoom(MAPS / "synthetic" / "l_shape.yaml", note="synthetic: an L, 29 m^2"),
    "furniture": BenchRoom(MAPS / "synthetic" / "furniture.yaml", note="synthetic: a furnished room, 32.9 m^2"),
    "noisy_room": BenchRoom(MAPS / "synthetic" / "noisy_room.yaml", note="synthetic: a noisy scan, 59.9 m^2"),
}
#: the synthetic rooms (``--rooms synthetic``)
SYNTHETIC_ROOMS = ("rectangle", "l_shape", "furniture", "noisy_room")
DEFAULT_ROOMS = ("hri_polygon", "hri_lab", "tenbenham", "small_house_left", "small_house_middle", "small_house_right")

DEFAULTS = PlanSettings()
#: the default position error of ``uvc plan`` and of a mission (arrival tolerance 0.1 m +
#: localisation error 0.05 m)
DELTA_M = 0.15
ROWS: dict[str, dict[str, Any]] = {
    "naive": {"method": "naive"},
    "pessimistic": {"method": "pessimistic", "eps_m": DEFAULTS.eps_m, "room_eps_m": DEFAULTS.room_eps_m,
                    "position_error_m": DELTA_M},
    "delta0": {"method": "pessimistic", "eps_m": DEFAULTS.eps_m, "room_eps_m": DEFAULTS.room_eps_m},
    "lower-bound": {"method": "lower-bound", "eps_m": DEFAULTS.eps_m, "room_eps_m": DEFAULTS.room_eps_m,
                    "lb_time_budget_s": 3600.0, "position_error_m": DELTA_M},
    "coarse": {"method": "pessimistic", "eps_m": 0.2, "room_eps_m": 0.2},
    "lattice": {"method": "pessimistic", "eps_m": 0.2, "room_eps_m": 0.2, "search": False},
    "all-lattice": {"method": "pessimistic", "eps_m": DEFAULTS.eps_m, "room_eps_m": DEFAULTS.room_eps_m,
                    "position_error_m": DELTA_M, "open_room": False},
}


def reference_s() -> float:
    """Seconds this process takes for a fixed workload (numpy sorting, searching and
    elementwise arithmetic on 250,000 fixed numbers, 16 times): the machine's speed at
    the time of a run, printed beside its figures. Small arrays, so that it does not
    raise the run's peak RSS (about 10 MiB)."""
    import numpy as np

    x = np.random.default_rng(0).random(250_000)
    t0 = time.perf_counter()
    for _ in range(16):
        s = np.sort(x)
        np.searchsorted(s, x[:62_500])
        np.hypot(x, x[::-1]).sum()
        np.unique(np.round(x * 1e4))
    return time.perf_counter() - t0


def _zone_file(box: tuple[float, float, float, float], folder: Path) -> Path:
    x0, y0, x1, y1 = box
    path = folder / f"zone_{x0:g}_{y0:g}_{x1:g}_{y1:g}.geojson"
    ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    path.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    return path


def run_one(room_name: str, row: str, audit_spacing_m: float, lb_min_eps_m: float | None = None) -> dict[str, Any]:
    """One row, in this process (the parent runs each in a fresh one).

    ``lb_min_eps_m`` coarsens the lower bound's finest stop cell (a faster, weaker bound,
    still at the same room-cell resolution)."""
    room = ROOMS[room_name]
    options = dict(ROWS[row])
    if lb_min_eps_m is not None and options["method"] == "lower-bound":
        options.update(lb_min_eps_m=lb_min_eps_m, lb_eps_m=max(DEFAULTS.lb_eps_m, lb_min_eps_m))
    with tempfile.TemporaryDirectory() as tmp:
        zone = None if room.zone_box is None else _zone_file(room.zone_box, Path(tmp))
        spec = RoomSpec(source=room.source, seed_xy=room.seed_xy, zone_path=zone)
        request = PlanRequest(room=spec, settings=PlanSettings(**options), audit_spacing_m=audit_spacing_m)
        ref_s = reference_s()
        t0 = time.perf_counter()
        result = make_plan(request)
        wall_s = time.perf_counter() - t0
    s = summary(result)
    return {
        "room": room_name,
        "row": row,
        "method": s["method"],
        "eps_m": s["eps_m"],
        "room_eps_m": s["room_eps_m"],
        "stops": s["stops"],
        "dwell_s": s["dwell_s"],
        "claimed_pct": s["coverage_pct"],
        "audited_pct": s["audited_coverage_pct"],
        "audit_min_ratio": s["audit_min_dose_ratio"],
        "unreachable_pct": s["unreachable_pct"],
        "solve_s": s["solve_s"],
        "total_s": wall_s,
        "ref_s": ref_s,
        "mission_s": s.get("mission_s"),
        "room_area_m2": s["room_area_m2"],
        "lb_min_eps_m": result.request.settings.lb_min_eps_m if s["method"] == "lower-bound" else None,
        "position_error_m": result.dose.stats.get("position_error_m"),
        "open_room": bool(result.dose.stats.get("open_room", False)),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "stats": {k: v for k, v in result.dose.stats.items() if isinstance(v, (int, float, bool, str))},
    }


def _run_in_subprocess(
    room: str, row: str, audit_spacing_m: float, timeout_s: float, lb_min_eps_m: float | None
) -> dict[str, Any]:
    cmd = [
        sys.executable, str(Path(__file__).resolve()), "--worker", room, row, "--audit-spacing-m", str(audit_spacing_m)
    ]
    if lb_min_eps_m is not None:
        cmd += ["--lb-min-eps-m", str(lb_min_eps_m)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=timeout_s,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    except subprocess.TimeoutExpired:
        return {"room": room, "row": row, "error": f"timed out after {timeout_s:g} s"}
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return {"room": room, "row": row, "error": last}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _f(value: Any, spec: str) -> str:
    return "-" if value is None else f"{value:{spec}}"


def _with_range(r: dict[str, Any], key: str) -> str:
    """``r[key]`` of the run shown (the median run by total time), and with repeats the
    range of ``key`` over the runs: ``shown (min-max)``."""
    runs = r.get("runs", [])
    if len(runs) < 2:
        return _f(r.get(key), ".2f")
    values = [x[key] for x in runs]
    return f"{r[key]:.2f} ({min(values):.2f}-{max(values):.2f})"


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One row from repeated runs of it: the run of median total time (the lower middle
    of an even count), with every run under ``runs`` when there are several; the first
    error if any run failed."""
    failed = [r for r in runs if "error" in r]
    if failed:
        return failed[0]
    ordered = sorted(runs, key=lambda r: r["total_s"])
    middle = ordered[(len(ordered) - 1) // 2]
    return {**middle, "runs": runs} if len(runs) > 1 else middle


def print_table(results: list[dict[str, Any]]) -> None:
    head = ("room", "row", "eps m", "room eps m", "delta m", "open", "stops", "dwell s", "claimed %", "audited %",
            "solve s", "total s", "peak RSS MiB", "ref s")
    table = [head]
    for r in results:
        if "error" in r:
            table.append((r["room"], r["row"], *["-"] * (len(head) - 4), "failed", "-"))
            continue
        default_cells = r.get("lb_min_eps_m") in (None, DEFAULTS.lb_min_eps_m)
        label = r["row"] if default_cells else f"{r['row']} (cells {r['lb_min_eps_m']:g})"
        table.append((
            r["room"], label,
            "-" if r["method"] == "naive" else f"{r['eps_m']:g}",
            "-" if r["method"] == "naive" else f"{r['room_eps_m']:g}",
            _f(r.get("position_error_m"), "g"),
            "-" if r["method"] in ("naive", "lower-bound") else ("yes" if r.get("open_room") else "no"),
            "-" if r["method"] == "lower-bound" else str(r["stops"]),
            _f(r["dwell_s"], ",.0f"), _f(r["claimed_pct"], ".2f"), _f(r["audited_pct"], ".2f"),
            _f(r["solve_s"], ".2f"), _with_range(r, "total_s"), _f(r["peak_rss_mib"], ",.0f"), _with_range(r, "ref_s"),
        ))
    widths = [max(len(t[i]) for t in table) for i in range(len(head))]
    for t in table:
        print("  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(t, widths, strict=True))))
    for r in results:
        if "error" in r:
            print(f"{r['room']} {r['row']}: {r['error']}")
    print()
    by = {(r["room"], r["row"]): r for r in results if "error" not in r}
    for room in dict.fromkeys(r["room"] for r in results):
        lb = by.get((room, "lower-bound"))
        parts = []
        for row in ("pessimistic", "all-lattice", "delta0", "coarse", "lattice", "naive"):
            r = by.get((room, row))
            if lb is None or r is None or not lb["dwell_s"] > 0:
                continue
            if r.get("position_error_m") == lb.get("position_error_m"):
                parts.append(f"{row} / lower bound = {r['dwell_s'] / lb['dwell_s']:.3f}")
        p, d0 = by.get((room, "pessimistic")), by.get((room, "delta0"))
        if p is not None and d0 is not None and d0["dwell_s"] > 0:
            parts.append(
                f"robustness costs {p['dwell_s'] - d0['dwell_s']:,.0f} s (x {p['dwell_s'] / d0['dwell_s']:.3f})"
            )
        for row in ("naive", "pessimistic", "all-lattice", "delta0", "coarse", "lattice"):
            r = by.get((room, row))
            if r is not None and r["audited_pct"] is not None and r["audited_pct"] < r["claimed_pct"] - 0.2:
                parts.append(f"AUDIT BELOW CLAIM ({row}: {r['audited_pct']:.2f} < {r['claimed_pct']:.2f})")
        if parts:
            print(f"{room}: " + "; ".join(parts))


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rooms", default=",".join(DEFAULT_ROOMS),
                        help=f"comma list of {', '.join(ROOMS)}, or synthetic (the four synthetic rooms)")
    parser.add_argument("--rows", default=",".join(r for r in ROWS if r != "all-lattice"),
                        help=f"comma list of {', '.join(ROWS)} (default: all but all-lattice)")
    parser.add_argument("--audit-spacing-m", type=float, default=0.02)
    parser.add_argument("--lb-min-eps-m", type=float, default=None,
                        help=f"finest stop cell of the lower bound (default {DEFAULTS.lb_min_eps_m:g});"
                             " coarser is faster, weaker")
    parser.add_argument("--timeout-s", type=float, default=4000.0, help="per row")
    parser.add_argument("--repeat", type=_positive_int, default=1, metavar="N",
                        help="run every row N times (in turn) and print the median run (default 1)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the rows as JSON (with --repeat, each row's runs under 'runs')")
    parser.add_argument("--worker", nargs=2, metavar=("ROOM", "ROW"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        logging.basicConfig(level=logging.WARNING)
        print(json.dumps(run_one(args.worker[0], args.worker[1], args.audit_spacing_m, args.lb_min_eps_m)))
        return 0
    rooms = [x for r in args.rooms.split(",") if r for x in (SYNTHETIC_ROOMS if r == "synthetic" else (r,))]
    rows = [r for r in args.rows.split(",") if r]
    for name, known in ((rooms, ROOMS), (rows, ROWS)):
        bad = [n for n in name if n not in known]
        if bad:
            parser.error(f"unknown {'room' if known is ROOMS else 'row'}(s): {', '.join(bad)}")
    load = os.getloadavg()
    print(f"# bench_plan: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start;"
          f" audit every {100 * args.audit_spacing_m:g} cm", flush=True)
    pairs = [(room, row) for room in rooms for row in rows]
    runs: list[list[dict[str, Any]]] = [[] for _ in pairs]
    for k in range(args.repeat):
        for (room, row), done in zip(pairs, runs, strict=True):
            r = _run_in_subprocess(room, row, args.audit_spacing_m, args.timeout_s, args.lb_min_eps_m)
            done.append(r)
            status = r.get("error") or f"{r['dwell_s']:,.0f} s, {r['total_s']:.1f} s total (ref {r['ref_s']:.2f} s)"
            print(f"# {room} {row} run {k + 1}/{args.repeat}: {status}", file=sys.stderr, flush=True)
    results = [median_run(done) for done in runs]
    load = os.getloadavg()
    print(f"# load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the end")
    print_table(results)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
