"""Load on ``uvc serve`` (issue 16's acceptance): 50 clients polling the fleet status at
10 Hz for 60 s against running dry-run missions, two robots' at once.

The server (uvicorn on an ephemeral loopback port, credentials on) runs in this
process; each robot's mission runs in its own process (:mod:`mission.robot_process`), as
under ``uvc serve``, paced to real time (``speed = 1``: one sim second per wall second,
ticking as on a robot). ``--robots 2`` (the default) runs two missions at once, ``uvc1``
and ``uvc2``, both in the test room; the clients poll the robots in turn. The 50
clients are threads of another process, each with its own keep-alive connection and
HTTP basic credentials, as Open-RMF's adapter polls. Two windows of ``--seconds`` each,
the first without load, the second with it, measure each mission's tick period (wall
time between tick starts, as its process reports every tick: ``MissionSpec.tick_probe``)
and ``uvc1``'s lamp-off latency: a ``POST /uvc/v1/robots/uvc1/pause`` sent at t0 until
the first tick after which its lamp driver reads commanded off (the child's own clock
time of that tick; CLOCK_MONOTONIC is one clock for every process), then ``resume``
and the re-arming (clear time, countdown) before the next sample. Printed: the clients'
requests, errors, p50 / p99 / max latency, and both windows' tick periods and lamp-off
latency side by side.

    python benchmarks/bench_fleet_api.py [--clients 50] [--hz 10] [--seconds 60] [--robots 2]
"""

from __future__ import annotations

import argparse
import base64
import bisect
import http.client
import json
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mission.auth import load_credentials  # noqa: E402
from mission.serve import make_server  # noqa: E402
from mission.site import load_site  # noqa: E402

USER, PASSWORD = "bench", "bench-password"
ROBOT = "uvc1"  #: the robot whose lamp-off latency is measured
ROBOTS = ("uvc1", "uvc2")


def _site(folder: Path, robots: int) -> Path:
    creds = folder / "credentials.toml"
    fd = os.open(creds, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(f'user = "{USER}"\npassword = "{PASSWORD}"\n')
    site = folder / "SITE.toml"
    site.write_text(f"""
[site]
runs_dir = "runs"
[api]
credentials = "credentials.toml"
[rooms.test_room]
mission = "{REPO / 'sim_fixtures' / 'missions' / 'test_room.toml'}"
""" + "".join(f"""
[robots.{name}]
dry_run = true
speed = 1.0
start = [1.0, 1.0, 0.0]
""" for name in ROBOTS[:robots]))
    return site


def _auth() -> dict[str, str]:
    token = base64.b64encode(f"{USER}:{PASSWORD}".encode()).decode()
    return {"Authorization": f"Basic {token}"}


def _request(conn: http.client.HTTPConnection, method: str, path: str, body: Any = None) -> tuple[int, Any]:
    headers = _auth()
    data = None
    if body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    conn.request(method, path, body=data, headers=headers)
    r = conn.getresponse()
    return r.status, json.loads(r.read() or b"null")


def _client(port: int, robot: str, hz: float, seconds: float, start_at: float, out: list[Any]) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    latencies: list[float] = []
    errors: list[str] = []
    period = 1.0 / hz
    n = 0
    while True:
        slot = start_at + n * period
        if slot >= start_at + seconds:
            break
        pause = slot - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        t0 = time.perf_counter()
        try:
            status, body = _request(conn, "GET", f"/open-rmf/rmf_demos_fm/status?robot_name={robot}")
            if status != 200 or not body.get("success"):
                errors.append(f"HTTP {status}: {str(body)[:80]}")
        except Exception as err:  # counted, and the connection made again
            errors.append(f"{type(err).__name__}: {err}")
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        latencies.append(time.perf_counter() - t0)
        n += 1
    conn.close()
    out.append((latencies, errors))


def load_process(port: int, robots: list[str], clients: int, hz: float, seconds: float, queue: Any) -> None:
    """The clients, in their own process (their CPU is not the server's GIL); client i
    polls robot i modulo the robots."""
    start_at = time.monotonic() + 0.2
    queue.put("ready")
    results: list[Any] = []
    threads = [threading.Thread(target=_client, args=(port, robots[i % len(robots)], hz, seconds,
                                                      start_at + i * (1.0 / hz) / clients, results))
               for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    latencies = [x for lat, _ in results for x in lat]
    errors = [e for _, errs in results for e in errs]
    queue.put((latencies, errors))


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))] if s else float("nan")


class Probe:
    """Tick times of a robot's running mission, and its lamp, as its process reports them."""

    def __init__(self, server: Any, robot: str) -> None:
        agent = server.fleet.agents[robot]
        while agent.activity is None:
            time.sleep(0.01)
        self.controller = agent.activity.controller

    def lamp_on(self) -> bool:
        ticks = self.controller.ticks
        return bool(ticks and ticks[-1][1])

    def lamp_off_after(self, t0: float) -> float | None:
        """The time of the first tick at or after ``t0`` after which the lamp read
        commanded off (None: none yet)."""
        ticks = self.controller.ticks
        first = bisect.bisect_left(ticks, (t0, False))
        for t, on in ticks[first:]:
            if not on:
                return float(t)
        return None

    def periods(self, t0: float, t1: float) -> list[float]:
        window = [t for t, _ in self.controller.ticks if t0 <= t <= t1]
        return [b - a for a, b in zip(window, window[1:], strict=False)]


