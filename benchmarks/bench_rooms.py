"""Benchmark of the room segmentation (planning.maps.rooms) against the generator's rooms.

The synthetic office floor (``sim_fixtures.synthetic.office_floor``, 37 x 37 m, a noisy
scan, 20-30 rooms with doors 0.8-1.2 m and furniture) for a few seeds, and small_house
(a real scan; no ground truth, rooms counted only). Per method: rooms found vs the
generator's, mean IoU of each generator room with its best segmented room (on the
true free cells), the share of generator rooms matched at IoU >= 0.9, time and peak
RSS. Each run is a fresh Python process, so its peak RSS is its own.

    python benchmarks/bench_rooms.py            # seeds 0-3, every method
    python benchmarks/bench_rooms.py --quick    # seed 0
    python benchmarks/bench_rooms.py --large    # also the 4000 x 4000 px floor (200 x 200 m, ~980 rooms)
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import sim_fixtures.synthetic as syn  # noqa: E402
from planning.maps.loader import load_map  # noqa: E402
from planning.maps.rooms import METHODS, segment_rooms  # noqa: E402

SMALL_HOUSE = REPO / "sim_fixtures" / "maps" / "small_house.yaml"


def best_iou(truth: np.ndarray, labels: np.ndarray, free: np.ndarray) -> np.ndarray:
    k, n = int(truth.max()), int(labels.max())
    inter = np.zeros((k + 1, n + 1), dtype=np.int64)
    np.add.at(inter, (truth[free], labels[free]), 1)
    a = np.bincount(truth[free], minlength=k + 1)
    b = np.bincount(labels[free], minlength=n + 1)
    iou = inter / np.maximum(a[:, None] + b[None, :] - inter, 1)
    return iou[1:, 1:].max(axis=1)


def one(case: str, method: str) -> dict[str, object]:
    """Run one case in this process (the child's job)."""
    if case == "small_house":
        grid = load_map(SMALL_HOUSE)
        t0 = time.perf_counter()
        seg = segment_rooms(grid, method=method)
        took = time.perf_counter() - t0
        row: dict[str, object] = {"rooms": len(seg.rooms), "truth": None, "mean_iou": None, "share_09": None}
    else:
        seed = int(case.split("_")[-1])
        m = syn.floor_map(4000, 4000, 0.05, seed) if case.startswith("large") else syn.office_floor(seed)
        with tempfile.TemporaryDirectory() as tmp:
            grid = load_map(m.write(tmp, "office"))
        t0 = time.perf_counter()
        seg = segment_rooms(grid, method=method)
        took = time.perf_counter() - t0
        assert m.room_labels is not None
        best = best_iou(m.room_labels, seg.labels, m.free_mask)
        row = {"rooms": len(seg.rooms), "truth": len(m.room_polygons), "mean_iou": float(best.mean()),
               "share_09": float((best >= 0.9).mean()), "min_iou": float(best.min()),
               "free_m2": float(m.free_polygon.area)}
    row.update(case=case, method=method, time_s=took,
               peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="seed 0 only")
    parser.add_argument("--large", action="store_true", help="also the 4000 x 4000 px floor_map (seed 0)")
    parser.add_argument("--child", nargs=2, metavar=("CASE", "METHOD"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(one(*args.child)))
        return 0
    seeds = [0] if args.quick else [0, 1, 2, 3]
    cases = [f"office_floor_{s}" for s in seeds] + ["small_house"] + (["large_floor_0"] if args.large else [])
    print(f"{'case':<16} {'method':<14} {'rooms':>5} {'truth':>5} {'mean IoU':>9} {'min IoU':>8} "
          f"{'>=0.9':>6} {'time s':>7} {'peak RSS MiB':>12}")
    for case in cases:
        for method in METHODS:
            out = subprocess.run([sys.executable, __file__, "--child", case, method], check=True,
                                 capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])

            def fmt(key: str, spec: str, r: dict[str, object] = r) -> str:
                v = r.get(key)
                return "-" if v is None else format(v, spec)

            share = "-" if r["share_09"] is None else f"{100 * r['share_09']:.0f} %"
            print(f"{case:<16} {method:<14} {r['rooms']:>5} {fmt('truth', 'd'):>5} {fmt('mean_iou', '.3f'):>9} "
                  f"{fmt('min_iou', '.3f'):>8} {share:>6} {r['time_s']:>7.2f} {r['peak_rss_mib']:>12.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
