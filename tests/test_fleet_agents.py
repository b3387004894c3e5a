"""Several robots' missions at once under one ``uvc serve``, each in its own process
(:mod:`mission.robot_process`): two robots disinfect at the same time with independent
hazards, and the lamp is off on every way out across the process boundary (the server
stopped by SIGTERM / SIGINT, the server SIGKILLed, a robot's process SIGKILLed, a
server shutdown), checked in the runs' journals and the lamp driver's last reading."""

from __future__ import annotations

import functools
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from drivers.sim.scenario import ScenarioError
from mission.config import load_config
from mission.errors import ConfigError
from mission.plan import prepare_plan
from mission.site import check_site, load_site

from .conftest import FIXTURES, REPO
from .fleet_rig import PASSWORD, USER, FleetClient, Running, running_server, write_credentials, write_site
from .test_nights_startup import tiny_mission

DOOR = FIXTURES / "scenarios" / "door_open_mid_dwell.toml"


def _robots(*entries: tuple[str, float | None, Path | None]) -> str:
    out = []
    for name, speed, scenario in entries:
        out.append(f"[robots.{name}]\ndry_run = true\nstart = [1.0, 1.0, 0.0]\n"
                   + ("" if speed is None else f"speed = {speed}\n")
                   + ("" if scenario is None else f'scenario = "{scenario}"\n'))
    return "\n".join(out)


#: the tiny room's dose lowered (1206 -> 100 J/m^2): 520 s of mission time, 2 s of wall time unpaced
LOW_DOSE = {"warmup_s = 5.0": "warmup_s = 5.0\ndose_j_m2 = 100.0"}


@pytest.fixture(scope="module")
def tiny_plan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny room's plan, made once for this module's sites (a plan is checked by its
    hash of the inputs, not their paths: each site's rooms take it as their shared plan)."""
    folder = tmp_path_factory.mktemp("tiny_plan")
    prepare_plan(load_config(tiny_mission(folder, replace=LOW_DOSE)), folder / "run")
    assert (folder / "run" / "plan" / "plan.json").is_file()
    return folder / "run" / "plan"


def _tiny_site(folder: Path, robots: str, plan: Path) -> Path:
    """A site of two tiny rooms (3 x 2 m each: run in a few seconds), ``tiny`` and
    ``tiny_b``, their shared plan ``plan``, and ``robots``."""
    rooms = ""
    for label in ("tiny", "tiny_b"):
        mission = tiny_mission(folder / label, replace=LOW_DOSE)
        rooms += f'\n[rooms.{label}]\nmission = "{mission}"\n'
        shutil.copytree(plan, folder / "runs" / "_plans" / label / "plan")
    return write_site(folder, rooms=rooms, robots=robots)


def _door_scenario(folder: Path) -> Path:
    """The door opens half-way through the dwell at stop 3, for 150 s of mission time
    (1.5 s of wall time at speed 100)."""
    path = folder / "door.toml"
    path.write_text('name = "door at stop 3"\n\n[[event]]\nat_stop = 3\nat_dwell_frac = 0.5\nkind = "door_open"\n'
                    "duration_s = 150.0\n")
    return path


def _start(http: httpx.Client, starts: list[tuple[str, int, str]]) -> None:
    """Each room planned once (``action_paths``: the shared plan the robots' starts copy),
    then every ``(robot, cmd_id, room)`` started at the same time, each from its own client."""
    for room in sorted({room for _, _, room in starts}):
        assert http.get("/open-rmf/rmf_demos_fm/action_paths",
                        params={"activity": "disinfect", "label": room}).json()["success"] is True
    replies: dict[str, dict[str, Any]] = {}

    def one(name: str, cmd: int, room: str) -> None:
        with httpx.Client(base_url=str(http.base_url), auth=(USER, PASSWORD), timeout=60.0) as own:
            replies[name] = FleetClient(own).start_activity(name, cmd, "disinfect", room)

    threads = [threading.Thread(target=one, args=start) for start in starts]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60.0)
    assert all(replies[name]["success"] is True for name, _, _ in starts), replies


