"""``uvc drivers check`` with the ros2 kinds, against the test robot node on a real graph:
topics, publishers seen, messages and the last message's age."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers.ros2.testbot import TestBot, TestBotSettings
from mission.cli import main
from mission.cmd_drivers import check_drivers

TABLES = """
[drivers.drive]
kind = "ros2"
[drivers.lamp]
kind = "ros2"
[drivers.safety]
kind = "ros2"
"""


def test_check_reports_topics_publishers_and_ages(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(TABLES)
    with TestBot(TestBotSettings()):
        results = check_drivers(path, wait_s=10.0)
    by_role = {r.name: r for r in results}
    assert [r.health for r in results] == ["ok", "ok", "ok"], [r.reason for r in results]
    odom = by_role["drive"].values["topics"]["/odom"]
    assert odom["direction"] == "in" and odom["publishers"] == 1 and odom["messages"] >= 1
    assert 0.0 <= odom["last_age_s"] < 5.0
    assert by_role["drive"].values["topics"]["/cmd_vel"] == {"direction": "out", "subscribers": 1}
    safety = by_role["safety"].values["topics"]
    assert sorted(safety) == ["/safety/door_closed", "/safety/estop", "/safety/motion"]
    assert all(t["publishers"] == 1 and t["messages"] >= 1 for t in safety.values())
    assert by_role["safety"].values["estop_pressed"] is False
    assert by_role["lamp"].values["state"] == "off"


def test_check_without_the_robot_reports_silence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(TABLES.replace('kind = "ros2"\n[drivers.lamp]', 'kind = "ros2"\nodom_topic = "nobody/odom"'
                                   '\nodom_timeout_s = 0.2\n[drivers.lamp]'))
    with TestBot(TestBotSettings()):
        code = main(["drivers", "check", str(path), "--json", "--wait-s", "0.5"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 5 and doc["ok"] is False
    drive = doc["drivers"][0]
    assert drive["health"] == "fault" and "no odometry on nobody/odom" in drive["reason"]
    assert drive["values"]["topics"]["/nobody/odom"] == {"direction": "in", "publishers": 0, "messages": 0,
                                                           "last_age_s": None}
