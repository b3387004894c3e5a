"""The test robot node for a mission file: ``python -m sim_fixtures.ros2_robot MISSION.toml``.

Starts :class:`drivers.ros2.testbot.TestBot` with the mission's room and start pose (its
``[ros2] use_sim_time`` decides whether it publishes ``/clock``, at ``--speed`` sim seconds
per wall second) and keeps it up until Ctrl-C. With ``--run`` it then runs the mission
against it, headless, in a separate process (``uvc run MISSION --headless``; extra
arguments after ``--`` go to it), stops the bot and exits with the mission's exit code:
one command runs a mission on ROS 2 end to end::

    python -m sim_fixtures.ros2_robot sim_fixtures/missions/test_room_ros2.toml --run
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from drivers.ros2.testbot import NAV_MODES, TestBot, TestBotSettings
from mission.config import load_config
from planning.maps.loader import load_room_geojson

log = logging.getLogger("ros2_robot")


def bot_for(mission: Path, *, speed: float, nav_mode: str = "succeed") -> TestBot:
    """A (not started) test robot for the mission file's room and start pose."""
    cfg = load_config(mission)
    room = load_room_geojson(cfg.room.polygon) if cfg.room.polygon is not None else None
    pose = cfg.start.pose
    settings = TestBotSettings(start_pose=(pose[0], pose[1], pose[2]), speed=speed if cfg.ros2.use_sim_time else 1.0,
                               publish_clock=cfg.ros2.use_sim_time, nav_mode=nav_mode)
    return TestBot(settings, room=room)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_fixtures.ros2_robot", description=__doc__.splitlines()[0])
    parser.add_argument("mission", type=Path, help="the mission TOML (its room, start pose, [ros2] use_sim_time)")
    parser.add_argument("--speed", type=float, default=400.0, help="sim seconds per wall second (with use_sim_time)")
    parser.add_argument("--nav-mode", choices=NAV_MODES, default="succeed", help="how the Nav2 stand-in answers")
    parser.add_argument("--run", action="store_true",
                        help="run the mission against the bot, then stop (arguments after -- go to `uvc run`)")
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    args = parser.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    args.mission_args = extra
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    bot = bot_for(args.mission, speed=args.speed, nav_mode=args.nav_mode).start()
    log.info("test robot up (speed %g, nav %s)", bot.settings.speed, args.nav_mode)
    try:
        if args.run:
            cmd = [sys.executable, "-m", "mission", "run", str(args.mission), "--headless", *args.mission_args]
            log.info("running %s", " ".join(cmd))
            return subprocess.call(cmd)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        return 130
    finally:
        bot.stop()


if __name__ == "__main__":
    raise SystemExit(main())
