"""``uvc console --remote``: the console's controller over ``uvc serve``'s API
(:class:`mission.remote.RemoteController`), against a real server running a paced
dry-run mission, and the console itself (Textual pilot) on it."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mission.auth import Credentials
from mission.console import ConsoleApp
from mission.remote import RemoteController, RemoteError
from mission.snapshot import MissionSnapshot, StopView

from .fleet_rig import PASSWORD, TOKEN, USER, FleetClient, Running, running_server, write_site

ROBOTS = """
[robots.remote1]
dry_run = true
speed = 100.0
start = [1.0, 1.0, 0.0]
"""
CREDS = Credentials(token=TOKEN)


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    with running_server(write_site(tmp_path_factory.mktemp("site"), rooms="", robots=ROBOTS)) as running:
        yield running


def test_no_mission_yet_and_wrong_credentials_are_one_line(served: Running) -> None:
    with pytest.raises(RemoteError, match="remote1 has run no mission yet"):
        RemoteController(served.base, "remote1", CREDS)
    with pytest.raises(RemoteError, match="401: the server refused the credentials"):
        RemoteController(served.base, "remote1", Credentials(user=USER, password=PASSWORD + "x"))
    with pytest.raises(RemoteError, match="cannot reach uvc serve"):
        RemoteController("http://127.0.0.1:9", "remote1", CREDS, timeout_s=1.0)


def test_the_remote_controller_follows_and_commands_the_mission(served: Running,
                                                                caplog: pytest.LogCaptureFixture) -> None:
    with served.client() as http:
        assert FleetClient(http).start_activity("remote1", 1, "disinfect", "test_room")["success"] is True
    remote = RemoteController(served.base, "remote1", Credentials(user=USER, password=PASSWORD), poll_hz=20.0)
    try:
        remote.start()
        local = served.server.fleet.agents["remote1"].activity
        assert local is not None
        assert remote.static == local.controller.static  # the room, the legs, the names
        snap = remote.wait_for(lambda s: s.lamp_commanded == "on", timeout_s=30.0)
        assert isinstance(snap, MissionSnapshot) and all(isinstance(s, StopView) for s in snap.stops)
        assert snap.current_stop is not None and not snap.finished and not remote.finished()
        with caplog.at_level(logging.WARNING, logger="mission.remote"):
            remote.send("arm")  # never sent: the server's missions confirm by their policy
        assert "'arm' is not sent" in caplog.text
        remote.send("pause")
        snap = remote.wait_for(lambda s: s.paused and s.lamp_commanded == "off", timeout_s=3.0)
        assert snap is not None and "paused by operator" in snap.hazards
        remote.send("abort")
        snap = remote.wait_for(lambda s: s.outcome is not None, timeout_s=60.0)
        assert snap is not None and snap.outcome is not None and snap.outcome.startswith("aborted")
        assert remote.finished()
        assert snap.lamp_commanded == "off"
    finally:
        remote.shutdown()
    served.server.fleet.agents["remote1"].wait_idle(30.0)


@pytest.mark.asyncio
async def test_the_console_over_the_api_pauses_and_resumes_the_server_s_mission(served: Running,
                                                                                tmp_path: Path) -> None:
    with served.client() as http:
        assert FleetClient(http).start_activity("remote1", 2, "disinfect", "test_room")["success"] is True
    remote = RemoteController(served.base, "remote1", CREDS, poll_hz=20.0)
    app = ConsoleApp(remote)
    agent = served.server.fleet.agents["remote1"]
    try:
        async with app.run_test(size=(100, 30)) as pilot:
            deadline = time.monotonic() + 30.0
            while not ((s := remote.latest()) is not None and s.lamp_commanded == "on"):
                assert time.monotonic() < deadline
                await pilot.pause(0.05)
            await pilot.press("p")
            deadline = time.monotonic() + 3.0
            while not (agent.snapshot() is not None and agent.snapshot().paused):  # type: ignore[union-attr]
                assert time.monotonic() < deadline, "the pause did not reach the server's mission"
                await pilot.pause(0.05)
            await pilot.press("r")
            deadline = time.monotonic() + 3.0
            while agent.snapshot() is not None and agent.snapshot().paused:  # type: ignore[union-attr]
                assert time.monotonic() < deadline, "the resume did not reach the server's mission"
                await pilot.pause(0.05)
    finally:
        remote.shutdown()
    # the console went away: the mission goes on, on the server
    assert agent.activity is not None and agent.activity.cmd_id == 2
    with served.client() as http:
        assert http.post("/uvc/v1/robots/remote1/abort").status_code == 200
    assert agent.wait_idle(60.0)
