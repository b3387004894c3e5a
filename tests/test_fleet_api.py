"""``uvc serve`` against a client written from Open-RMF's fleet-manager contract, on a real
uvicorn (ephemeral loopback port): status, navigate, stop, a dry-run disinfection of the
test room to its end, our /uvc/v1, and bad input."""

from __future__ import annotations

import json
import math
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from mission.agent import shared_plan_dir

from .fleet_rig import FleetClient, Running, running_server, write_site

ROBOT_FIELDS = {"robot_name", "map_name", "position", "battery", "last_completed_request",
                "destination_arrival", "replan"}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    with running_server(write_site(tmp_path_factory.mktemp("site"))) as running:
        yield running


@pytest.fixture
def rmf(served: Running) -> Iterator[FleetClient]:
    with served.client() as http:
        yield FleetClient(http)


def test_status_of_one_robot_and_of_all(rmf: FleetClient) -> None:
    one = rmf.status("uvc2")
    assert one["success"] is True
    data = one["data"]
    assert set(data) == ROBOT_FIELDS
    assert data["robot_name"] == "uvc2" and data["map_name"] == "L1"
    assert data["position"] == {"x": 0.6, "y": 0.6, "yaw": 0.0}
    assert 0.0 <= data["battery"] <= 100.0
    every = rmf.status()
    assert every["success"] is True
    names = [r["robot_name"] for r in every["data"]["all_robots"]]
    assert names == ["uvc1", "uvc2", "slow"]
    assert every["all_robots"] == every["data"]["all_robots"]
    # the form of the path, with its trailing slash, answers the same
    r = rmf.http.get("/open-rmf/rmf_demos_fm/status/", params={"robot_name": "uvc2"})
    assert r.status_code == 200 and r.json()["data"]["robot_name"] == "uvc2"


def test_navigate_completes_its_cmd_id_at_the_goal(rmf: FleetClient) -> None:
    reply = rmf.navigate("uvc2", 7, [2.0, 1.5, 0.5], "L1")
    assert reply == {"success": True, "msg": ""}
    data = rmf.wait_completed("uvc2", 7, timeout_s=5.0)
    assert data["position"] == {"x": 2.0, "y": 1.5, "yaw": 0.5}
    assert data["destination_arrival"] is None


def test_navigate_at_a_paced_speed_reports_its_arrival_and_stop_ends_it(rmf: FleetClient) -> None:
    # robot "slow": 100 sim seconds per wall second at 0.3 m/s: 30 m take 1 s of wall time
    assert rmf.navigate("slow", 11, [31.0, 1.0, 0.0], "L1")["success"] is True
    data = rmf.status("slow")["data"]
    assert data["destination_arrival"]["cmd_id"] == 11
    assert 0.0 < data["destination_arrival"]["duration"] <= 100.0
    assert data["last_completed_request"] != 11
    stopped = rmf.stop_running("slow", running_cmd_id=11, stop_cmd_id=12)
    assert stopped["success"] is True
    data = rmf.status("slow")["data"]
    assert data["last_completed_request"] == 12 and data["destination_arrival"] is None
    x = data["position"]["x"]
    assert 1.0 <= x < 31.0  # stopped on the way
    time.sleep(0.3)
    assert rmf.status("slow")["data"]["position"]["x"] == x
    # the older form of the stop (one cmd_id)
    assert rmf.stop("slow", 13)["success"] is True
    assert rmf.status("slow")["data"]["last_completed_request"] == 13
    assert rmf.navigate("slow", 14, [1.0, 1.0, 0.0], "L1")["success"] is True
    rmf.wait_completed("slow", 14, timeout_s=10.0)