def _control(port: int, method: str, path: str, body: Any = None) -> tuple[int, Any]:
    """A command on a connection of its own (uvicorn closes idle keep-alive connections)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    try:
        return _request(conn, method, path, body)
    finally:
        conn.close()


def lamp_off_samples(probe: Probe, port: int, until: float) -> list[float]:
    """Pause -> lamp commanded off (s), then resume and wait for the re-armed lamp; repeated."""
    samples: list[float] = []
    while time.monotonic() < until:
        deadline = time.monotonic() + 30.0
        while not probe.lamp_on():
            if time.monotonic() > deadline:
                raise RuntimeError("the lamp did not come on within 30 s")
            time.sleep(0.002)
        if time.monotonic() > until - 1.0:
            break
        t0 = time.monotonic()
        status, _ = _control(port, "POST", f"/uvc/v1/robots/{ROBOT}/pause")
        while (off := probe.lamp_off_after(t0)) is None:
            time.sleep(0.0005)
        samples.append(off - t0)
        if status != 200:
            raise RuntimeError(f"pause: HTTP {status}")
        time.sleep(0.5)
        status, _ = _control(port, "POST", f"/uvc/v1/robots/{ROBOT}/resume")
        if status != 200:
            raise RuntimeError(f"resume: HTTP {status}")
    return samples


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--robots", type=int, choices=(1, 2), default=2, help="missions running at once")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("UVC_LOCK_DIR", str(Path(tmp) / "locks"))
        site = load_site(_site(Path(tmp), args.robots))
        server = make_server(site, load_credentials(Path(tmp) / "credentials.toml"), host="127.0.0.1", port=0)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while server.bound is None:
            time.sleep(0.01)
        port = server.bound[1]
        try:
            rows = _measure(server, port, args)
        finally:
            for name in site.robots:
                _control(port, "POST", f"/uvc/v1/robots/{name}/abort")
            for name in site.robots:
                server.fleet.agents[name].wait_idle(60.0)
            server.should_exit = True
            thread.join(20)
            server.fleet.shutdown()
    if rows is None:
        return 1
    _print(rows, args)
    return 0


def _measure(server: Any, port: int, args: argparse.Namespace) -> dict[str, dict[str, Any]] | None:
    robots = list(server.fleet.agents)
    for cmd, name in enumerate(robots, start=1):
        server.fleet.agents[name].tick_probe = True
        t = time.perf_counter()
        status, reply = _control(port, "POST",
                                 f"/open-rmf/rmf_demos_fm/start_activity?robot_name={name}&cmd_id={cmd}",
                                 {"activity": "disinfect", "label": "test_room"})
        if status != 200 or not reply["success"]:
            print(f"start_activity {name} failed: {status} {reply}", file=sys.stderr)
            return None
        print(f"start_activity {name} (plan + prepare): {time.perf_counter() - t:.1f} s", file=sys.stderr)
    probes = {name: Probe(server, name) for name in robots}
    probe = probes[ROBOT]
    rows: dict[str, dict[str, Any]] = {}
    for label, load in (("no load", False), (f"{args.clients} clients x {args.hz:g} Hz", True)):
        queue: Any = None
        proc = None
        if load:
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            proc = ctx.Process(target=load_process, args=(port, robots, args.clients, args.hz, args.seconds, queue))
            proc.start()
            if queue.get(timeout=60) != "ready":
                raise RuntimeError("the load process did not start")
            time.sleep(0.2)
        t0 = time.monotonic()
        print(f"window {label}: {args.seconds:.0f} s", file=sys.stderr)
        offs = lamp_off_samples(probe, port, t0 + args.seconds)
        t1 = time.monotonic()
        row: dict[str, Any] = {"periods": {n: p.periods(t0, t1) for n, p in probes.items()}, "offs": offs}
        if proc is not None:
            row["latencies"], row["errors"] = queue.get(timeout=args.seconds + 60)
            proc.join(30)
        rows[label] = row
    return rows


def _print(rows: dict[str, dict[str, Any]], args: argparse.Namespace) -> None:
    loaded = rows[list(rows)[1]]
    lat = loaded["latencies"]
    print()
    print(f"status polling: {len(lat)} requests from {args.clients} clients at {args.hz:g} Hz for"
          f" {args.seconds:g} s; errors {len(loaded['errors'])}"
          + (f" (first: {loaded['errors'][0]})" if loaded["errors"] else ""))
    print(f"latency: p50 {1e3 * _pct(lat, 0.5):.1f} ms, p99 {1e3 * _pct(lat, 0.99):.1f} ms,"
          f" max {1e3 * max(lat):.1f} ms; throughput {len(lat) / args.seconds:.0f} req/s")
    print()
    print(f"| window | robot | ticks | tick period p50 | p99 | max | lamp-off samples ({ROBOT}) | lamp-off p50 | max |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, row in rows.items():
        o = row["offs"]
        for name, p in row["periods"].items():
            off = (f"{len(o)} | {1e3 * statistics.median(o):.1f} ms | {1e3 * max(o):.1f} ms" if name == ROBOT and o
                   else " | | ")
            print(f"| {label} | {name} | {len(p) + 1} | {1e3 * statistics.median(p):.1f} ms |"
                  f" {1e3 * _pct(p, 0.99):.1f} ms | {1e3 * max(p):.1f} ms | {off} |")


if __name__ == "__main__":
    sys.exit(main())
