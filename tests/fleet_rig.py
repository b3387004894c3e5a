"""A real ``uvc serve`` for the fleet tests: uvicorn on an ephemeral loopback port, in a
thread of the test process, and a client written from the Open-RMF contract (the URLs
``rmf_demos_fleet_adapter``'s ``RobotClientAPI`` builds, with HTTP basic credentials as
its ``robot_config.user`` / ``password`` carry)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx

from mission.auth import Credentials, load_credentials
from mission.serve import Server, make_server
from mission.site import SiteConfig, load_site

from .conftest import FIXTURES

USER, PASSWORD, TOKEN = "rmf", "s3cret-pw", "t0ken-abc"
MISSIONS = FIXTURES / "missions"


def write_credentials(folder: Path, mode: int = 0o600) -> Path:
    """A credentials file made as the README says (private from the start)."""
    path = folder / "credentials.toml"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(f'token = "{TOKEN}"\nuser = "{USER}"\npassword = "{PASSWORD}"\n')
    os.chmod(path, mode)
    return path


def _attended_mission(folder: Path) -> Path:
    """The test room with nobody to confirm it clear: a headless run refuses it."""
    text = (MISSIONS / "test_room.toml").read_text(encoding="utf-8")
    text = text.replace("unattended = true", "unattended = false").replace('name = "test_room"', 'name = "attended"')
    text = text.replace('"../maps/test_room.geojson"', f'"{FIXTURES / "maps" / "test_room.geojson"}"')
    path = folder / "attended.toml"
    path.write_text(text, encoding="utf-8")
    return path


def write_site(folder: Path, robots: str | None = None, *, preplan: bool = False, rooms: str | None = None) -> Path:
    """A site of the test room (the HRI Lab and a room nobody can confirm, never run) in
    ``folder``, runs under it; no plans made ahead unless ``preplan`` (the HRI Lab's takes long)."""
    path = folder / "SITE.toml"
    path.write_text(
        f"""
[site]
name = "test_site"
runs_dir = "runs"
preplan = {"true" if preplan else "false"}

[api]
credentials = "credentials.toml"

[rooms.test_room]
mission = "{MISSIONS / 'test_room.toml'}"
""" + (rooms if rooms is not None else f"""
[rooms.hri_lab]
mission = "{MISSIONS / 'hri_lab.toml'}"

[rooms.attended]
mission = "{_attended_mission(folder)}"
""") + (robots or """
[robots.uvc1]
dry_run = true
start = [1.0, 1.0, 0.0]

[robots.uvc2]
dry_run = true
start = [0.6, 0.6, 0.0]

[robots.slow]
dry_run = true
speed = 100.0
start = [1.0, 1.0, 0.0]
"""), encoding="utf-8")
    write_credentials(folder)
    return path


class Running:
    def __init__(self, server: Server, site: SiteConfig) -> None:
        self.server = server
        self.site = site
        if server.bound is None:
            raise RuntimeError("the server did not bind")
        host, port = server.bound
        self.base = f"http://{host}:{port}"

    def client(self, auth: Any = (USER, PASSWORD)) -> httpx.Client:
        return httpx.Client(base_url=self.base, auth=auth, timeout=30.0)


@contextmanager
def running_server(site_file: Path) -> Iterator[Running]:
    site = load_site(site_file)
    creds: Credentials = load_credentials(Path(site.api.credentials or ""))
    server = make_server(site, creds, host="127.0.0.1", port=0)
    thread = threading.Thread(target=server.run, name="uvicorn", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20.0
    while server.bound is None and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    try:
        yield Running(server, site)
    finally:
        server.should_exit = True
        thread.join(20.0)
        server.fleet.shutdown()


class FleetClient:
    """Open-RMF's fleet adapter client, from the contract: the same URLs and bodies."""

    PREFIX = "/open-rmf/rmf_demos_fm"

    def __init__(self, http: httpx.Client) -> None:
        self.http = http

    def status(self, robot_name: str | None = None) -> dict[str, Any]:
        url = f"{self.PREFIX}/status" + ("" if robot_name is None else f"?robot_name={robot_name}")
        r = self.http.get(url)
        r.raise_for_status()
        return dict(r.json())

    def navigate(self, robot_name: str, cmd_id: int, pose: list[float], map_name: str,
                 speed_limit: float = 0.0) -> dict[str, Any]:
        r = self.http.post(f"{self.PREFIX}/navigate?robot_name={robot_name}&cmd_id={cmd_id}",
                           json={"map_name": map_name, "destination": {"x": pose[0], "y": pose[1], "yaw": pose[2]},
                                 "speed_limit": speed_limit})
        r.raise_for_status()
        return dict(r.json())

    def start_activity(self, robot_name: str, cmd_id: int, activity: str, label: str) -> dict[str, Any]:
        r = self.http.post(f"{self.PREFIX}/start_activity?robot_name={robot_name}&cmd_id={cmd_id}",
                           json={"activity": activity, "label": label})
        r.raise_for_status()
        return dict(r.json())

    def stop(self, robot_name: str, cmd_id: int) -> dict[str, Any]:
        r = self.http.get(f"{self.PREFIX}/stop_robot?robot_name={robot_name}&cmd_id={cmd_id}")
        r.raise_for_status()
        return dict(r.json())

    def stop_running(self, robot_name: str, running_cmd_id: int, stop_cmd_id: int) -> dict[str, Any]:
        r = self.http.get(f"{self.PREFIX}/stop_robot/?robot_name={robot_name}"
                          f"&running_cmd_id={running_cmd_id}&stop_cmd_id={stop_cmd_id}")
        r.raise_for_status()
        return dict(r.json())

    def wait_completed(self, robot_name: str, cmd_id: int, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while True:
            data = self.status(robot_name)["data"]
            if data["last_completed_request"] == cmd_id:
                return dict(data)
            if time.monotonic() > deadline:
                raise AssertionError(f"{robot_name}: cmd {cmd_id} not completed in {timeout_s} s: {data}")
            time.sleep(0.1)
