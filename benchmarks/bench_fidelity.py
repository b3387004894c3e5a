"""Extraction fidelity of the bundled scans: IoU, Hausdorff and vertex count per tolerance.

Rooms: ``hri_lab`` and ``tenbenham`` (GMapping scans, largest free region),
``small_house`` by a seed point (its rooms are joined by open doorways, so
a seed in any of them selects the same region, furniture as holes), and unseen noisy
synthetic rooms
(``sim_fixtures.synthetic.noisy_room``, measured against their true free region). Each
is extracted with the default closing (0.1 m) and minimum hole area (0.1 m^2), by
rectilinear simplification at each ``--tolerances`` value and by Douglas-Peucker at
0.1 m. Columns: IoU and Hausdorff distance against the closed free region (for the
synthetic rooms also the IoU against the truth), the worst Hausdorff distance as a
multiple of the tolerance, vertices and holes of the room, and the extraction time
(best of ``--repeat``).

    python benchmarks/bench_fidelity.py [--tolerances 0.025,0.05,0.1,0.2] [--repeat 3]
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

from planning.maps.extract import Room, extract_room  # noqa: E402
from planning.maps.fidelity import measure_fidelity  # noqa: E402
from planning.maps.loader import load_map  # noqa: E402
from planning.maps.occupancy import OccupancyGrid  # noqa: E402
from sim_fixtures import synthetic  # noqa: E402

MAPS = REPO / "sim_fixtures" / "maps"
SMALL_HOUSE_SEED = (-6.25, -3.0)
SYNTHETIC_SEEDS = [101, 202, 303, 404]


def _load_noisy_room(seed: int, folder: Path) -> tuple[OccupancyGrid, shapely.Polygon]:
    """The synthetic room written as a map_server map and read back by the loader."""
    m = synthetic.noisy_room(seed)
    return load_map(m.write(folder, f"noisy_room_{seed}")), m.free_polygon


def rooms(folder: Path) -> list[tuple[str, OccupancyGrid, tuple[float, float] | None, shapely.Polygon | None]]:
    out: list[tuple[str, OccupancyGrid, tuple[float, float] | None, shapely.Polygon | None]] = []
    for name in ("hri_lab", "tenbenham"):
        out.append((name, load_map(MAPS / f"{name}.yaml"), None, None))
    house = load_map(MAPS / "small_house.yaml")
    out.append(("small_house (seed)", house, SMALL_HOUSE_SEED, None))
    for seed in SYNTHETIC_SEEDS:
        grid, truth = _load_noisy_room(seed, folder)
        out.append((f"noisy_room {seed}", grid, None, truth))
    return out


def _best(repeat: int, grid: OccupancyGrid, **kw: object) -> tuple[Room, float]:
    best = float("inf")
    room: Room | None = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        room = extract_room(grid, **kw)  # type: ignore[arg-type]
        best = min(best, time.perf_counter() - t0)
    assert room is not None
    return room, best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tolerances", default="0.025,0.05,0.1,0.2", help="rectilinear tolerances, metres")
    parser.add_argument("--repeat", type=int, default=3, help="extractions per row; the best time is kept")
    args = parser.parse_args(argv)
    tolerances = [float(t) for t in args.tolerances.split(",")]
    head = (
        f"{'room':24s} {'mode':12s} {'tol m':>6s} {'IoU':>7s} {'IoU truth':>9s} {'Hausdorff m':>11s} "
        f"{'/ tol':>6s} {'vertices':>8s} {'holes':>5s} {'lost %':>6s} {'time s':>7s}"
    )
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        table = rooms(Path(tmp))
    for name, grid, seed, truth in table:
        for mode, tol in [("rectilinear", t) for t in tolerances] + [("dp", 0.1)]:
            room, took = _best(args.repeat, grid, seed_xy=seed, simplify=mode, tolerance_m=tol)
            f = room.fidelity
            assert f is not None
            vs_truth = f"{measure_fidelity(room.polygon, truth).iou:.4f}" if truth is not None else "-"
            print(
                f"{name:24s} {mode:12s} {tol:6.3f} {f.iou:7.4f} {vs_truth:>9s} {f.hausdorff_m:11.3f} "
                f"{f.hausdorff_m / tol:6.2f} {room.vertex_count:8d} {room.hole_count:5d} "
                f"{100 * f.lost_share:6.2f} {took:7.3f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
