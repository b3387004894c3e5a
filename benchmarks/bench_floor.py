"""Benchmark of the floor plan (planning.floorplan): every room of the synthetic office floor.

``sim_fixtures.synthetic.office_floor(SEED)`` (37 x 37 m, a noisy scan, 20-30 rooms with
doors and furniture) is written as a map to a temporary folder and split into rooms
(``segment_rooms``, the defaults of ``uvc map rooms``, written as rooms.geojson); then
``uvc plan FLOOR.yaml --rooms rooms.geojson -o DIR`` plans every room, in this process,
on the local process pool. The command's own table (per room: area, stops, dwell,
claimed and audited coverage, solve time) goes to stdout, then the segmentation time,
the wall time of the floor plan and the memory: this process's peak RSS, the largest
worker's (``getrusage(RUSAGE_CHILDREN)``: the largest of them, not their sum) and the
peak of the whole process tree's RSS, summed from /proc every 0.5 s.

    python benchmarks/bench_floor.py                                # default settings
    python benchmarks/bench_floor.py -- --room-eps-m 0.1 --eps-m 0.3  # uvc plan options after --
    python benchmarks/bench_floor.py --seed 1 --jobs 2 -- --position-error-m 0
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import mission.cli as cli  # noqa: E402
import sim_fixtures.synthetic as syn  # noqa: E402
from planning.maps.loader import load_map  # noqa: E402
from planning.maps.rooms import segment_rooms, write_rooms_geojson  # noqa: E402


def _rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children", encoding="ascii") as fh:
                out.extend(int(c) for c in fh.read().split())
    except OSError:
        pass
    return out


class TreeRss:
    """The peak of the summed RSS of this process and all its descendants, sampled."""

    def __init__(self, interval_s: float = 0.5) -> None:
        self.interval_s = interval_s
        self.peak_kib = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            todo, total = [os.getpid()], 0
            while todo:
                pid = todo.pop()
                total += _rss_kib(pid)
                todo.extend(_children(pid))
            self.peak_kib = max(self.peak_kib, total)
            self._stop.wait(self.interval_s)

    def __enter__(self) -> TreeRss:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="office_floor seed (default 0)")
    parser.add_argument("--jobs", type=int, default=None, help="workers (default: the CPU count)")
    parser.add_argument("--out", help="keep the plans here (default: a temporary folder)")
    parser.add_argument("plan_options", nargs="*", help="uvc plan options (after --)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        floor = syn.office_floor(args.seed)
        map_yaml = floor.write(tmp, "office")
        t0 = time.perf_counter()
        seg = segment_rooms(load_map(map_yaml))
        rooms = Path(tmp) / "rooms.geojson"
        write_rooms_geojson(rooms, seg, map_source=str(map_yaml))
        seg_s = time.perf_counter() - t0
        out = Path(args.out) if args.out else Path(tmp) / "plan"
        argv = ["plan", str(map_yaml), "--rooms", str(rooms), "-o", str(out), *args.plan_options]
        if args.jobs is not None:
            argv += ["--jobs", str(args.jobs)]
        print(f"office_floor({args.seed}): {floor.free_polygon.area:.0f} m^2 free, {len(floor.room_polygons)} generator"
              f" rooms; segmented into {len(seg.rooms)} rooms in {seg_s:.1f} s")
        print("uvc " + " ".join(argv), flush=True)
        t1 = time.perf_counter()
        with TreeRss() as tree:
            code = cli.main(argv)
        wall_s = time.perf_counter() - t1
    self_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_mib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"exit code {code}; floor plan wall time {wall_s:.1f} s ({wall_s / 60:.1f} min)")
    print(f"peak RSS: this process {self_mib:.0f} MiB, largest worker {child_mib:.0f} MiB,"
          f" whole process tree (sampled every 0.5 s) {tree.peak_kib / 1024:.0f} MiB")
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