def _lamp_on(http: httpx.Client, name: str) -> bool:
    mission = http.get(f"/uvc/v1/robots/{name}/progress").json()["mission"]
    return mission is not None and mission["lamp"]["commanded"] == "on"


def _journal(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(t) for t in (run_dir / "journal.jsonl").read_text().splitlines() if t.strip()]


def _names(journal: list[dict[str, Any]]) -> list[str]:
    return [str(e["event"]) for e in journal]


def _until(what: str, test: Callable[[], Any], timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        value = test()
        if value:
            return value
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (our own child, not reaped yet) is dead too
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _lamp_off_at_the_end(journal: list[dict[str, Any]]) -> None:
    """The run switched the lamp on, and its last lamp event is the lamp off."""
    lamp = [e["event"] for e in journal if e["event"] in ("lamp_on", "lamp_off")]
    assert lamp and lamp[0] == "lamp_on" and lamp[-1] == "lamp_off", lamp


# ----------------------------------------------------------------- two robots at once
@pytest.fixture(scope="module")
def two(tmp_path_factory: pytest.TempPathFactory, tiny_plan: Path) -> Iterator[Running]:
    folder = tmp_path_factory.mktemp("two")
    site = _tiny_site(folder, _robots(("door", 100.0, _door_scenario(folder)), ("calm", 100.0, None)), tiny_plan)
    with running_server(site) as running:
        yield running


def test_two_robots_disinfect_two_rooms_at_the_same_time_with_independent_hazards(two: Running) -> None:
    fleet = two.server.fleet
    with two.client() as http:
        rmf = FleetClient(http)

        def progress(name: str) -> dict[str, Any]:
            return dict(http.get(f"/uvc/v1/robots/{name}/progress").json())

        _start(http, [("calm", 202, "tiny"), ("door", 101, "tiny_b")])
        # both running at once, each in a process of its own (neither the server's)
        assert [progress(n)["state"] for n in ("door", "calm")] == ["disinfecting", "disinfecting"]
        pids = {n: fleet.agents[n].activity.controller.child_pid for n in ("door", "calm")}  # type: ignore[union-attr]
        assert len(set(pids.values()) | {os.getpid()}) == 3

        def held() -> dict[str, Any] | None:
            p = progress("door")
            return p if p["mission"] is not None and "door open" in p["mission"]["hazards"] else None

        # the door opens in one robot's room only: its lamp goes off, not the other's
        seen = _until("the door robot held by its open door", held, timeout_s=30.0)
        assert seen["mission"]["lamp"]["commanded"] == "off"
        calm_seen = []
        while held() is not None:
            calm = progress("calm")
            assert calm["mission"] is None or "door open" not in calm["mission"]["hazards"], calm["mission"]
            calm_seen.append(None if calm["mission"] is None else calm["mission"]["lamp"]["commanded"])
        assert "on" in calm_seen, calm_seen
        rmf.wait_completed("door", 101, timeout_s=60.0)
        rmf.wait_completed("calm", 202, timeout_s=60.0)
        reports = {n: http.get(f"/uvc/v1/robots/{n}/report").json() for n in ("door", "calm")}
    runs = Path(two.site.site.runs_dir)
    rooms = {"door": "tiny_b", "calm": "tiny"}
    for name, cmd in (("door", 101), ("calm", 202)):
        last = fleet.agents[name].last_run
        assert last is not None and last.cmd_id == cmd and last.outcome == "complete", last
        assert (runs / name / rooms[name] / "report.json").is_file()
        assert reports[name]["outcome"] == "complete" and reports[name]["audit"]["audited_coverage_pct"] >= 99.9
        assert reports[name]["plan_source"] == "cache"  # the module's plan, taken as the room's shared plan
        assert last.snapshot is not None and last.snapshot.lamp_state == "off"  # the driver's last reading
    door, calm_j = _journal(runs / "door" / "tiny_b"), _journal(runs / "calm" / "tiny")
    assert [e["pid"] for e in door if e["event"] == "run_started"] == [pids["door"]]
    assert [e["pid"] for e in calm_j if e["event"] == "run_started"] == [pids["calm"]]
    # the runs overlapped in time
    span = {n: (j[0]["wall"], j[-1]["wall"]) for n, j in (("door", door), ("calm", calm_j))}
    assert span["door"][0] < span["calm"][1] and span["calm"][0] < span["door"][1], span
    # hazards: the scripted door in one run only
    assert [e["kind"] for e in door if e["event"] == "sim_event"] == ["door_open", "door_close"]
    assert [e["cause"] for e in door if e["event"] == "interrupted"] == ["door open"]
    assert "sim_event" not in _names(calm_j) and "interrupted" not in _names(calm_j)
    assert reports["door"]["interruptions"][0]["cause"] == "door open" and reports["calm"]["interruptions"] == []
    # while the door robot's lamp was off for its open door, the other robot was dosing
    held_from = next(e["wall"] for e in door if e["event"] == "interrupted")
    held_to = next(e["wall"] for e in door if e["event"] == "interruption_cleared")
    assert any(held_from <= e["wall"] <= held_to for e in calm_j if e["event"] == "credit")
    # each run.log holds its own process's lines only
    door_log = (runs / "door" / "tiny_b" / "run.log").read_text()
    calm_log = (runs / "calm" / "tiny" / "run.log").read_text()
    assert "door: disinfect tiny_b (cmd 101)" in door_log and "calm" not in door_log
    assert "calm: disinfect tiny (cmd 202)" in calm_log and "door" not in calm_log
    assert "calm: disinfection of tiny ended: complete" in calm_log


def test_the_two_robots_warnings_reach_the_server_s_log_with_their_names(two: Running,
                                                                        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    with two.client() as http:
        rmf = FleetClient(http)
        _start(http, [("door", 103, "tiny"), ("calm", 204, "tiny")])
        # an abort through the API reaches each robot's process (it logs the command)
        assert http.post("/uvc/v1/robots/door/abort").status_code == 200
        assert http.post("/uvc/v1/robots/calm/abort").status_code == 200
        rmf.wait_completed("door", 103, timeout_s=30.0)
        rmf.wait_completed("calm", 204, timeout_s=30.0)
    forwarded = [r.getMessage() for r in caplog.records if r.name == "mission.robot_process"]
    for name in ("door", "calm"):
        assert f"robot {name}: mission.robot_process: operator abort through the API" in forwarded, forwarded
        last = two.server.fleet.agents[name].last_run
        assert last is not None and last.outcome.startswith("aborted") and last.code == 11


def test_a_start_waits_for_the_robot_s_plan_lock_of_the_room_before_its_process_prepares(two: Running) -> None:
    # the lock Fleet.preplan holds while it makes the plan: the robot's process prepares
    # (and plans) only once the server has it
    agent = two.server.fleet.agents["calm"]
    journal = Path(two.site.site.runs_dir) / "calm" / "tiny_b" / "journal.jsonl"
    assert not journal.exists()
    replies: list[dict[str, Any]] = []
    with two.client() as http:
        with agent.fleet_plan_lock("tiny_b"):
            def start() -> None:
                with two.client() as own:
                    replies.append(FleetClient(own).start_activity("calm", 301, "disinfect", "tiny_b"))

            starter = threading.Thread(target=start)
            starter.start()
            _until("preparing", lambda: http.get("/uvc/v1/robots/calm/progress").json()["state"] == "preparing", 5.0)
            time.sleep(0.5)
            assert not replies and not journal.exists()  # held: no mission process prepares
        starter.join(30.0)
        assert replies and replies[0]["success"] is True, replies
        assert http.post("/uvc/v1/robots/calm/abort").status_code == 200
        FleetClient(http).wait_completed("calm", 301, timeout_s=30.0)
    assert journal.exists()


# ---------------------------------------------------------------- the crash paths
def test_a_robot_s_process_killed_ends_its_mission_with_an_error_and_frees_the_robot(tmp_path: Path,
                                                                                    tiny_plan: Path) -> None:
    site = _tiny_site(tmp_path, _robots(("k1", 100.0, None), ("k2", 100.0, None)), tiny_plan)
    with running_server(site) as running, running.client() as http:
        rmf = FleetClient(http)
        fleet = running.server.fleet
        _start(http, [("k1", 7, "tiny"), ("k2", 8, "tiny")])
        _until("k1's lamp on", lambda: _lamp_on(http, "k1"), timeout_s=20.0)
        # killed once some dose is journalled (else there is nothing to resume)
        k1_journal = tmp_path / "runs" / "k1" / "tiny" / "journal.jsonl"
        _until("k1's first credited dwell", lambda: '"event":"credit"' in k1_journal.read_text(), timeout_s=20.0)
        activity = fleet.agents["k1"].activity
        assert activity is not None and activity.controller.child_pid is not None
        pid = activity.controller.child_pid
        os.kill(pid, signal.SIGKILL)
        data = rmf.wait_completed("k1", 7, timeout_s=5.0)
        assert data["destination_arrival"] is None
        progress = http.get("/uvc/v1/robots/k1/progress").json()
        assert progress["state"] == "idle"
        last = progress["last_run"]
        assert last["outcome"].startswith("error: ChildDied") and "killed by SIGKILL" in last["outcome"]
        assert last["exit_code"] == 1
        # the other robot's mission goes on, unharmed
        assert http.get("/uvc/v1/robots/k2/progress").json()["state"] == "disinfecting"
        # the robot starts again (its locks were the dead process's): the journal's resume rules apply
        again = rmf.start_activity("k1", 9, "disinfect", "tiny")
        assert again["success"] is True, again
        rmf.wait_completed("k1", 9, timeout_s=60.0)
        rmf.wait_completed("k2", 8, timeout_s=60.0)
        assert fleet.agents["k1"].last_run is not None and fleet.agents["k1"].last_run.outcome == "complete"
        assert fleet.agents["k2"].last_run is not None and fleet.agents["k2"].last_run.outcome == "complete"
    journal = _journal(tmp_path / "runs" / "k1" / "tiny")
    started = [e for e in journal if e["event"] == "run_started"]
    assert len(started) == 2 and started[0]["pid"] == pid and started[1]["resumed"] == 1, started
    assert "resume" in started[1]  # resumed the killed run under the unattended resume policy


def test_a_server_shutdown_ends_every_mission_lamp_off(tmp_path: Path, tiny_plan: Path) -> None:
    site = _tiny_site(tmp_path, _robots(("s1", 10.0, None), ("s2", 10.0, None)), tiny_plan)
    with running_server(site) as running, running.client() as http:
        fleet = running.server.fleet
        _start(http, [("s1", 1, "tiny"), ("s2", 2, "tiny")])
        for name in ("s1", "s2"):
            _until(f"{name}'s lamp on", functools.partial(_lamp_on, http, name), 20.0)
        pids = [fleet.agents[n].activity.controller.child_pid for n in ("s1", "s2")]  # type: ignore[union-attr]
        t0 = time.monotonic()
        fleet.shutdown()
        elapsed_s = time.monotonic() - t0
    assert elapsed_s < 5.0
    for name, pid in zip(("s1", "s2"), pids, strict=True):
        assert pid is not None and not _alive(pid)
        last = fleet.agents[name].last_run
        assert last is not None and last.snapshot is not None
        assert last.snapshot.lamp_state == "off" and last.snapshot.lamp_commanded == "off"
        assert last.outcome.startswith("interrupted") and "stopped" in last.outcome
        journal = _journal(tmp_path / "runs" / name / "tiny")
        _lamp_off_at_the_end(journal)
        cause = [e["cause"] for e in journal if e["event"] == "stop_requested"]
        assert cause == [f"uvc serve (pid {os.getpid()}) stopped"]
        assert _names(journal)[-2:] == ["run_ended", "journal_closed"]


def test_a_start_that_fails_after_its_process_prepared_cancels_that_process(
        tmp_path: Path, tiny_plan: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The child prepared the mission (it holds the robot's locks); the server then fails
    (here: sharing the plan). The child is cancelled, so the robot can start again."""
    import mission.agent as agent_module

    site = _tiny_site(tmp_path, _robots(("f1", 100.0, None)), tiny_plan)
    real = agent_module.share_plan
    calls: list[str] = []

    def failing_once(site_: Any, robot: str, room: str) -> None:
        calls.append(robot)
        if len(calls) == 1:
            raise OSError("disk full")
        real(site_, robot, room)

    monkeypatch.setattr(agent_module, "share_plan", failing_once)
    with running_server(site) as running, running.client() as http:
        rmf = FleetClient(http)
        first = rmf.start_activity("f1", 1, "disinfect", "tiny")
        assert first["success"] is False and "disk full" in first["msg"], first
        assert running.server.fleet.agents["f1"].activity is None
        again = rmf.start_activity("f1", 2, "disinfect", "tiny")
        assert again["success"] is True, again
        rmf.wait_completed("f1", 2, timeout_s=60.0)
        last = running.server.fleet.agents["f1"].last_run
        assert last is not None and last.outcome == "complete"
    assert calls == ["f1", "f1"]


def _serve(site: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-m", "mission", "serve", str(site), "--port", "0"], cwd=REPO,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert line.startswith("uvc serve: listening on http://127.0.0.1:"), line
    return proc, line.split(" on ", 1)[1].strip()


def _start_two_lamps_on(url: str, names: tuple[str, str]) -> None:
    with httpx.Client(base_url=url, auth=(USER, PASSWORD), timeout=30.0) as http:
        _start(http, [(name, cmd, "tiny") for cmd, name in enumerate(names)])
        for name in names:
            _until(f"{name}'s lamp on", functools.partial(_lamp_on, http, name), 20.0)


def _child_pids(runs: Path, names: tuple[str, str]) -> list[int]:
    return [int(next(e["pid"] for e in _journal(runs / n / "tiny") if e["event"] == "run_started")) for n in names]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_uvc_serve_stopped_by_a_signal_ends_every_mission_lamp_off(tmp_path: Path, tiny_plan: Path,
                                                                   signum: int) -> None:
    names = ("t1", "t2")
    proc, url = _serve(_tiny_site(tmp_path, _robots(*((n, 10.0, None) for n in names)), tiny_plan))
    try:
        _start_two_lamps_on(url, names)
        pids = _child_pids(tmp_path / "runs", names)
        proc.send_signal(signum)
        rest = proc.stderr.read() if proc.stderr is not None else ""
        assert proc.wait(20) == 130
        assert rest.strip().splitlines()[-1] == f"uvc: interrupted by {signal.Signals(signum).name}"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for name, pid in zip(names, pids, strict=True):
        assert not _alive(pid)
        journal = _journal(tmp_path / "runs" / name / "tiny")
        _lamp_off_at_the_end(journal)
        causes = [e["cause"] for e in journal if e["event"] == "stop_requested"]
        assert causes == [f"uvc serve (pid {proc.pid}) stopped"]
        assert _names(journal)[-2:] == ["run_ended", "journal_closed"]


def test_uvc_serve_stopped_with_an_event_stream_open_turns_the_lamps_off_at_once(tmp_path: Path,
                                                                                  tiny_plan: Path) -> None:
    """An event stream that follows the journal never ends by itself, so uvicorn's drain
    waits for it (up to its timeout): the missions are told to end before that wait."""
    names = ("e1", "e2")
    proc, url = _serve(_tiny_site(tmp_path, _robots(*((n, 10.0, None) for n in names)), tiny_plan))
    try:
        _start_two_lamps_on(url, names)
        with httpx.Client(base_url=url, auth=(USER, PASSWORD), timeout=30.0) as http, \
                http.stream("GET", "/uvc/v1/robots/e1/events", params={"follow": "true"}) as stream:
            assert stream.status_code == 200
            lines = stream.iter_lines()
            assert next(lines)  # the stream is open and serving
            stopped_at = time.time()
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for name in names:
        journal = _journal(tmp_path / "runs" / name / "tiny")
        _lamp_off_at_the_end(journal)
        lamp_off = [e for e in journal if e["event"] == "lamp_off"][-1]
        assert 0.0 < lamp_off["wall"] - stopped_at < 2.0, lamp_off["wall"] - stopped_at


def test_uvc_serve_killed_each_robot_s_process_stops_its_mission_lamp_off(tmp_path: Path, tiny_plan: Path) -> None:
    names = ("g1", "g2")
    proc, url = _serve(_tiny_site(tmp_path, _robots(*((n, 10.0, None) for n in names)), tiny_plan))
    pids: list[int] = []
    try:
        _start_two_lamps_on(url, names)
        pids = _child_pids(tmp_path / "runs", names)
        killed_at = time.time()  # the journal's "wall" clock
        proc.kill()
        proc.wait(10)
        t0 = time.monotonic()
        _until("the robots' processes ended", lambda: not any(_alive(p) for p in pids), timeout_s=10.0)
        gone_s = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    for name in names:
        journal = _journal(tmp_path / "runs" / name / "tiny")
        _lamp_off_at_the_end(journal)
        stop = [e for e in journal if e["event"] == "stop_requested"]
        assert [e["cause"] for e in stop] == [f"uvc serve (pid {proc.pid}) is gone"]
        # noticed within a second of the server's death, the lamp off at once
        assert stop[0]["wall"] - killed_at < 1.0, stop[0]["wall"] - killed_at
        lamp_off = [e for e in journal if e["event"] == "lamp_off"][-1]
        assert 0.0 < lamp_off["wall"] - killed_at < 1.0, lamp_off["wall"] - killed_at
        assert _names(journal)[-2:] == ["run_ended", "journal_closed"]
    assert gone_s < 8.0


# ----------------------------------------------------------------- the site's schema
def test_a_robot_s_scenario_is_a_dry_run_file(tmp_path: Path) -> None:
    mission = FIXTURES / "missions" / "test_room.toml"
    base = f'[rooms.r1]\nmission = "{mission}"\n'
    cases = [
        ('[robots.a]\ndry_run = true\nscenario = "nope.toml"\n', "robots.a.scenario = 'nope.toml': no such file"),
        (f'[robots.a]\nscenario = "{DOOR}"\n', "robots.a.scenario = "),
        (f'[robots.a]\ndry_run = true\nscenario = "{DOOR}"\nscenaro = "x"\n', "robots.a.scenaro = 'x': unknown key"),
    ]
    for text, message in cases:
        path = tmp_path / "SITE.toml"
        path.write_text(base + text)
        with pytest.raises(ConfigError) as err:
            load_site(path)
        assert message in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert "it needs dry_run = true" in str(_refusal(tmp_path, base + f'[robots.a]\nscenario = "{DOOR}"\n'))
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "door.toml").write_text(DOOR.read_text())
    path = tmp_path / "SITE.toml"
    path.write_text(base + '[robots.a]\ndry_run = true\nscenario = "s/door.toml"\n')
    site = load_site(path)
    assert site.robots["a"].scenario == str(tmp_path / "s" / "door.toml")
    # uvc site check reads it as a scenario (a bad one is its one line)
    assert "robot a: dry run, map L1, scenario door opens mid-dwell" in check_site(site, write_credentials(tmp_path))
    (tmp_path / "s" / "door.toml").write_text('[[event]]\nat_s = -1\nkind = "door_open"\n')
    with pytest.raises(ScenarioError, match="event\\[0\\]"):
        check_site(load_site(path), write_credentials(tmp_path))


def _refusal(folder: Path, text: str) -> ConfigError:
    path = folder / "SITE.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_site(path)
    return err.value