def test_disinfect_the_test_room_in_a_dry_run_to_its_end(served: Running, rmf: FleetClient) -> None:
    reply = rmf.start_activity("uvc1", 21, "disinfect", "test_room")
    assert reply["success"] is True, reply
    path = reply["data"]["path"]
    assert path["map_name"] == "L1"
    assert path["path"][0][:2] == [1.0, 1.0]  # the mission's start pose
    assert len(path["path"]) > 10 and all(len(p) == 3 and all(math.isfinite(v) for v in p) for p in path["path"])
    # the robot takes no drive while it disinfects
    busy = rmf.navigate("uvc1", 22, [2.0, 2.0, 0.0], "L1")
    assert busy["success"] is False and "disinfecting" in busy["msg"]
    data = rmf.wait_completed("uvc1", 21, timeout_s=90.0)
    assert 0.0 <= data["battery"] < 100.0  # the sim battery, read from the mission's drivers
    with served.client() as http:
        progress = http.get("/uvc/v1/robots/uvc1/progress").json()
        assert progress["state"] == "idle"
        assert progress["last_run"]["outcome"] == "complete" and progress["last_run"]["cmd_id"] == 21
        report = http.get("/uvc/v1/robots/uvc1/report").json()
        assert report["outcome"] == "complete" and report["dry_run"] is True
        assert report["audit"]["audited_coverage_pct"] >= 99.9
        events = http.get("/uvc/v1/robots/uvc1/events", params={"follow": "false"})
        assert events.headers["content-type"].startswith("text/event-stream")
        names = [line.split(": ", 1)[1] for line in events.text.splitlines() if line.startswith("event: ")]
        assert names[0] == "journal_opened" and "run_started" in names and "finished" in names
        datas = [json.loads(line[6:]) for line in events.text.splitlines() if line.startswith("data: ")]
        seqs = [d["seq"] for d in datas]
        assert seqs == sorted(seqs) and len(seqs) == len(names)
        tail = http.get("/uvc/v1/robots/uvc1/events", params={"follow": "false", "after_seq": seqs[-3]})
        assert [json.loads(line[6:])["seq"] for line in tail.text.splitlines() if line.startswith("data: ")] \
            == seqs[-2:]


def test_pause_resume_and_abort_a_running_disinfection(served: Running, rmf: FleetClient) -> None:
    # robot "slow": 100 sim seconds per wall second, so the mission lasts about a minute
    assert rmf.start_activity("slow", 31, "disinfect", "test_room")["success"] is True
    with served.client() as http:
        def progress() -> dict[str, Any]:
            return dict(http.get("/uvc/v1/robots/slow/progress").json())

        def until(what: str, test: Callable[[dict[str, Any]], bool], timeout_s: float = 30.0) -> dict[str, Any]:
            deadline = time.monotonic() + timeout_s
            while True:
                p = progress()
                if test(p):
                    return p
                assert time.monotonic() < deadline, f"{what}: {p}"
                time.sleep(0.05)

        p = until("lamp on", lambda p: p["mission"] is not None and p["mission"]["lamp"]["commanded"] == "on")
        assert p["state"] == "disinfecting" and p["room"] == "test_room" and p["cmd_id"] == 31
        assert p["mission"]["stop"]["n"] > 0 and p["mission"]["dwell"]["planned_s"] > 0
        assert http.post("/uvc/v1/robots/slow/pause").json()["success"] is True
        p = until("paused, lamp off", lambda p: p["mission"]["paused"] and p["mission"]["lamp"]["commanded"] == "off",
                  timeout_s=2.0)
        assert "paused by operator" in p["mission"]["hazards"]
        assert http.post("/uvc/v1/robots/slow/resume").json()["success"] is True
        # resume re-arms under the mission's rules: clear time and countdown before the lamp
        until("re-armed", lambda p: not p["mission"]["paused"] and p["mission"]["lamp"]["commanded"] == "on")
        assert http.post("/uvc/v1/robots/slow/abort").json()["success"] is True
        data = rmf.wait_completed("slow", 31, timeout_s=60.0)
        assert data["destination_arrival"] is None
        last = progress()["last_run"]
        assert last["outcome"].startswith("aborted") and last["exit_code"] == 11
        # no mission: a command is a 409, an unknown robot a 404
        assert http.post("/uvc/v1/robots/slow/pause").status_code == 409
        assert http.post("/uvc/v1/robots/nobody/abort").status_code == 404


def test_status_answers_while_a_mission_is_prepared_and_a_stop_cancels_the_start(served: Running,
                                                                               rmf: FleetClient) -> None:
    replies: list[dict[str, Any]] = []
    starter = threading.Thread(target=lambda: replies.append(
        FleetClient(served.client()).start_activity("uvc2", 41, "disinfect", "test_room")))
    starter.start()
    with served.client() as http:
        deadline = time.monotonic() + 10.0
        while http.get("/uvc/v1/robots/uvc2/progress").json()["state"] != "preparing":
            assert time.monotonic() < deadline and starter.is_alive(), replies
            time.sleep(0.01)
        # the other robots' status is not held up by the plan being made
        t0 = time.perf_counter()
        assert rmf.status("uvc1")["success"] is True and rmf.status("uvc2")["success"] is True
        assert time.perf_counter() - t0 < 1.0
        assert http.get("/uvc/v1/robots/uvc2/progress").json()["room"] == "test_room"
        assert rmf.navigate("uvc2", 43, [1.0, 1.0, 0.0], "L1")["success"] is False
        assert rmf.stop_running("uvc2", running_cmd_id=41, stop_cmd_id=42)["success"] is True
        starter.join(60.0)
        assert replies[0]["success"] is False and "cancelled while it was prepared" in replies[0]["msg"]
        p = http.get("/uvc/v1/robots/uvc2/progress").json()
        assert p["state"] == "idle" and p["mission"] is None and p["last_completed_request"] == 42
    assert served.server.fleet.agents["uvc2"].activity is None
    assert served.server.fleet.agents["uvc2"].last_run is None  # it never ran


