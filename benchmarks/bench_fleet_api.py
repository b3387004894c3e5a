"""Load on ``uvc serve`` (issue 16's acceptance): 50 clients polling the fleet status at
10 Hz for 60 s against a running dry-run mission.

The server (uvicorn on an ephemeral loopback port, credentials on) and the mission run
in this process, the mission paced to real time (``speed = 1``: one sim second per wall
second, ticking as on a robot); the 50 clients are threads of a child process, each
with its own keep-alive connection and HTTP basic credentials, as Open-RMF's adapter
polls. Two windows of ``--seconds`` each, the first without load, the second with it,
measure the mission's tick period (wall time between tick starts) and its lamp-off
latency: a ``POST /uvc/v1/robots/R/pause`` sent at t0 until the lamp driver reads
commanded off, then ``resume`` and the re-arming (clear time, countdown) before the next
sample. Printed: the clients' requests, errors, p50 / p99 / max latency, and both
windows' tick period and lamp-off latency side by side.

    python benchmarks/bench_fleet_api.py [--clients 50] [--hz 10] [--seconds 60]
"""

from __future__ import annotations

import argparse
import base64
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
ROBOT = "uvc1"


def _site(folder: Path) -> Path:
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
[robots.{ROBOT}]
dry_run = true
speed = 1.0
start = [1.0, 1.0, 0.0]
""")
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


def _client(port: int, hz: float, seconds: float, start_at: float, out: list[Any]) -> None:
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
            status, body = _request(conn, "GET", f"/open-rmf/rmf_demos_fm/status?robot_name={ROBOT}")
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


def load_process(port: int, clients: int, hz: float, seconds: float, queue: Any) -> None:
    """The clients, in their own process (their CPU is not the server's GIL)."""
    start_at = time.monotonic() + 0.2
    queue.put("ready")
    results: list[Any] = []
    threads = [threading.Thread(target=_client, args=(port, hz, seconds, start_at + i * (1.0 / hz) / clients,
                                                      results)) for i in range(clients)]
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
    """Tick times of the running mission, and its lamp."""

    def __init__(self, server: Any) -> None:
        agent = server.fleet.agents[ROBOT]
        while agent.activity is None:
            time.sleep(0.01)
        self.mission = agent.activity.controller.mission
        self.ticks: list[float] = []
        ticker = self.mission.ticker
        tick = ticker.tick

        def timed() -> Any:
            self.ticks.append(time.monotonic())
            return tick()

        ticker.tick = timed

    def lamp_on(self) -> bool:
        return bool(self.mission.ctx.drivers.lamp.commanded().value == "on")

    def periods(self, t0: float, t1: float) -> list[float]:
        window = [t for t in self.ticks if t0 <= t <= t1]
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
        t0 = time.perf_counter()
        status, _ = _control(port, "POST", f"/uvc/v1/robots/{ROBOT}/pause")
        while probe.lamp_on():
            time.sleep(0.0005)
        samples.append(time.perf_counter() - t0)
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
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("UVC_LOCK_DIR", str(Path(tmp) / "locks"))
        site = load_site(_site(Path(tmp)))
        server = make_server(site, load_credentials(Path(tmp) / "credentials.toml"), host="127.0.0.1", port=0)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        while server.bound is None:
            time.sleep(0.01)
        port = server.bound[1]
        try:
            rows = _measure(server, port, args)
        finally:
            _control(port, "POST", f"/uvc/v1/robots/{ROBOT}/abort")
            server.fleet.agents[ROBOT].wait_idle(60.0)
            server.should_exit = True
            thread.join(20)
            server.fleet.shutdown()
    if rows is None:
        return 1
    _print(rows, args)
    return 0


def _measure(server: Any, port: int, args: argparse.Namespace) -> dict[str, dict[str, Any]] | None:
    t = time.perf_counter()
    status, reply = _control(port, "POST", f"/open-rmf/rmf_demos_fm/start_activity?robot_name={ROBOT}&cmd_id=1",
                             {"activity": "disinfect", "label": "test_room"})
    if status != 200 or not reply["success"]:
        print(f"start_activity failed: {status} {reply}", file=sys.stderr)
        return None
    print(f"start_activity (plan + prepare): {time.perf_counter() - t:.1f} s", file=sys.stderr)
    probe = Probe(server)
    rows: dict[str, dict[str, Any]] = {}
    for label, load in (("no load", False), (f"{args.clients} clients x {args.hz:g} Hz", True)):
        queue: Any = None
        proc = None
        if load:
            ctx = mp.get_context("spawn")
            queue = ctx.Queue()
            proc = ctx.Process(target=load_process, args=(port, args.clients, args.hz, args.seconds, queue))
            proc.start()
            if queue.get(timeout=60) != "ready":
                raise RuntimeError("the load process did not start")
            time.sleep(0.2)
        t0 = time.monotonic()
        print(f"window {label}: {args.seconds:.0f} s", file=sys.stderr)
        offs = lamp_off_samples(probe, port, t0 + args.seconds)
        t1 = time.monotonic()
        row: dict[str, Any] = {"periods": probe.periods(t0, t1), "offs": offs}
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
    print("| window | ticks | tick period p50 | p99 | max | lamp-off samples | lamp-off p50 | max |")
    print("|---|---|---|---|---|---|---|---|")
    for label, row in rows.items():
        p, o = row["periods"], row["offs"]
        print(f"| {label} | {len(p) + 1} | {1e3 * statistics.median(p):.1f} ms | {1e3 * _pct(p, 0.99):.1f} ms |"
              f" {1e3 * max(p):.1f} ms | {len(o)} | {1e3 * statistics.median(o):.1f} ms |"
              f" {1e3 * max(o):.1f} ms |")


if __name__ == "__main__":
    sys.exit(main())
