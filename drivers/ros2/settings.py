"""A mission's ``[ros2]`` section and the types of the ros2 settings (no ROS import here:
the mission file is validated with or without the ``ros2`` extra).

``[ros2]`` is read when a mission uses ROS 2: a ``ros2`` driver kind, ``[navigator] kind =
"nav2"``, ``[room] map = "ros2:TOPIC"`` or ``use_sim_time``. Then:

* localisation: the map pose from ``localisation_topic`` (``amcl_pose``;
  ``""`` = none: the drive's odometry is the map pose) feeds the navigator and the dwell
  poses, and gates dwell credit on ``robot.localisation_error_m``
  (:mod:`drivers.ros2.localisation`);
* ``nav2_*``: the ``nav2`` navigator (:mod:`drivers.ros2.nav2`);
* ``use_sim_time``: the mission clock follows ``/clock`` (:mod:`drivers.ros2.simtime`);
* ``status``: diagnostics and the dose map out (:mod:`drivers.ros2.status`).
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

from pydantic import Field

from drivers.settings import Bool, Expect, PositiveFloat, Settings, positive

_TOPIC = re.compile(r"~?/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def is_topic(value: str) -> bool:
    return _TOPIC.fullmatch(value) is not None


#: A ROS 2 topic name in a settings model (relative names resolve against the node's namespace).
Topic = Annotated[str, Expect("a ROS 2 topic name (letters, digits, '_', '/' between parts)", is_topic)]
OptionalTopic = Annotated[str, Expect("a ROS 2 topic name, or \"\" for none", lambda v: v == "" or is_topic(v))]
Seconds = Annotated[float, Expect("a positive number of seconds", positive)]
#: The prefix of a room map read from a topic: ``[room] map = "ros2:/map"``.
MAP_PREFIX = "ros2:"


class Ros2Section(Settings):
    """``[ros2]``"""

    node_name: Annotated[str, Expect("a ROS node name", lambda v: re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v)
                                     is not None)] = Field(default="uvc_mission", description="the mission's node")
    localisation_topic: OptionalTopic = Field(
        default="amcl_pose", description="geometry_msgs/PoseWithCovarianceStamped: the map pose (\"\": none)"
    )
    localisation_stale_s: Seconds = Field(default=2.0, description="a map pose older than this credits no dwell")
    nav2_action: Topic = Field(default="navigate_to_pose", description="Nav2's NavigateToPose action")
    nav2_goal_topic: Topic = Field(default="goal_pose", description="without nav2_msgs: the goal topic")
    nav2_interface: Annotated[Literal["auto", "topic"], Expect("auto or topic")] = Field(
        default="auto", description="auto: the action when nav2_msgs imports, else the topics"
    )
    nav2_accept_timeout_s: Seconds = Field(default=5.0, description="a goal not accepted by then fails the leg")
    nav2_min_timeout_s: Seconds = Field(default=30.0, description="a leg's time budget: this plus ...")
    nav2_timeout_factor: PositiveFloat = Field(default=3.0, description="... this times its length over the speed")
    use_sim_time: Bool = Field(default=False, description="the mission clock follows /clock (simulation)")
    clock_timeout_s: Seconds = Field(default=10.0, description="use_sim_time: wait this long (wall) for /clock")
    map_timeout_s: Seconds = Field(default=10.0, description="room.map = \"ros2:TOPIC\": wait this long for the map")
    status: Bool = Field(default=True, description="publish diagnostics and the dose map")
    status_period_s: Seconds = Field(default=1.0, description="how often (mission clock)")
    diagnostics_topic: Topic = Field(default="/diagnostics", description="diagnostic_msgs/DiagnosticArray out")
    dose_map_topic: Topic = Field(default="uvc/dose_map", description="nav_msgs/OccupancyGrid out: % of the dose")
