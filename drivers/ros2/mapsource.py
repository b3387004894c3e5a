"""A room map from ROS 2: the map server's ``nav_msgs/OccupancyGrid`` on ``map``
(transient local, so the last map is delivered to a late subscriber), as the planner's
:class:`~planning.maps.occupancy.OccupancyGrid` (``[room] map = "ros2:/map"``).

Same semantics as the YAML loader (:func:`planning.maps.loader.load_map`): the message's
values are map_server's (0..100 occupancy, -1 unknown) after its thresholds; 0 is free,
100 occupied, anything else unknown (the loader's rule for ``trinary`` and ``scale``
maps, whose graded values 1..99 are kept in ``values``); ``info.origin`` (x, y and the
yaw of its quaternion) is the pose of the lower-left corner of cell (0, 0), and
``info.resolution`` the cell size (a float32 on the wire, read back as the shortest
decimal that rounds to it). ROS grids are row-major from that corner up (row 0 is
the bottom); the planner's grids are in image order (row 0 is the top): the rows are
flipped. The planner itself never imports ROS: the conversion lives here.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg

from drivers.ros2.drive import yaw_of
from drivers.ros2.runtime import LATCHED_QOS, Ros2Runtime
from planning.maps.occupancy import OccupancyGrid


class MapError(Exception):
    """No map came, or the message is not a valid grid."""


def grid_from_msg(msg: OccupancyGridMsg, *, topic: str = "map") -> OccupancyGrid:
    info = msg.info
    w, h = int(info.width), int(info.height)
    data = np.asarray(msg.data, dtype=np.int16)
    if w <= 0 or h <= 0 or data.size != w * h:
        raise MapError(f"{topic}: {w} x {h} grid with {data.size} cells")
    # info.resolution is a float32: read it as the shortest decimal that rounds to it (the
    # 0.05 of the map's YAML, not 0.0500000007), so the room comes out as from the YAML
    resolution = float(np.format_float_positional(np.float32(info.resolution), unique=True, trim="-"))
    if not resolution > 0:
        raise MapError(f"{topic}: resolution {info.resolution!r} is not positive")
    values = data.reshape(h, w)[::-1].copy()  # image order: row 0 on top
    free = values == 0
    occupied = values == 100
    q = info.origin.orientation
    graded = bool(np.any((values > 0) & (values < 100)))
    return OccupancyGrid(
        free=free, occupied=occupied, unknown=~(free | occupied), resolution_m=resolution,
        origin_x_m=float(info.origin.position.x), origin_y_m=float(info.origin.position.y),
        origin_yaw_rad=yaw_of(q.x, q.y, q.z, q.w) if (q.x, q.y, q.z, q.w) != (0.0, 0.0, 0.0, 0.0) else 0.0,
        source=Path(f"ros2:{topic}"), values=values if graded else None,
    )


def msg_from_grid(grid: OccupancyGrid, *, frame_id: str = "map") -> OccupancyGridMsg:
    """The message a map server publishes for ``grid`` (the test robot node's map)."""
    if grid.values is not None:
        values = grid.values.astype(np.int16)
    else:
        values = np.full(grid.shape, -1, dtype=np.int16)
        values[grid.free] = 0
        values[grid.occupied] = 100
    msg = OccupancyGridMsg()
    msg.header.frame_id = frame_id
    msg.info.resolution = float(grid.resolution_m)
    msg.info.height, msg.info.width = grid.height, grid.width
    msg.info.origin.position.x, msg.info.origin.position.y = grid.origin_x_m, grid.origin_y_m
    msg.info.origin.orientation.z = float(np.sin(0.5 * grid.origin_yaw_rad))
    msg.info.origin.orientation.w = float(np.cos(0.5 * grid.origin_yaw_rad))
    msg.data = values[::-1].astype(np.int8).ravel().tolist()
    return msg


def fetch_map(topic: str = "map", *, timeout_s: float = 10.0, node_name: str = "uvc_map",
              runtime: Ros2Runtime | None = None) -> OccupancyGrid:
    """The map on ``topic`` (waits up to ``timeout_s`` of wall time for it)."""
    own = runtime if runtime is not None else Ros2Runtime(node_name)
    node = own.acquire()
    got: list[OccupancyGridMsg] = []
    ready = threading.Event()

    def on_map(msg: OccupancyGridMsg) -> None:
        got.append(msg)
        ready.set()

    sub = node.create_subscription(OccupancyGridMsg, topic, on_map, LATCHED_QOS)
    try:
        if not ready.wait(timeout_s):
            raise MapError(f"no map on {own.resolve(topic)} within {timeout_s:g} s (is the map server running?)")
        return grid_from_msg(got[-1], topic=topic)
    finally:
        own.destroy(sub)
        own.release()


__all__ = ["MapError", "fetch_map", "grid_from_msg", "msg_from_grid"]