def test_a_room_nobody_can_confirm_is_refused_by_the_headless_rules(served: Running, rmf: FleetClient) -> None:
    reply = rmf.start_activity("uvc2", 51, "disinfect", "attended")
    assert reply["success"] is False and "a headless run needs safety.unattended = true" in reply["msg"]
    assert served.server.fleet.agents["uvc2"].activity is None


def test_a_start_activity_sent_again_after_a_timeout_gets_the_same_route(served: Running,
                                                                        rmf: FleetClient) -> None:
    # the adapter's client gives up after 5 s and sends the same cmd_id again ("retry");
    # here the plan must be made (a second or more), the client waits 0.3 s
    for plan in (served.site.run_dir("uvc2", "test_room") / "plan", shared_plan_dir(served.site, "test_room") / "plan"):
        shutil.rmtree(plan, ignore_errors=True)
    with served.client() as impatient, pytest.raises(httpx.ReadTimeout):
        impatient.post("/open-rmf/rmf_demos_fm/start_activity?robot_name=uvc2&cmd_id=61",
                       json={"activity": "disinfect", "label": "test_room"}, timeout=0.3)
    again = rmf.start_activity("uvc2", 61, "disinfect", "test_room")  # waits for the first one's preparation
    assert again["success"] is True, again
    assert rmf.start_activity("uvc2", 61, "disinfect", "test_room") == again
    other = rmf.start_activity("uvc2", 62, "disinfect", "test_room")
    assert other["success"] is False and "already disinfecting" in other["msg"]
    assert rmf.http.post("/uvc/v1/robots/uvc2/abort").status_code == 200  # (a whole run is tested above)
    rmf.wait_completed("uvc2", 61, timeout_s=90.0)
    assert rmf.start_activity("uvc2", 61, "disinfect", "test_room") == again  # it ran: the same answer
    runs = served.server.fleet.agents["uvc2"].last_run
    assert runs is not None and runs.cmd_id == 61 and runs.outcome.startswith("aborted")


def test_unknown_robot_room_and_activity_are_refused_in_the_contract(served: Running, rmf: FleetClient) -> None:
    # the reference fleet manager answers 200 with success false (its client retries HTTP errors)
    assert rmf.status("nobody") == {"success": False, "msg": rmf.status("nobody")["msg"], "data": {}}
    assert "unknown robot 'nobody'" in rmf.status("nobody")["msg"]
    assert rmf.navigate("nobody", 1, [0.0, 0.0, 0.0], "L1")["success"] is False
    assert rmf.stop("nobody", 2)["success"] is False
    bad_room = rmf.start_activity("uvc2", 3, "disinfect", "ward_9")
    assert bad_room["success"] is False and "unknown room label 'ward_9'" in bad_room["msg"]
    for activity in ("lamp_on", "teleop", "clean"):
        reply = rmf.start_activity("uvc2", 4, activity, "test_room")
        assert reply["success"] is False and "unknown activity" in reply["msg"]
    r = rmf.http.get("/open-rmf/rmf_demos_fm/action_paths", params={"activity": "disinfect", "label": "ward_9"})
    assert r.json()["success"] is False
    r = rmf.http.get("/open-rmf/rmf_demos_fm/action_paths/", params={"activity": "disinfect", "label": "test_room"})
    assert r.json()["success"] is True and r.json()["data"]["path"][0][:2] == [1.0, 1.0]
    assert rmf.http.post("/open-rmf/rmf_demos_fm/toggle_teleop?robot_name=uvc2", json={"toggle": True}).json()[
        "success"] is True
    assert rmf.status("uvc2")["data"]["last_completed_request"] != 3
    with served.client() as http:
        assert http.get("/uvc/v1/robots/nobody/progress").status_code == 404


