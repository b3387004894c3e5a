"""A mission on ROS 2: what ``[ros2]`` adds to a run besides the ros2 drivers (see
:mod:`drivers.ros2.settings`): the runtime the drivers share, the localisation (map pose,
navigator transform, dwell-credit gate), the ``nav2`` navigator, ROS time, and the status
out (diagnostics and the dose map). Nothing here runs in a dry run (the sim world stands
in for the robot) or for a mission that does not use ROS 2.

Imported only when the mission uses ROS 2; without the ``ros2`` extra that is one line
naming the install (:func:`require_ros2`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mission.config import MissionConfig
from mission.errors import ConfigError

log = logging.getLogger(__name__)


def require_ros2(cfg: MissionConfig, field: str) -> None:
    """Import rclpy, or one line: the mission uses ROS 2 but the extra is missing."""
    try:
        import drivers.ros2.runtime  # noqa: F401
    except ImportError as err:
        raise ConfigError(str(err), file=cfg.path, field=field) from None


def shared_runtime(cfg: MissionConfig, shared: dict[str, Any]) -> Any:
    """The process's ROS 2 runtime in ``shared`` (named by ``ros2.node_name``)."""
    require_ros2(cfg, "[ros2]")
    from drivers.ros2.runtime import runtime_for

    return runtime_for(shared, node_name=cfg.ros2.node_name, use_sim_time=cfg.ros2.use_sim_time)


def make_clock(cfg: MissionConfig, shared: dict[str, Any]) -> Any:
    """``ros2.use_sim_time``: the mission clock follows ``/clock``."""
    require_ros2(cfg, "ros2.use_sim_time")
    from drivers.ros2.simtime import RosClock

    return RosClock(shared_runtime(cfg, shared), wait_s=cfg.ros2.clock_timeout_s, config_file=str(cfg.path))


def fetch_room_grid(cfg: MissionConfig, topic: str) -> Any:
    """``[room] map = "ros2:TOPIC"``: the map server's grid, or one line naming room.map."""
    require_ros2(cfg, "room.map")
    from drivers.ros2.mapsource import MapError, fetch_map

    try:
        return fetch_map(topic, timeout_s=cfg.ros2.map_timeout_s, node_name=f"{cfg.ros2.node_name}_map")
    except MapError as err:
        raise ConfigError(str(err), file=cfg.path, field="room.map", value=f"ros2:{topic}") from None


class DoseMap:
    """The floor dose delivered so far as a grid of ratios to the target (NaN outside the
    room): the plan's stops at their planned points, each with its credited dwell, through
    the audit's visibility and lamp model on a coarse grid (``spacing_m``). A stop's
    irradiance is computed once, when it is first credited."""

    def __init__(self, room: Any, lamp: Any, *, spacing_m: float = 0.1) -> None:
        from planning.dose.audit import sample_room

        self.room = room
        self.lamp = lamp
        self.samples = sample_room(room, spacing_m)
        self._irr: dict[tuple[float, float], NDArray[np.float64]] = {}

    def _irradiance(self, x: float, y: float) -> NDArray[np.float64]:
        key = (round(x, 6), round(y, 6))
        irr = self._irr.get(key)
        if irr is None:
            from planning.dose.audit import visible_samples
            from planning.dose.vispoly import visibility_polygon

            s = self.samples
            irr = np.zeros(s.n_samples)
            try:
                seen = np.flatnonzero(visible_samples(s, visibility_polygon(self.room, (x, y))))
            except Exception:  # a stop the audit cannot see from (on a wall): no dose shown
                log.debug("dose map: no visibility from (%.3f, %.3f)", x, y, exc_info=True)
                seen = np.zeros(0, dtype=np.int64)
            d = np.hypot(s.xy[seen, 0] - x, s.xy[seen, 1] - y)
            irr[seen] = self.lamp.floor_irradiance_w_m2(d)
            self._irr[key] = irr
        return irr

    def ratio(self, stops: list[tuple[float, float, float]]) -> tuple[NDArray[np.float64], tuple[float, float, float]]:
        """The ratio grid (rows bottom-up) for ``(x, y, delivered_s)`` stops, and the grid's
        ``(x0_m, y0_m, resolution_m)``."""
        s = self.samples
        dose = np.zeros(s.n_samples)
        for x, y, delivered in stops:
            if delivered > 0:
                dose += delivered * self._irradiance(x, y)
        t = s.transform
        grid = np.full((t.n_rows, t.n_cols), np.inf)
        np.minimum.at(grid, (s.row, s.col), dose / self.lamp.dose_j_m2)
        grid[np.isinf(grid)] = np.nan
        x0, y0, _, _ = t.bounds_m()
        return grid[::-1].copy(), (x0, y0, t.spacing_m)


