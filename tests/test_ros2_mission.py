"""A whole mission of the test room over the ros2 drivers, end to end on a real ROS 2
graph: the test robot node here (sim world behind cmd_vel / odom / amcl_pose, the Nav2
goal interface, the safety and lamp topics, /clock at 400x), the mission in its own
process as the README's command runs it (``uvc run sim_fixtures/missions/test_room_ros2.toml
--headless``), with AMCL's covariance blowing up for a while mid-mission. About 45 s of
wall time for 3 hours of mission time."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg

from drivers.ros2.runtime import LATCHED_QOS, RELIABLE_QOS
from sim_fixtures.ros2_robot import bot_for

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "sim_fixtures" / "missions" / "test_room_ros2.toml"
#: The localisation reports the robot this far (x) from where it is: the dwell poses
#: the journal records must be the reported ones, not the truth.
AMCL_OFFSET_M = 0.03


@pytest.mark.slow
def test_whole_mission_over_ros2_delivers_the_dose(tmp_path: Path) -> None:
    bot = bot_for(MISSION, speed=400.0)
    bot.settings.amcl_std_m = 0.01
    diags: list[Any] = []
    dose_maps: list[Any] = []
    lock = threading.Lock()

    def keep(into: list[Any]) -> Any:
        def cb(msg: Any) -> None:
            with lock:
                into.append(msg)
                del into[:-3]
        return cb

    bot.start()
    try:
        bot.jump_localisation(AMCL_OFFSET_M, 0.0)
        node = bot.runtime.node
        node.create_subscription(DiagnosticArray, "/diagnostics", keep(diags), RELIABLE_QOS)
        node.create_subscription(OccupancyGridMsg, "uvc/dose_map", keep(dose_maps), LATCHED_QOS)
        run_dir = tmp_path / "run"
        env = dict(os.environ)
        jumped = threading.Event()

        def uncertain_mid_mission() -> None:
            """Once 20 dwell poses are journalled, AMCL's covariance blows up for 0.5 s of wall
            time (200 s of mission time), then recovers: dwell meanwhile must not be credited."""
            journal = run_dir / "journal.jsonl"
            deadline = time.monotonic() + 200.0
            while time.monotonic() < deadline:
                if journal.exists() and journal.read_text().count('"event":"pose"') >= 20:
                    bot.jump_localisation(0.0, 0.0, std_m=0.3)
                    jumped.set()
                    time.sleep(0.5)
                    bot.settings.amcl_std_m = 0.01
                    return
                time.sleep(0.05)

        threading.Thread(target=uncertain_mid_mission, daemon=True).start()
        proc = subprocess.run([sys.executable, "-m", "mission", "run", str(MISSION), "--headless", "-o",
                               str(run_dir)], cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
        end_sim_s = bot.sim_time_s()
    finally:
        bot.stop()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    report = json.loads((run_dir / "report.json").read_text())
    assert report["outcome"] == "complete"
    assert report["dry_run"] is False
    stops = report["stops"]
    assert len(stops) > 50  # enough for the uncertainty event (after 20 dwell poses) to fall mid-mission
    assert all(s["status"] == "done" for s in stops)
    assert sum(s["delivered_s"] for s in stops) == pytest.approx(sum(s["planned_s"] for s in stops), rel=1e-9)
    assert "outcome: complete" in proc.stdout
    assert "audited coverage of the delivered dose: 100.00 %" in proc.stdout
    # the dwell poses are the localisation's: the planned point plus its offset
    poses = [json.loads(line) for line in (run_dir / "journal.jsonl").read_text().splitlines()
             if '"event":"pose"' in line]
    assert len(poses) >= len(stops)
    # (a stop within the arrival tolerance of the one before is reached without moving:
    # its dwell poses are where the robot already was; only the others are checked)
    by_index = {i: s for i, s in enumerate(stops)}
    driven = {i for i in range(1, len(stops))
              if math.hypot(stops[i]["x"] - stops[i - 1]["x"], stops[i]["y"] - stops[i - 1]["y"]) > 0.2}
    assert len(driven) >= 20
    offsets = [p["x"] - by_index[p["stop"]]["x"] for p in poses if p["stop"] in driven]
    assert min(offsets) == pytest.approx(AMCL_OFFSET_M, abs=1e-6)
    assert max(offsets) == pytest.approx(AMCL_OFFSET_M, abs=1e-6)
    # the covariance gate: no credit while uncertain, the journal says so, credit again after
    assert jumped.is_set()
    gates = [json.loads(line) for line in (run_dir / "journal.jsonl").read_text().splitlines()
             if '"event":"credit_gate"' in line]
    assert [g["credited"] for g in gates][:2] == [False, True], gates[:4]
    assert "exceeds robot.localisation_error_m 0.05 m" in gates[0]["reason"]
    credits = [json.loads(line) for line in (run_dir / "journal.jsonl").read_text().splitlines()
               if '"event":"credit"' in line]
    off, on = gates[0]["t_s"], gates[1]["t_s"]
    assert on - off > 50.0  # the uncertain spell lasted (mission seconds)
    assert not [c for c in credits if off < c["t_s"] < on], "dwell credited while the localisation was uncertain"
    assert [c for c in credits if c["t_s"] < off] and [c for c in credits if c["t_s"] > on]
    # status out: diagnostics and the dose map reached the graph
    assert diags, "no diagnostics received"
    stamp = diags[-1].header.stamp
    stamp_s = stamp.sec + 1e-9 * stamp.nanosec
    assert 0.5 * end_sim_s < stamp_s < end_sim_s  # stamped on ROS (sim) time, not on the wall clock
    names = [st.name for st in diags[-1].status]
    assert names == ["uvc: lamp", "uvc: hazards", "uvc: mission"]
    assert dose_maps, "no dose map received"
    grid = dose_maps[-1]
    assert grid.info.resolution == pytest.approx(0.1)
    assert max(grid.data) == 100 and min(grid.data) == -1
    # the lamp ended off; the base was stopped
    assert bot.lamp_commands[-1][1] is False
    assert bot.cmd_vel[-1][1:] == (0.0, 0.0)


def test_ros_clock_follows_the_simulators_clock() -> None:
    from drivers.ros2.runtime import Ros2Runtime
    from drivers.ros2.simtime import RosClock
    from drivers.ros2.testbot import TestBot, TestBotSettings

    with TestBot(TestBotSettings(speed=50.0, publish_clock=True)) as bot:
        runtime = Ros2Runtime("uvc_clock")
        clock = RosClock(runtime, wait_s=10.0)
        try:
            t0 = clock.now()
            w0 = time.monotonic()
            clock.sleep(10.0)  # ten ROS seconds: about 0.2 s of wall time at 50x
            wall = time.monotonic() - w0
            assert clock.now() - t0 >= 10.0
            assert wall < 2.0
            assert abs(clock.now() - bot.sim_time_s()) < 5.0
        finally:
            clock.close()
        assert not runtime.running


def test_no_clock_is_one_line_before_anything_is_planned(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from mission.cli import main

    text = MISSION.read_text().replace("use_sim_time = true", "use_sim_time = true\nclock_timeout_s = 0.5")
    room = MISSION.parent.parent / "maps" / "test_room.geojson"
    text = text.replace('polygon = "../maps/test_room.geojson"', f'polygon = "{room}"')
    mission = tmp_path / "m.toml"
    mission.write_text(text)
    code = main(["run", str(mission), "--headless", "-o", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 3
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "ros2.use_sim_time = True: no /clock message within 0.5 s" in err
    assert not (tmp_path / "run" / "plan").exists()
