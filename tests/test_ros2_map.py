"""A room map from the map server's topic (transient local) on a real ROS 2 graph: the same
grid as the YAML loader gives, and the room a mission plans from ``[room] map = "ros2:/map"``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg

from drivers.ros2.mapsource import MapError, fetch_map, grid_from_msg, msg_from_grid
from drivers.ros2.testbot import TestBot, TestBotSettings
from mission.config import parse_config
from mission.errors import ConfigError
from mission.plan import plan_request
from planning.maps.loader import load_map
from planning.pipeline import RoomSpec, load_room

MAPS = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "synthetic"


def test_message_rows_are_flipped_into_image_order() -> None:
    msg = OccupancyGridMsg()
    msg.info.width, msg.info.height, msg.info.resolution = 3, 2, 0.5
    msg.info.origin.position.x, msg.info.origin.position.y = -1.0, 2.0
    msg.info.origin.orientation.w = 1.0
    msg.data = [0, 100, -1,   # the bottom row (ROS row 0, at the origin)
                50, 0, 0]     # the top row
    grid = grid_from_msg(msg)
    assert grid.free.tolist() == [[False, True, True], [True, False, False]]
    assert grid.occupied.tolist() == [[False, False, False], [False, True, False]]
    assert grid.unknown.tolist() == [[True, False, False], [False, False, True]]
    assert grid.values is not None and grid.values.tolist() == [[50, 0, 0], [0, 100, -1]]
    assert (grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad, grid.resolution_m) == (-1.0, 2.0, 0.0, 0.5)


def test_bad_message_is_refused() -> None:
    msg = OccupancyGridMsg()
    msg.info.width, msg.info.height, msg.info.resolution = 3, 2, 0.5
    msg.data = [0, 0]
    with pytest.raises(MapError, match="3 x 2 grid with 2 cells"):
        grid_from_msg(msg)


@pytest.mark.parametrize("name", ["two_rooms", "l_shape_yaw", "noisy_room"])
def test_map_topic_gives_the_yaml_loaders_grid(name: str) -> None:
    yaml_grid = load_map(MAPS / f"{name}.yaml")
    with TestBot(TestBotSettings(), grid_msg=msg_from_grid(yaml_grid)):
        got = fetch_map("/map", timeout_s=10.0)
    for mask in ("free", "occupied", "unknown"):
        assert np.array_equal(getattr(got, mask), getattr(yaml_grid, mask)), mask
    assert got.resolution_m == pytest.approx(yaml_grid.resolution_m)
    assert (got.origin_x_m, got.origin_y_m) == pytest.approx((yaml_grid.origin_x_m, yaml_grid.origin_y_m))
    assert got.origin_yaw_rad == pytest.approx(yaml_grid.origin_yaw_rad, abs=1e-9)
    # and the same room comes out of it
    spec = dict(seed_xy=None, robot_radius_m=0.2)
    from_yaml = load_room(RoomSpec(source=MAPS / f"{name}.yaml", **spec))  # type: ignore[arg-type]
    from_ros = load_room(RoomSpec(source=Path("ros2:/map"), grid=got, **spec))  # type: ignore[arg-type]
    assert from_ros.polygon.equals(from_yaml.polygon)


def test_room_map_from_ros2_in_a_mission(tmp_path: Path) -> None:
    yaml_grid = load_map(MAPS / "two_rooms.yaml")
    doc = {"mission": {"name": "m"}, "room": {"map": "ros2:/map"}, "start": {"pose": [1.0, 1.0, 0.0]},
           "ros2": {"map_timeout_s": 10.0}}
    cfg = parse_config(doc, tmp_path / "m.toml")
    assert cfg.uses_ros2
    with TestBot(TestBotSettings(), grid_msg=msg_from_grid(yaml_grid)):
        request = plan_request(cfg)
    assert request.room.grid is not None
    assert np.array_equal(request.room.grid.free, yaml_grid.free)


def test_no_map_server_is_one_line_naming_room_map(tmp_path: Path) -> None:
    doc = {"mission": {"name": "m"}, "room": {"map": "ros2:/no_map_here"}, "start": {"pose": [1.0, 1.0, 0.0]},
           "ros2": {"map_timeout_s": 0.5}}
    cfg = parse_config(doc, tmp_path / "m.toml")
    with pytest.raises(ConfigError) as err:
        plan_request(cfg)
    text = str(err.value)
    assert "\n" not in text
    assert "room.map = 'ros2:/no_map_here': no map on /no_map_here within 0.5 s" in text
