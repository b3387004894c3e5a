"""Map benchmark: load a 4000 x 4000 px floor map at 0.05 m and extract one room.

Acceptance (issue 2): loads and yields one room in < 3 s and < 1 GiB. Run from the
repo root::

    python benchmarks/bench_map.py [--size 4000] [--runs 3] [--seed 0] [--clean] [--steps load,total]

The floor (``sim_fixtures.synthetic.floor_map``, GMapping-like noise unless
``--clean``) is generated once, in a child process, into a temporary folder. Every
measurement then runs in a fresh Python process, so the peak resident set size
(``ru_maxrss``) of one run is not polluted by another; this parent imports nothing
heavy, because Linux carries the parent's peak RSS over into a forked child. The wall
time is taken around the measured step only. Steps:

* ``load_map``: YAML + PGM -> OccupancyGrid;
* ``extract_room (seed)``: the room of a seed point (the grid loaded beforehand, not timed);
* ``extract_room (default)``: the largest free region;
* ``extract_room (zone: 1 room)``: clipped to the seed's room (its true polygon);
* ``load + extract (seed)``: both, the acceptance figure.

Each row gives best and median wall time over the runs and the largest peak RSS; the
``import`` row is the RSS of a process that only imported the modules, for reference.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

log = logging.getLogger(__name__)

TARGET_S = 3.0
TARGET_RSS_MIB = 1024.0

STEPS: tuple[tuple[str, str], ...] = (
    ("import", "imports only (baseline RSS)"),
    ("load", "load_map"),
    ("extract_seed", "extract_room (seed)"),
    ("extract_default", "extract_room (default)"),
    ("extract_zone", "extract_room (zone: 1 room)"),
    ("total", "load + extract (seed)"),
)


def _max_rss_mib() -> float:
    import resource

    # Linux reports kilobytes, macOS bytes.
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


def child(step: str, yaml_path: Path, seed_x_m: float, seed_y_m: float, truth_wkb: Path) -> dict[str, float]:
    """One measurement in this (fresh) process; returns seconds, peak RSS and checks."""
    import shapely

    from planning.maps.extract import extract_room
    from planning.maps.loader import load_map

    out: dict[str, float] = {}
    seed_xy = (seed_x_m, seed_y_m)
    if step == "import":
        out["seconds"] = 0.0
    elif step == "load":
        t0 = time.perf_counter()
        grid = load_map(yaml_path)
        out["seconds"] = time.perf_counter() - t0
        out["free_cells"] = float(grid.free.sum())
    else:
        t0 = time.perf_counter()
        grid = load_map(yaml_path)
        t1 = time.perf_counter()
        if step == "extract_zone":
            truth = shapely.from_wkb(truth_wkb.with_name("room.wkb").read_bytes())
            t1 = time.perf_counter()
            room = extract_room(grid, zone=truth)
        else:
            truth = shapely.from_wkb(truth_wkb.read_bytes())
            room = extract_room(grid, seed_xy=None if step == "extract_default" else seed_xy)
        t2 = time.perf_counter()
        out["seconds"] = t2 - t0 if step == "total" else t2 - t1
        out["iou"] = float(room.polygon.intersection(truth).area / room.polygon.union(truth).area)
        out["area_m2"] = float(room.polygon.area)
        out["vertices"] = float(room.vertex_count)
        out["holes"] = float(room.hole_count)
    out["rss_mib"] = _max_rss_mib()
    return out


def _spawn(args: list[str]) -> dict[str, object]:
    cmd = [sys.executable, str(Path(__file__).resolve()), *args]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args[:2])} failed (exit {done.returncode}):\n{done.stderr.strip()}")
    result: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def generate(folder: Path, size_px: int, seed: int, noisy: bool) -> dict[str, object]:
    """Write the floor map, its true free region (WKB) and a seed point; describe them."""
    import shapely

    from sim_fixtures.synthetic import floor_map

    t0 = time.perf_counter()
    floor = floor_map(size_px, size_px, 0.05, seed, noisy=noisy)
    gen_s = time.perf_counter() - t0
    # a seed in the room nearest the middle of the floor
    centre = floor.free_polygon.centroid
    index = min(range(len(floor.seeds_xy)), key=lambda i: centre.distance(shapely.Point(floor.seeds_xy[i])))
    seed_xy = floor.seeds_xy[index]
    yaml_path = floor.write(folder, "floor")
    truth_wkb = folder / "truth.wkb"
    truth_wkb.write_bytes(shapely.to_wkb(floor.free_polygon))
    (folder / "room.wkb").write_bytes(shapely.to_wkb(floor.room_polygons[index]))
    return {
        "yaml": str(yaml_path),
        "truth": str(truth_wkb),
        "seed_xy": list(seed_xy),
        "width_px": floor.width_px,
        "height_px": floor.height_px,
        "resolution_m": floor.resolution_m,
        "rooms": len(floor.room_polygons),
        "free_m2": floor.free_polygon.area,
        "pgm_mib": (folder / "floor.pgm").stat().st_size / 2**20,
        "generate_s": gen_s,
    }


def run(size_px: int, runs: int, seed: int, noisy: bool, steps: list[str]) -> int:
    with tempfile.TemporaryDirectory(prefix="bench_map_") as tmp:
        info = _spawn(["--generate", tmp, str(size_px), str(seed), str(int(noisy))])
        seed_x, seed_y = (float(v) for v in info["seed_xy"])  # type: ignore[union-attr]
        child_args = [str(info["yaml"]), repr(seed_x), repr(seed_y), str(info["truth"])]
        print(
            f"floor map {info['width_px']} x {info['height_px']} px at {info['resolution_m']} m "
            f"({'noisy' if noisy else 'clean'}, seed {seed}): {info['rooms']} rooms, "
            f"true free area {float(info['free_m2']):.0f} m^2, PGM {float(info['pgm_mib']):.1f} MiB "  # type: ignore[arg-type]
            f"(generated in {float(info['generate_s']):.1f} s); seed point ({seed_x:.2f}, {seed_y:.2f}); "  # type: ignore[arg-type]
            f"{runs} run(s) per step, each in a fresh process"
        )
        print()
        header = f"{'step':<28} {'best s':>8} {'median s':>9} {'peak RSS MiB':>13} {'target':>20} {'ok':>3}  result"
        print(header)
        print("-" * len(header))
        failed = False
        for step, label in STEPS:
            if step not in steps:
                continue
            results = [_spawn(["--child", step, *child_args]) for _ in range(1 if step == "import" else runs)]
            seconds = [float(r["seconds"]) for r in results]  # type: ignore[arg-type]
            best, median = min(seconds), statistics.median(seconds)
            rss = max(float(r["rss_mib"]) for r in results)  # type: ignore[arg-type]
            target, ok = "", ""
            if step == "total":
                target = f"< {TARGET_S:g} s, < {TARGET_RSS_MIB:.0f} MiB"
                passed = median < TARGET_S and rss < TARGET_RSS_MIB
                ok = "yes" if passed else "NO"
                failed = not passed
            r0 = results[0]
            extra = ""
            if "iou" in r0:
                extra = (
                    f"IoU {float(r0['iou']):.4f}, {float(r0['area_m2']):.0f} m^2, "  # type: ignore[arg-type]
                    f"{int(r0['vertices'])} vertices, {int(r0['holes'])} holes"  # type: ignore[call-overload]
                )
            elif "free_cells" in r0:
                extra = f"{int(r0['free_cells'])} free cells"  # type: ignore[call-overload]
            best_text = "-" if step == "import" else f"{best:.3f}"
            median_text = "-" if step == "import" else f"{median:.3f}"
            print(f"{label:<28} {best_text:>8} {median_text:>9} {rss:13.0f} {target:>20} {ok:>3}  {extra}")
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    args_list = sys.argv[1:] if argv is None else argv
    if args_list and args_list[0] == "--child":
        step, yaml_path, sx, sy, truth = args_list[1:6]
        print(json.dumps(child(step, Path(yaml_path), float(sx), float(sy), Path(truth))))
        return 0
    if args_list and args_list[0] == "--generate":
        folder, size_px, seed, noisy = args_list[1:5]
        print(json.dumps(generate(Path(folder), int(size_px), int(seed), noisy == "1")))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=4000, help="map side in pixels (default 4000)")
    parser.add_argument("--runs", type=int, default=3, help="runs per step (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="floor generator seed (default 0)")
    parser.add_argument("--clean", action="store_true", help="no scan noise")
    names = [name for name, _ in STEPS]
    parser.add_argument(
        "--steps", default=",".join(names), help=f"comma-separated subset of {','.join(names)} (default all)"
    )
    args = parser.parse_args(args_list)
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    steps = args.steps.split(",")
    unknown = sorted(set(steps) - set(names))
    if unknown:
        parser.error(f"--steps: unknown step(s) {','.join(unknown)}; choose from {','.join(names)}")
    logging.basicConfig(level=logging.WARNING)
    return run(args.size, args.runs, args.seed, noisy=not args.clean, steps=steps)


if __name__ == "__main__":
    sys.exit(main())
