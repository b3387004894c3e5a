"""Navigators on the sim world.

Acceptance: the differential-drive navigator on the sim base reaches every stop of the
fixture rooms along shortest paths within 0.1 m (and never touches a wall); a blocked
path fails with its reason within its timeout.

The paths are made here (the planner's route is another module): shortest paths in a
visibility graph over the corners of the room eroded by 0.47 m, every edge checked to
lie in the room eroded by 0.45 m (the sim robot's footprint is 0.4 m).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import shapely
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString, Point, Polygon, shape

from drivers.base import Health, NavState, NavStatus, Odometry
from drivers.clock import SimClock
from drivers.errors import DriverConfigError
from drivers.navigator import DiffDriveNavigator, PursuitSettings
from drivers.sim.devices import SimDrive
from drivers.sim.navigator import SimNavigator
from drivers.sim.world import BatterySpec, RobotSpec, SimWorld
from tests.conftest import MAPS
from tests.shapes import as_polygon

DT_S = 0.05  # 20 Hz control loop
PATH_CLEARANCE_M = 0.45


def _hri_room() -> Polygon:
    data = json.loads((MAPS / "hri_lab_polygon.geojson").read_text())
    return as_polygon(shape(data["features"][0]["geometry"]))


#: A 9 x 6 m room with two pillars: paths must bend around holes.
PILLARS = Polygon(
    [(0, 0), (9, 0), (9, 6), (0, 6)],
    holes=[[(2, 1.5), (3.5, 1.5), (3.5, 4.5), (2, 4.5)], [(5.5, 0.0 + 1.2), (7, 1.2), (7, 3), (5.5, 3)]],
)


class PathMaker:
    """Shortest paths in a room for a robot keeping ``clearance_m`` from the walls."""

    def __init__(self, room: Polygon, clearance_m: float = PATH_CLEARANCE_M) -> None:
        self.free = room.buffer(-clearance_m, join_style="mitre")
        shapely.prepare(self.free)
        corners = as_polygon(room.buffer(-(clearance_m + 0.02), join_style="mitre").simplify(0.005))
        rings = [corners.exterior, *corners.interiors]
        self.nodes = np.concatenate([np.asarray(r.coords)[:-1] for r in rings])
        i, j = np.triu_indices(len(self.nodes), 1)
        ok = shapely.covers(self.free, shapely.linestrings(np.stack([self.nodes[i], self.nodes[j]], axis=1)))
        w = np.hypot(*(self.nodes[i] - self.nodes[j]).T)[ok]
        n = len(self.nodes)
        self.graph = csr_matrix((np.r_[w, w], (np.r_[i[ok], j[ok]], np.r_[j[ok], i[ok]])), shape=(n, n))

    def _visible(self, a: NDArray[np.float64]) -> NDArray[np.bool_]:
        lines = shapely.linestrings(np.stack([np.broadcast_to(a, self.nodes.shape), self.nodes], axis=1))
        return np.asarray(shapely.covers(self.free, lines))

    def path(self, a_xy: Any, b_xy: Any) -> NDArray[np.float64]:
        a, b = np.asarray(a_xy, float), np.asarray(b_xy, float)
        if self.free.covers(LineString([a, b])):
            return np.array([a, b])
        va, vb = self._visible(a), self._visible(b)
        starts = np.flatnonzero(va)
        dist, pred = dijkstra(self.graph, indices=starts, return_predecessors=True)
        to_end = np.where(vb, np.hypot(*(self.nodes - b).T), np.inf)
        total = np.hypot(*(self.nodes[starts] - a).T)[:, None] + dist + to_end
        k, end = np.unravel_index(int(np.argmin(total)), total.shape)
        assert math.isfinite(total[k, end]), "no path"
        chain = [int(end)]
        while chain[-1] != starts[k]:
            chain.append(int(pred[k, chain[-1]]))
        return np.array([a, *self.nodes[chain[::-1]], b])


def _stops(free: Polygon, n: int, seed: int) -> list[NDArray[np.float64]]:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = free.bounds
    out: list[NDArray[np.float64]] = []
    while len(out) < n:
        p = rng.uniform([x0, y0], [x1, y1])
        if free.contains(Point(p)):
            out.append(p)
    return out


def _dist_to_polyline(x: float, y: float, path: NDArray[np.float64]) -> float:
    a, d = path[:-1], path[1:] - path[:-1]
    t = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / np.maximum((d**2).sum(1), 1e-18), 0, 1)
    return float(np.hypot(a[:, 0] + t * d[:, 0] - x, a[:, 1] + t * d[:, 1] - y).min())


def _drive(
    world: SimWorld, nav: Any, limit_s: float, on_step: Callable[[], None] | None = None
) -> tuple[NavStatus, float]:
    """Tick the navigator and the world at 20 Hz until it finishes; returns the final
    status and the clock time of that update."""
    t_end = world.clock.now() + limit_s
    while world.clock.now() < t_end:
        status = nav.update()
        if status.state is not NavState.RUNNING:
            return status, world.clock.now()
        world.step(DT_S)
        if on_step is not None:
            on_step()
    raise AssertionError(f"navigator still running after {limit_s} s: {nav.update()}")


def _tour(room: Polygon, n_stops: int, seed: int, **world_kw: Any) -> dict[str, float]:
    maker = PathMaker(room)
    stops = _stops(maker.free, n_stops, seed)
    world = SimWorld(SimClock(), room, start_pose=(stops[0][0], stops[0][1], 0.3), **world_kw)
    drive = SimDrive("drive", world)
    drive.open()
    nav = DiffDriveNavigator(drive)
    worst_stop = worst_track = 0.0
    for goal in stops[1:]:
        here = world.pose()
        path = maker.path((here.x_m, here.y_m), goal)
        assert maker.free.covers(LineString(path)) if len(path) > 1 else True
        track: list[float] = []

        def watch(track: list[float] = track, path: NDArray[np.float64] = path) -> None:
            p = world.pose()
            track.append(_dist_to_polyline(p.x_m, p.y_m, path))

        nav.start(path)
        length = float(np.hypot(*np.diff(path, axis=0).T).sum())
        status, _ = _drive(world, nav, limit_s=60.0 + 10.0 * length, on_step=watch)
        assert status.state is NavState.SUCCEEDED, status
        world.step(0.5)  # let it settle, then measure the true pose
        p = world.pose()
        worst_stop = max(worst_stop, math.hypot(p.x_m - goal[0], p.y_m - goal[1]))
        worst_track = max(worst_track, max(track, default=0.0))
    assert world.collisions == 0, world.blocked_by
    drive.close()
    return {"stop_m": worst_stop, "track_m": worst_track, "sim_s": world.clock.now()}


# ----------------------------------------------------------------------------------
# acceptance: every stop within 0.1 m along the paths
def test_reaches_every_stop_of_the_hri_lab_within_0_1_m() -> None:
    result = _tour(_hri_room(), n_stops=14, seed=3)
    assert result["stop_m"] <= 0.1
    assert result["track_m"] <= 0.04  # it follows the path; the walls are 0.05 m beyond it


def test_reaches_every_stop_around_the_pillars_within_0_1_m() -> None:
    result = _tour(PILLARS, n_stops=12, seed=5)
    assert result["stop_m"] <= 0.1
    assert result["track_m"] <= 0.04


def test_paths_around_the_pillars_really_bend() -> None:
    maker = PathMaker(PILLARS)
    path = maker.path((1.0, 3.0), (8.0, 2.0))
    assert len(path) >= 4
    assert not maker.free.covers(LineString([path[0], path[-1]]))


def test_arrives_on_odometry_with_noisy_wheels() -> None:
    room = _hri_room()
    maker = PathMaker(room)
    stops = _stops(maker.free, 4, seed=11)
    # a slimmer robot than the paths allow for: the odometry drifts away from the truth
    start = (float(stops[0][0]), float(stops[0][1]), 0.0)
    world = SimWorld(
        SimClock(), room, start_pose=start, robot=RobotSpec(radius_m=0.3), wheel_noise_m_per_sqrt_m=0.001,
        seed=2
    )
    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive)
        for goal in stops[1:]:
            odo = drive.odometry()
            nav.start(maker.path((odo.x_m, odo.y_m), goal))
            status, _ = _drive(world, nav, 300.0)
            assert status.state is NavState.SUCCEEDED, status
            assert math.hypot(status.pose.x_m - goal[0], status.pose.y_m - goal[1]) <= 0.05
        true, odo = world.pose(), drive.odometry()
        assert math.hypot(true.x_m - odo.x_m, true.y_m - odo.y_m) > 1e-3  # it really drove on odometry


def test_goal_heading_is_aligned() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive)
        nav.start([[1.0, 0.7], [4.5, 0.7]], goal_heading_rad=math.pi / 2)
        status, _ = _drive(world, nav, 60.0)
        assert status.state is NavState.SUCCEEDED and "aligned" in status.reason
        world.step(0.5)
        pose = world.pose()
        assert abs(pose.yaw_rad - math.pi / 2) <= 0.06
        assert math.hypot(pose.x_m - 4.5, pose.y_m - 0.7) <= 0.1


def test_single_point_path_drives_from_where_the_robot_is() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, math.pi))
    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive)
        nav.start([[1.0, 5.3]])
        status, _ = _drive(world, nav, 60.0)
        assert status.state is NavState.SUCCEEDED
        assert math.hypot(world.pose().x_m - 1.0, world.pose().y_m - 5.3) <= 0.1
        nav.start([[world.pose().x_m, world.pose().y_m]])  # already there
        assert nav.update().state is NavState.SUCCEEDED


class _OdomFromStart(SimDrive):
    """A drive whose odometry starts at 0, 0, 0 (like encoders), not at the map pose."""

    def __init__(self, name: str, world: SimWorld) -> None:
        super().__init__(name, world)
        p = world.pose()
        self._origin = (p.x_m, p.y_m, p.yaw_rad)

    def _odometry(self) -> Odometry:
        o = super()._odometry()
        x0, y0, yaw0 = self._origin
        c, s = math.cos(-yaw0), math.sin(-yaw0)
        dx, dy = o.x_m - x0, o.y_m - y0
        return Odometry(c * dx - s * dy, s * dx + c * dy, o.yaw_rad - yaw0, o.v_mps, o.w_radps, o.t_s)


def test_localise_maps_odometry_into_the_map() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.5))
    with _OdomFromStart("drive", world) as drive:
        assert (drive.odometry().x_m, drive.odometry().y_m) == pytest.approx((0.0, 0.0))
        nav = DiffDriveNavigator(drive)
        nav.localise(1.0, 0.7, 0.5)
        assert (nav.pose().x_m, nav.pose().y_m, nav.pose().yaw_rad) == pytest.approx((1.0, 0.7, 0.5))
        nav.start([[1.0, 0.7], [4.5, 0.7], [4.5, 5.2]])
        status, _ = _drive(world, nav, 120.0)
        assert status.state is NavState.SUCCEEDED
        assert math.hypot(world.pose().x_m - 4.5, world.pose().y_m - 5.2) <= 0.1


# ----------------------------------------------------------------------------------
# acceptance: a blocked path fails with its reason within its timeout
def test_blocked_path_fails_stalled_within_the_stall_timeout() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(0.7, 0.7, 0.0))
    world.add_block(4.5, 0.7, 0.25, "cart")
    settings = PursuitSettings(stall_timeout_s=2.0)
    contact: list[float] = []

    def watch() -> None:
        if world.blocked and not contact:
            contact.append(world.clock.now())

    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive, settings=settings)
        nav.start([[0.7, 0.7], [8.3, 0.7]])
        status, t_fail = _drive(world, nav, 120.0, on_step=watch)
        assert status.state is NavState.FAILED
        assert status.reason.startswith("stalled: commanded"), status.reason
        assert contact, "the robot never touched the block"
        # the stall timer runs from the last real movement, a moment before the contact
        assert 1.5 <= t_fail - contact[0] <= settings.stall_timeout_s + 3 * DT_S
        assert world.blocked_by == "block 'cart'"
        assert world.commanded_wheels() == (0.0, 0.0)
        assert drive.commanded_wheels() == (0.0, 0.0)
        assert status.remaining_m == pytest.approx(8.3 - (4.5 - 0.65), abs=0.05)
        assert nav.update() is status  # finished: no more commands


def test_no_progress_fails_within_the_progress_timeout() -> None:
    class SwappedWheels(SimDrive):  # a wiring fault: the robot turns the wrong way
        def _set_wheels(self, left_mps: float, right_mps: float) -> None:
            super()._set_wheels(right_mps, left_mps)

    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    with SwappedWheels("drive", world) as drive:
        nav = DiffDriveNavigator(drive, settings=PursuitSettings(progress_timeout_s=5.0))
        t0 = world.clock.now()
        nav.start([[1.0, 0.7], [1.0, 5.0]])
        status, t_fail = _drive(world, nav, 60.0)
        assert status.state is NavState.FAILED
        assert status.reason.startswith("no progress: "), status.reason
        assert 5.0 < t_fail - t0 <= 5.0 + 2 * DT_S
        assert world.commanded_wheels() == (0.0, 0.0)


def test_drive_unplugged_or_e_stop_fails_with_the_drive_s_reason() -> None:
    for hazard, expected in (
        ("unplug", "drive disconnected: drive: device unplugged"), ("estop", "drive fault: e-stop pressed")
    ):
        world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
        with SimDrive("drive", world) as drive:
            nav = DiffDriveNavigator(drive)
            nav.start([[1.0, 0.7], [8.0, 0.7]])
            for _ in range(40):
                nav.update()
                world.step(DT_S)
            if hazard == "unplug":
                world.unplug("drive")
            else:
                world.set_input("estop_pressed", True)
            status = nav.update()
            assert status.state is NavState.FAILED
            assert status.reason.startswith(expected), status.reason
            assert drive.health().state is not Health.OK


def test_cancel_stops_the_motors() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive)
        assert nav.update().state is NavState.IDLE
        nav.start([[1.0, 0.7], [8.0, 0.7]])
        for _ in range(40):
            nav.update()
            world.step(DT_S)
        assert world.commanded_wheels() != (0.0, 0.0)
        nav.cancel()
        assert world.commanded_wheels() == (0.0, 0.0)
        status = nav.update()
        assert (status.state, status.reason) == (NavState.IDLE, "cancelled")


@pytest.mark.parametrize(
    ("path", "message"),
    [
        ([], "with N >= 1"),
        ([1.0, 2.0], "with N >= 1"),
        ([[1.0, 2.0, 3.0]], "with N >= 1"),
        ([[1.0, math.nan]], "non-finite"),
        ("here", "must be (N, 2) coordinates"),
    ],
)
def test_bad_paths_are_rejected(path: Any, message: str) -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    drive = SimDrive("drive", world)
    for nav in (DiffDriveNavigator(drive), SimNavigator(world)):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            nav.start(path)
    with pytest.raises(ValueError, match="goal_heading_rad"):
        DiffDriveNavigator(drive).start([[2.0, 0.7]], goal_heading_rad=math.inf)


# ----------------------------------------------------------------------------------
# settings
def test_settings_from_a_config_table() -> None:
    s = PursuitSettings.from_mapping(
        {"lookahead_m": 0.5, "max_speed_mps": 0.2, "poll_drive": False, "stall_timeout_s": 3}
    )
    assert (s.lookahead_m, s.max_speed_mps, s.poll_drive, s.stall_timeout_s) == (0.5, 0.2, False, 3.0)


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ({"lookahead": 0.5}, "m.toml: navigator.lookahead = 0.5: unknown setting (did you mean lookahead_m?)"),
        ({"lookahead_m": "far"}, "m.toml: navigator.lookahead_m = 'far': must be a number"),
        ({"lookahead_m": True}, "m.toml: navigator.lookahead_m = True: must be a number"),
        ({"poll_drive": 1}, "m.toml: navigator.poll_drive = 1: must be true or false"),
        ({"max_speed_mps": -0.3}, "m.toml: navigator.max_speed_mps = -0.3: must be a positive number"),
        (
            {"arrival_tolerance_m": float("nan")},
            "m.toml: navigator.arrival_tolerance_m = nan: must be a positive number"
        ),
        ({"arrival_tolerance_m": 2.0}, "m.toml: navigator.arrival_tolerance_m = 2.0: must be at most 1 m"),
        ({"min_speed_mps": 0.5}, "m.toml: navigator.min_speed_mps = 0.5: must not exceed max_speed_mps (0.3)"),
        ({"min_turn_radps": 2.0}, "m.toml: navigator.min_turn_radps = 2.0: must not exceed max_turn_radps (1)"),
        ({"rotate_exit_rad": 0.6}, "m.toml: navigator.rotate_exit_rad = 0.6: must be below rotate_threshold_rad (0.5)"),
        ({"rotate_threshold_rad": 4.0}, "m.toml: navigator.rotate_threshold_rad = 4.0: must be at most pi"),
    ],
)
def test_bad_settings_are_one_line(table: dict[str, Any], expected: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        PursuitSettings.from_mapping(table, file="m.toml")
    assert str(info.value) == expected


def test_settings_reject_bad_values_in_code() -> None:
    with pytest.raises(ValueError, match="stall_timeout_s must be a positive number, got 0"):
        PursuitSettings(stall_timeout_s=0)


# ----------------------------------------------------------------------------------
# the sim navigator (teleporting kinematics)
def test_sim_navigator_follows_the_path_on_time() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    nav = SimNavigator(world, speed_mps=0.5, turn_rate_radps=1.0)
    nav.start([[1.0, 0.7], [5.0, 0.7], [5.0, 3.3]], goal_heading_rad=math.pi)
    world.step(4.0)
    status = nav.update()
    assert status.state is NavState.RUNNING
    assert (status.pose.x_m, status.pose.y_m) == pytest.approx((3.0, 0.7))
    assert status.remaining_m == pytest.approx(2.0 + 2.6)
    expected_s = 4.0 / 0.5 + (math.pi / 2) / 1.0 + 2.6 / 0.5 + (math.pi / 2) / 1.0
    while world.clock.now() < expected_s - 1e-9:
        world.step(1.0)
        if world.clock.now() < expected_s - 1e-9:
            assert nav.update().state is NavState.RUNNING
    status = nav.update()
    assert status.state is NavState.SUCCEEDED
    pose = world.pose()
    assert (pose.x_m, pose.y_m, abs(pose.yaw_rad)) == pytest.approx((5.0, 3.3, math.pi))
    assert world.odometry().x_m == pytest.approx(5.0)


def test_sim_navigator_fails_at_a_block_and_stops_short_of_it() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    world.add_block(4.0, 0.7, 0.2, "cart")
    nav = SimNavigator(world, speed_mps=0.3)
    nav.start([[1.0, 0.7], [8.0, 0.7]])
    t_contact = (4.0 - 0.6 - 1.0) / 0.3
    status, t_fail = _drive(world, nav, 60.0)
    assert status.state is NavState.FAILED
    assert status.reason.startswith("path blocked at (3.4"), status.reason
    assert status.reason.endswith("by block 'cart'")
    assert t_contact <= t_fail <= t_contact + 2 * DT_S
    p = world.pose()
    assert float(world.clearance([[p.x_m, p.y_m]])[0]) >= 0.4 - 1e-9
    assert world.blocked and world.collisions == 1


def test_sim_navigator_fails_into_a_wall_with_coarse_updates() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 3.0, 0.0))
    nav = SimNavigator(world, speed_mps=0.5)
    nav.start([[1.0, 3.0], [4.5, 3.0]])  # straight through a pillar
    world.step(60.0)
    status = nav.update()
    assert status.state is NavState.FAILED and status.reason.endswith("by wall")
    assert world.pose().x_m == pytest.approx(2.0 - 0.4, abs=0.005)


def test_sim_navigator_e_stop_unplug_cancel_and_battery() -> None:
    spec = BatterySpec(capacity_wh=100.0, idle_w=0.0, drive_w=36.0, lamp_w=0.0)
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0), battery=spec)
    nav = SimNavigator(world, speed_mps=0.1)
    nav.start([[1.0, 0.7], [8.0, 0.7]])
    world.step(10.0)
    nav.update()
    assert world.battery_fraction() == pytest.approx(0.999)  # 36 W for 10 s = 0.1 Wh
    nav.cancel()
    assert nav.update().state is NavState.IDLE
    world.step(10.0)
    assert world.battery_fraction() == pytest.approx(0.999)  # no drive power once cancelled
    nav.start([[8.0, 0.7]])
    world.set_input("estop_pressed", True)
    status = nav.update()
    assert status.state is NavState.FAILED and "e-stop" in status.reason
    world.set_input("estop_pressed", False)
    nav.start([[8.0, 0.7]])
    world.unplug("drive")
    status = nav.update()
    assert status.state is NavState.FAILED and status.reason == "drive unplugged: device unplugged"


def test_sim_navigator_rejects_bad_settings() -> None:
    world = SimWorld(SimClock(), PILLARS, start_pose=(1.0, 0.7, 0.0))
    with pytest.raises(ValueError, match="speed_mps"):
        SimNavigator(world, speed_mps=0.0)
    with pytest.raises(ValueError, match="turn_rate_radps"):
        SimNavigator(world, turn_rate_radps=-1.0)


# ----------------------------------------------------------------------------------
# a real planned route (planning.route.planner): the planner's paths touch its region's
# boundary, so it plans for the footprint plus a tracking margin (0.45 m vs 0.4 m)
def _planned_route(room: Polygon, n_stops: int, seed: int, region_m: float = PATH_CLEARANCE_M) -> Any:
    from planning.route.planner import plan_route

    region = room.buffer(-region_m)
    stops = np.array(_stops(room.buffer(-0.5), n_stops, seed))
    route = plan_route(region, stops[1:], stops[0])
    assert route.unreachable == []
    return route


@pytest.mark.parametrize(
    ("room_name", "region_m", "footprint_m", "seed"),
    [("hri_lab", 0.45, 0.4, 21), ("pillars", 0.45, 0.4, 21), ("hri_lab", 0.4, 0.38, 5), ("hri_lab", 0.4, 0.38, 8)],
)
def test_drives_a_planned_route_to_every_stop_within_0_1_m(
    room_name: str, region_m: float, footprint_m: float, seed: int
) -> None:
    room = _hri_room() if room_name == "hri_lab" else PILLARS
    route = _planned_route(room, 10, seed=seed, region_m=region_m)
    start = route.start_xy
    world = SimWorld(SimClock(), room, start_pose=(start[0], start[1], 0.0), robot=RobotSpec(radius_m=footprint_m))
    with SimDrive("drive", world) as drive:
        nav = DiffDriveNavigator(drive)
        for k, leg in zip(route.order, route.legs, strict=True):
            goal = route.stops_xy[k]
            nav.start(leg.path_xy)
            status, _ = _drive(world, nav, 60.0 + 10.0 * leg.length_m)
            assert status.state is NavState.SUCCEEDED, (k, status)
            world.step(0.5)
            p = world.pose()
            assert math.hypot(p.x_m - goal[0], p.y_m - goal[1]) <= 0.1, k
    assert world.collisions == 0, world.blocked_by


def test_sim_navigator_drives_a_planned_route_with_coarse_ticks() -> None:
    room = _hri_room()
    route = _planned_route(room, 10, seed=21)
    world = SimWorld(SimClock(), room, start_pose=(route.start_xy[0], route.start_xy[1], 0.0))
    nav = SimNavigator(world, speed_mps=0.3, turn_rate_radps=0.8)
    for k, leg in zip(route.order, route.legs, strict=True):
        nav.start(leg.path_xy)
        while (status := nav.update()).state is NavState.RUNNING:
            world.step(1.0)
        assert status.state is NavState.SUCCEEDED, (k, status)
        p = world.pose()
        assert math.hypot(p.x_m - route.stops_xy[k][0], p.y_m - route.stops_xy[k][1]) < 1e-6
    assert world.collisions == 0
