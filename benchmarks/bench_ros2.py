"""Benchmark of the ros2 drivers on a real ROS 2 graph (Fast DDS on loopback), against the
test robot node (:mod:`drivers.ros2.testbot`) in the same process:

* ``e-stop -> lamp off``: the mission side's ros2 lamp, safety and drive drivers under
  the tree's sensors behaviour (:class:`trees.sensors.ReadSensors`), ticked at the
  mission's rate (20 Hz, ``mission.tick_hz``'s default; and 50 Hz) in a thread of its own.
  Each trial switches the lamp on, waits a random part of a tick, publishes the e-stop
  from the robot node and times, on the robot node, the lamp-off command's arrival
  (wall clock). 200 trials; p50 / p95 / max. Target: p95 < 100 ms.
* ``odometry``: the robot node publishes ``odom`` at 50 Hz (and 200 Hz) for 10 s while
  the drive is polled at 20 Hz; messages received of those published, the largest gap
  between two, and the odometry's age at each poll (p95, max): handled without falling
  behind when nothing is lost and the age stays within a publishing period or two.

    python benchmarks/bench_ros2.py [--trials N]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import py_trees  # noqa: E402

from drivers.base import LampState  # noqa: E402
from drivers.clock import MonotonicClock  # noqa: E402
from drivers.registry import DriverContext, create  # noqa: E402
from drivers.ros2.testbot import TestBot, TestBotSettings  # noqa: E402
from trees.context import Drivers, MissionContext, Operator, SafetyPolicy  # noqa: E402
from trees.progress import MissionProgress  # noqa: E402
from trees.sensors import ReadSensors  # noqa: E402


def _wait(predicate: Any, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError("the graph did not answer")
        time.sleep(0.001)


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


def bench_estop(tick_hz: float, trials: int, seed: int = 1) -> list[float]:
    rng = random.Random(seed)
    context = DriverContext(clock=MonotonicClock(), config_file="bench")
    latencies: list[float] = []
    with TestBot(TestBotSettings()) as bot:
        d = {role: create(role, {"kind": "ros2"}, context) for role in ("drive", "lamp", "safety")}
        drivers = Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"])  # type: ignore[arg-type]
        py_trees.blackboard.Blackboard.clear()
        ctx = MissionContext(clock=context.clock, drivers=drivers, policy=SafetyPolicy(),
                             progress=MissionProgress(run_id="b", plan_hash="b", stops=[]), operator=Operator())
        sensors = ReadSensors(ctx)
        sensors.initialise()
        stop = threading.Event()
        hazards: list[list[str]] = [["starting"]]

        def loop() -> None:  # the mission loop: one tick per period
            period = 1.0 / tick_hz
            nxt = time.monotonic()
            while not stop.is_set():
                sensors.tick_once()
                hazards[0] = list(sensors.bb.hazards)
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))

        for drv in drivers.all():
            drv.open()
        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        try:
            for _ in range(trials):
                _wait(lambda: not hazards[0])
                drivers.lamp.on()
                _wait(lambda: bool(bot.lamp_commands) and bot.lamp_commands[-1][1] is True)
                time.sleep(rng.uniform(0.0, 1.0 / tick_hz))
                t0 = time.monotonic()
                bot.set_input("estop_pressed", True)
                _wait(lambda t0=t0: bot.lamp_commands[-1][1] is False and bot.lamp_commands[-1][0] >= t0)
                latencies.append(bot.lamp_commands[-1][0] - t0)
                if drivers.lamp.commanded() is not LampState.OFF:
                    raise AssertionError("lamp still commanded on after the e-stop")
                bot.set_input("estop_pressed", False)
        finally:
            stop.set()
            thread.join()
            for drv in drivers.all():
                drv.close()
    return latencies


def bench_odometry(rate_hz: float, duration_s: float = 10.0, poll_hz: float = 20.0) -> dict[str, float]:
    context = DriverContext(clock=MonotonicClock(), config_file="bench")
    with TestBot(TestBotSettings(rate_hz=rate_hz, safety_hz=5.0, amcl_hz=5.0)) as bot:
        drive = create("drive", {"kind": "ros2"}, context)
        arrivals: list[float] = []
        with drive:
            box = drive.odom_inbox  # type: ignore[attr-defined]
            box.on_message.append(lambda msg: arrivals.append(time.monotonic()))
            _wait(lambda: box.latest().count > 0)
            published0 = bot.odom_published
            n0 = len(arrivals)
            ages: list[float] = []
            t_end = time.monotonic() + duration_s
            while time.monotonic() < t_end:
                drive.poll()
                age = box.age_s()
                if age is not None:
                    ages.append(age)
                time.sleep(1.0 / poll_hz)
            time.sleep(0.1)
            published = bot.odom_published - published0
            got = arrivals[n0:]
    gaps = [b - a for a, b in zip(got, got[1:], strict=False)]
    return {"rate_hz": rate_hz, "published": published, "received": len(got),
            "max_gap_ms": 1000 * max(gaps), "age_p95_ms": 1000 * _pct(ages, 95), "age_max_ms": 1000 * max(ages)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--trials", type=int, default=200)
    args = parser.parse_args()
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} {os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')}")
    print(f"{'e-stop -> lamp off':28} {'trials':>6} {'p50 ms':>8} {'p95 ms':>8} {'max ms':>8} {'target':>10}")
    for hz in (20.0, 50.0):
        lat = [1000 * v for v in bench_estop(hz, args.trials)]
        p95 = _pct(lat, 95)
        verdict = "p95<100 ok" if p95 < 100 else "p95 MISSED"
        print(f"{f'tick {hz:g} Hz':28} {len(lat):6d} {statistics.median(lat):8.1f} {p95:8.1f} {max(lat):8.1f}"
              f" {verdict:>10}")
    print()
    print(f"{'odometry (poll 20 Hz, 10 s)':28} {'pub':>6} {'recv':>6} {'max gap ms':>11} {'age p95 ms':>11}"
          f" {'age max ms':>11}")
    for rate in (50.0, 200.0):
        r = bench_odometry(rate)
        print(f"{f'odom {rate:g} Hz':28} {int(r['published']):6d} {int(r['received']):6d} {r['max_gap_ms']:11.1f}"
              f" {r['age_p95_ms']:11.1f} {r['age_max_ms']:11.1f}")


if __name__ == "__main__":
    main()