@dataclass
class Ros2Parts:
    """What a mission on ROS 2 opens besides its drivers, and closes after them."""

    cfg: MissionConfig
    runtime: Any
    clock: Any
    localisation: Any = None
    status: Any = None
    dose_map: DoseMap | None = None
    navigator: Any = None  #: the nav2 navigator, when it drives (closed first)
    _last_status_s: float = field(default=float("-inf"), repr=False)

    def credit_gate(self) -> str | None:
        return None if self.localisation is None else self.localisation.gate()

    def pose_source(self) -> Any:
        return None if self.localisation is None else self.localisation.pose

    def open(self) -> None:
        if self.localisation is not None:
            self.localisation.open()
        if self.status is not None:
            self.status.open()

    def close(self) -> None:
        for part in (self.navigator, self.status, self.localisation):
            if part is not None:
                try:
                    part.close()
                except Exception:
                    log.warning("ROS 2: error while closing %s", type(part).__name__, exc_info=True)

    def publish_status(self, ctx: Any, hazards: list[str]) -> None:
        """Diagnostics and the dose map, every ``ros2.status_period_s`` of mission time."""
        if self.status is None:
            return
        now = ctx.clock.now()
        if now - self._last_status_s < self.cfg.ros2.status_period_s:
            return
        self._last_status_s = now
        from drivers.ros2.status import Status, dose_grid

        progress = ctx.progress
        stops = progress.stops
        pos = progress.next_stop()
        st = Status(lamp_commanded=ctx.drivers.lamp.commanded().value, lamp_state=ctx.drivers.lamp.state().value,
                    hazards=list(hazards), phase=progress.phase, stop=None if pos is None else pos + 1,
                    stops=len(stops), stops_done=sum(1 for s in stops if s.status.value == "done"),
                    delivered_s=sum(s.delivered_s for s in stops), planned_s=sum(s.planned_s for s in stops),
                    outcome=progress.outcome)
        grid = None
        if self.dose_map is not None:
            ratio, (x0, y0, res) = self.dose_map.ratio([(s.x_m, s.y_m, s.delivered_s) for s in stops])
            grid = dose_grid(ratio, x0_m=x0, y0_m=y0, resolution_m=res)
        self.status.publish(st, grid)


def ros2_parts(cfg: MissionConfig, clock: Any, shared: dict[str, Any], *, room: Any = None) -> Ros2Parts | None:
    """The ROS 2 parts of a run on the robot (None: the mission does not use ROS 2)."""
    if not cfg.uses_ros2:
        return None
    runtime = shared_runtime(cfg, shared)
    r = cfg.ros2
    from drivers.ros2.localisation import Ros2Localisation
    from drivers.ros2.status import StatusPublisher

    loc = None
    if r.localisation_topic:
        loc = Ros2Localisation(clock, runtime, topic=r.localisation_topic, max_std_m=cfg.robot.localisation_error_m,
                               stale_after_s=r.localisation_stale_s)
    status = dose = None
    if r.status:
        status = StatusPublisher(runtime, diagnostics_topic=r.diagnostics_topic, dose_map_topic=r.dose_map_topic)
        if room is not None:
            from mission.plan import lamp_model

            dose = DoseMap(room, lamp_model(cfg))
    return Ros2Parts(cfg=cfg, runtime=runtime, clock=clock, localisation=loc, status=status, dose_map=dose)


def nav2_navigator(cfg: MissionConfig, parts: Ros2Parts, drive: Any, clock: Any) -> Any:
    """``[navigator] kind = "nav2"``: legs through Nav2, the pose from the localisation."""
    from drivers.ros2.nav2 import Nav2Navigator, Nav2Settings

    r = cfg.ros2
    settings = Nav2Settings(action=r.nav2_action, goal_topic=r.nav2_goal_topic, interface=r.nav2_interface,
                            accept_timeout_s=r.nav2_accept_timeout_s, min_timeout_s=r.nav2_min_timeout_s,
                            timeout_factor=r.nav2_timeout_factor, expected_speed_mps=cfg.robot.max_speed_mps)
    loc = parts.localisation
    return Nav2Navigator(parts.runtime, clock, drive, (lambda: None) if loc is None else loc.pose, settings)
