"""Dry-run mission speed and tree tick cost (issue 6's acceptance).

Runs a mission config headless on sim drivers and prints: mission time, wall time, the
speed-up over real time, ticks, and the tree's tick cost (median, p90, max) measured
around each ``MissionTicker.tick``. Planning is excluded (the plan is made, or taken
from the run directory's cache, before timing starts).

    python benchmarks/bench_mission.py [MISSION.toml] [--runs N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mission.config import load_config  # noqa: E402
from mission.runner import Mission, RunOptions  # noqa: E402


def one_run(mission: Path, run_dir: Path) -> dict[str, float]:
    cfg = load_config(mission)
    m = Mission(cfg, RunOptions(dry_run=True, headless=True, run_dir=run_dir, ack_unclean=True))
    t0 = time.perf_counter()
    m.prepare()
    prepare_s = time.perf_counter() - t0
    assert m.ticker is not None
    costs: list[float] = []
    tick = m.ticker.tick

    def timed() -> object:
        s = time.perf_counter()
        try:
            return tick()
        finally:
            costs.append(time.perf_counter() - s)

    m.ticker.tick = timed  # type: ignore[method-assign]
    result = m.run()
    assert result.stats is not None
    costs.sort()
    return {
        "outcome": result.outcome,  # type: ignore[dict-item]
        "prepare_s": prepare_s,
        "sim_s": result.stats.sim_s,
        "wall_s": result.stats.wall_s,
        "ticks": result.stats.ticks,
        "median_ms": 1e3 * statistics.median(costs),
        "p90_ms": 1e3 * costs[int(0.9 * (len(costs) - 1))],
        "max_ms": 1e3 * costs[-1],
        "coverage": (result.report or {}).get("audit", {}).get("audited_coverage_pct", float("nan")),
        "planned": (result.report or {}).get("planned_coverage_pct") or float("nan"),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?", type=Path, default=REPO / "sim_fixtures" / "missions" / "hri_lab.toml")
    ap.add_argument("--runs", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        print(f"mission {args.mission.name} (plan made or loaded before timing)")
        print(f"{'run':>3} {'outcome':>10} {'mission s':>10} {'wall s':>7} {'x real':>7} {'ticks':>6} "
              f"{'tick med ms':>11} {'p90 ms':>7} {'max ms':>7} {'audited %':>9} {'planned %':>9}")
        for k in range(args.runs):
            r = one_run(args.mission, run_dir)
            print(f"{k:>3} {str(r['outcome'])[:10]:>10} {r['sim_s']:>10.0f} {r['wall_s']:>7.2f} "
                  f"{r['sim_s'] / r['wall_s']:>7.0f} {int(r['ticks']):>6} {r['median_ms']:>11.3f} "
                  f"{r['p90_ms']:>7.3f} {r['max_ms']:>7.1f} {r['coverage']:>9.3f} {r['planned']:>9.3f}")
        print("targets: >= 3600 x real time; tick median < 1 ms; audited >= planned")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