@pytest.mark.parametrize(("method", "url", "body", "loc"), [
    ("POST", "navigate?robot_name=uvc2&cmd_id=1", {"map_name": "L1", "destination": {"x": "a", "y": 0, "yaw": 0}},
     ["body", "destination", "x"]),
    ("POST", "navigate?robot_name=uvc2&cmd_id=1", {"map_name": "L1", "destination": {"x": 0, "y": 0}},
     ["body", "destination", "yaw"]),
    ("POST", "navigate?robot_name=uvc2&cmd_id=1", {"destination": {"x": 0, "y": 0, "yaw": 0}}, ["body", "map_name"]),
    ("POST", "navigate?robot_name=uvc2&cmd_id=1",
     {"map_name": "L1", "destination": {"x": 0, "y": 0, "yaw": 0}, "speed_limit": -1}, ["body", "speed_limit"]),
    ("POST", "navigate?robot_name=uvc2&cmd_id=one", {"map_name": "L1", "destination": {"x": 0, "y": 0, "yaw": 0}},
     ["query", "cmd_id"]),
    ("POST", "navigate?cmd_id=1", {"map_name": "L1", "destination": {"x": 0, "y": 0, "yaw": 0}},
     ["query", "robot_name"]),
    ("POST", "start_activity?robot_name=uvc2&cmd_id=1", {"activity": "disinfect"}, ["body", "label"]),
    ("POST", "start_activity?robot_name=uvc2", {"activity": "disinfect", "label": "test_room"}, ["query", "cmd_id"]),
    ("POST", "toggle_teleop?robot_name=uvc2", {"toggle": "maybe"}, ["body", "toggle"]),
    ("GET", "stop_robot?robot_name=uvc2&stop_cmd_id=x", None, ["query", "stop_cmd_id"]),
])
def test_a_malformed_request_is_a_422_naming_the_field(rmf: FleetClient, method: str, url: str, body: object,
                                                       loc: list[str]) -> None:
    r = rmf.http.request(method, f"/open-rmf/rmf_demos_fm/{url}", json=body)
    assert r.status_code == 422, r.text
    assert loc in [e["loc"] for e in r.json()["detail"]], r.json()


def test_a_body_that_is_not_json_is_a_422(rmf: FleetClient) -> None:
    r = rmf.http.post("/open-rmf/rmf_demos_fm/navigate?robot_name=uvc2&cmd_id=1", content=b"{not json",
                      headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][0] == "body"


def test_uvc_v1_lists_the_robots_and_serves_its_openapi(served: Running) -> None:
    with served.client(auth=None) as http:
        r = http.get("/uvc/v1/robots", headers={"Authorization": "Bearer t0ken-abc"})
        assert r.status_code == 200
        assert [p["robot"] for p in r.json()["robots"]] == ["uvc1", "uvc2", "slow"]
        spec = http.get("/openapi.json", headers={"Authorization": "Bearer t0ken-abc"}).json()
        assert "/uvc/v1/robots/{robot}/progress" in spec["paths"]
        assert "/open-rmf/rmf_demos_fm/start_activity/" in spec["paths"]


def test_the_site_s_run_folders_hold_each_robot_s_run_and_one_plan_per_room(served: Running) -> None:
    runs = Path(served.site.site.runs_dir)
    assert (runs / "uvc1" / "test_room" / "report.json").is_file()
    assert (runs / "uvc1" / "test_room" / "journal.jsonl").is_file()
    log = (runs / "uvc1" / "test_room" / "run.log").read_text()
    assert "uvc1: disinfect test_room (cmd 21)" in log and "disinfection of test_room ended: complete" in log
    shared = json.loads((runs / "_plans" / "test_room" / "plan" / "plan.json").read_text())
    for robot in ("uvc1", "slow"):
        mine = json.loads((runs / robot / "test_room" / "plan" / "plan.json").read_text())
        assert mine["plan_hash"] == shared["plan_hash"]
    reports = [json.loads((runs / robot / "test_room" / "report.json").read_text()) for robot in ("uvc1", "slow")]
    assert [r["plan_source"] for r in reports] == ["planned", "cache"]  # the second robot took the first's plan


def test_uvc_serve_makes_the_rooms_plans_ahead(tmp_path: Path) -> None:
    site = write_site(tmp_path, rooms="", robots="[robots.uvc9]\ndry_run = true\nstart = [1.0, 1.0, 0.0]\n",
                      preplan=True)
    with running_server(site) as running:
        fleet = running.server.fleet
        deadline = time.monotonic() + 60.0
        while ("uvc9", "test_room") not in fleet.preplanned:
            assert time.monotonic() < deadline, "the test room was not planned ahead"
            time.sleep(0.1)
        assert (tmp_path / "runs" / "uvc9" / "test_room" / "plan" / "plan.json").is_file()
        with running.client() as http:
            rmf = FleetClient(http)
            assert http.get("/uvc/v1/robots/uvc9/report").status_code == 404  # no run yet
            t0 = time.perf_counter()
            assert rmf.start_activity("uvc9", 1, "disinfect", "test_room")["success"] is True
            started_s = time.perf_counter() - t0
            assert http.post("/uvc/v1/robots/uvc9/abort").status_code == 200
            rmf.wait_completed("uvc9", 1, timeout_s=90.0)
            report = http.get("/uvc/v1/robots/uvc9/report").json()
    assert report["plan_source"] == "cache"  # the start took the plan made ahead
    assert started_s < 5.0  # within the adapter's timeout (planning alone took about that)
