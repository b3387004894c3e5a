"""A whole mission of the test room over the ros2 drivers, end to end on a real ROS 2
graph: the test robot node here (sim world behind cmd_vel / odom / amcl_pose, the Nav2
goal interface, the safety and lamp topics, /clock at 400x), the mission in its own
process as the README's command runs it (``uvc run sim_fixtures/missions/test_room_ros2.toml
--headless``). About 40 s of wall time for 3 hours of mission time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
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
        proc = subprocess.run([sys.executable, "-m", "mission", "run", str(MISSION), "--headless", "-o",
                               str(run_dir)], cwd=REPO, env=env, capture_output=True, text=True, timeout=240)
    finally:
        bot.stop()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    report = json.loads((run_dir / "report.json").read_text())
    assert report["outcome"] == "complete"
    assert report["dry_run"] is False
    stops = report["stops"]
    assert len(stops) > 100
    assert all(s["status"] == "done" for s in stops)
    assert sum(s["delivered_s"] for s in stops) == pytest.approx(sum(s["planned_s"] for s in stops), rel=1e-9)
    assert "outcome: complete" in proc.stdout
    assert "audited coverage of the delivered dose: 100.00 %" in proc.stdout
    # the dwell poses are the localisation's: the planned point plus its offset
    poses = [json.loads(line) for line in (run_dir / "journal.jsonl").read_text().splitlines()
             if '"event":"pose"' in line]
    assert len(poses) >= len(stops)
    by_index = {i: s for i, s in enumerate(stops)}
    offsets = [p["x"] - by_index[p["stop"]]["x"] for p in poses]
    assert min(offsets) == pytest.approx(AMCL_OFFSET_M, abs=1e-6)
    assert max(offsets) == pytest.approx(AMCL_OFFSET_M, abs=1e-6)
    # status out: diagnostics and the dose map reached the graph
    assert diags, "no diagnostics received"
    names = [st.name for st in diags[-1].status]
    assert names == ["uvc: lamp", "uvc: hazards", "uvc: mission"]
    assert dose_maps, "no dose map received"
    grid = dose_maps[-1]
    assert grid.info.resolution == pytest.approx(0.1)
    assert max(grid.data) == 100 and min(grid.data) == -1
    # the lamp ended off; the base was stopped
    assert bot.lamp_commands[-1][1] is False
    assert bot.cmd_vel[-1][1:] == (0.0, 0.0)
