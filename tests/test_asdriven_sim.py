"""As driven (issue 12, part 3), the sim side: the sim navigator stops within a seeded
random distance of its goal (uniform in the disc, never into a wall), and the
localisation can be made to jump (the reported map pose moves, the true pose stays).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box

from drivers.base import NavState
from drivers.clock import SimClock
from drivers.sim.navigator import SimNavigator
from drivers.sim.scenario import parse_scenario
from drivers.sim.world import SimWorld

ROOM = box(0.0, 0.0, 8.0, 6.0)
RADIUS_M = 0.4  # RobotSpec's default


def _arrive(world: SimWorld, nav: SimNavigator, goal: tuple[float, float]) -> tuple[float, float]:
    p = world.pose()
    nav.start([[p.x_m, p.y_m], list(goal)])
    for _ in range(10_000):
        world.step(0.25)
        status = nav.update()
        if status.state is not NavState.RUNNING:
            break
    assert status.state is NavState.SUCCEEDED, status.reason
    q = world.pose()
    return (q.x_m - goal[0], q.y_m - goal[1])


def _goals(n: int) -> list[tuple[float, float]]:
    """``n`` distinct goals well inside the room."""
    g = np.random.default_rng(99).uniform((1.0, 1.0), (7.0, 5.0), size=(n, 2))
    return [(float(x), float(y)) for x, y in g]


def _offsets(seed: int, n: int, error_m: float = 0.1, goals: list[tuple[float, float]] | None = None) -> np.ndarray:
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0), seed=seed, arrival_error_m=error_m)
    nav = SimNavigator(world, speed_mps=4.0, turn_rate_radps=None)
    return np.array([_arrive(world, nav, goal) for goal in (goals or _goals(n))])


def test_sim_arrival_error_is_within_the_bound_uniform_in_the_disc_and_seeded() -> None:
    off = _offsets(seed=7, n=300)
    r = np.hypot(off[:, 0], off[:, 1])
    assert r.max() < 0.1
    assert (r > 1e-4).mean() > 0.99  # it does not stop on the goal
    # uniform in the disc: P(r < a R) = a^2, so the mean radius is 2R/3 and a quarter
    # of the arrivals fall within R/2
    assert r.mean() / 0.1 == pytest.approx(2.0 / 3.0, abs=0.05)
    assert (r < 0.05).mean() == pytest.approx(0.25, abs=0.07)
    quadrants = np.histogram(np.arctan2(off[:, 1], off[:, 0]), bins=4, range=(-math.pi, math.pi))[0]
    assert quadrants.min() > 0.15 * len(off)
    # reproducible from the seed and the goal, whatever came before; different with another seed
    goals = _goals(300)
    assert np.array_equal(_offsets(seed=7, n=20, goals=goals[:20][::-1]), off[:20][::-1])
    assert not np.allclose(_offsets(seed=8, n=20), off[:20])


def test_no_arrival_error_stops_on_the_goal() -> None:
    off = _offsets(seed=1, n=5, error_m=0.0)
    assert np.abs(off).max() < 1e-9


def test_the_arrival_step_never_touches_a_wall() -> None:
    # goals at exactly the robot's radius from the walls: half the disc is in the wall
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0), seed=3, arrival_error_m=0.1)
    nav = SimNavigator(world, speed_mps=2.0, turn_rate_radps=None)
    corner = (RADIUS_M + 1e-3, RADIUS_M + 1e-3)
    moved = 0
    for k in range(40):
        goal = corner if k % 2 == 0 else (4.0, RADIUS_M + 1e-3)
        dx, dy = _arrive(world, nav, goal)
        p = world.pose()
        assert float(world.clearance([[p.x_m, p.y_m]])[0]) >= RADIUS_M
        assert math.hypot(dx, dy) < 0.1
        moved += math.hypot(dx, dy) > 1e-6
    assert world.collisions == 0
    assert moved >= 20  # the free half of the disc is still used


def test_sim_navigator_rejects_a_bad_arrival_error() -> None:
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0))
    with pytest.raises(ValueError, match="arrival_error_m must be a number >= 0"):
        SimNavigator(world, arrival_error_m=-0.1)
    with pytest.raises(ValueError, match="arrival_error_m must be a number >= 0"):
        SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0), arrival_error_m=float("nan"))


# ------------------------------------------------------------------ localisation jumps
def test_a_localisation_jump_moves_the_reported_pose_not_the_robot() -> None:
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.5))
    world.jump_localisation(0.2, -0.1, 0.05, duration_s=30.0)
    odo, true = world.odometry(), world.pose()
    assert (odo.x_m, odo.y_m, odo.yaw_rad) == pytest.approx((2.2, 2.9, 0.55))
    assert (true.x_m, true.y_m, true.yaw_rad) == pytest.approx((2.0, 3.0, 0.5))
    assert world.localisation_offset() == pytest.approx((0.2, -0.1, 0.05))
    world.step(29.0)
    assert world.odometry().x_m == pytest.approx(2.2)
    world.step(2.0)
    assert world.odometry().x_m == pytest.approx(2.0)  # undone after its duration
    assert [f.kind for f in world.fired] == ["localisation_jump", "relocalised"]


def test_a_jump_lasts_until_the_navigator_sets_off() -> None:
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0))
    nav = SimNavigator(world, speed_mps=1.0, turn_rate_radps=None)
    world.jump_localisation(0.3, 0.0)
    world.step(100.0)
    assert world.odometry().x_m == pytest.approx(2.3)
    _arrive(world, nav, (5.0, 3.0))
    assert world.localisation_offset() == (0.0, 0.0, 0.0)
    assert world.odometry().x_m == pytest.approx(world.pose().x_m)
    # a timed jump that was already undone by the navigator is not undone twice
    world.jump_localisation(0.1, 0.0, duration_s=5.0)
    _arrive(world, nav, (3.0, 3.0))
    world.jump_localisation(0.0, 0.2)
    world.step(10.0)
    assert world.localisation_offset() == pytest.approx((0.0, 0.2, 0.0))


def test_scenario_localisation_jump_fires_on_its_trigger() -> None:
    scen = parse_scenario({"event": [
        {"kind": "localisation_jump", "at_stop": 1, "after_dwell_s": 30.0, "dx_m": -0.25, "duration_s": 10.0},
    ]})
    world = SimWorld(SimClock(), ROOM, start_pose=(2.0, 3.0, 0.0), scenario=scen)
    world.notify(stop_index=1, dwell_elapsed_s=29.0)
    assert world.odometry().x_m == pytest.approx(2.0)
    world.notify(stop_index=1, dwell_elapsed_s=30.0)
    assert world.odometry().x_m == pytest.approx(1.75)
    assert world.pending() == []
    world.step(10.0)
    assert world.odometry().x_m == pytest.approx(2.0)


def test_after_a_jump_the_next_leg_starts_from_the_true_pose() -> None:
    # the mission plans the leg from the pose it believes (jumped 0.3 m towards a wall);
    # the re-localised robot joins that path where it can without driving through the wall
    world = SimWorld(SimClock(), ROOM, start_pose=(1.0, RADIUS_M + 0.05, 0.0))
    nav = SimNavigator(world, speed_mps=1.0, turn_rate_radps=None)
    world.jump_localisation(0.0, -0.3)
    belief = world.odometry()
    nav.start([[belief.x_m, belief.y_m], [1.0, 2.0], [4.0, 2.0]])
    for _ in range(100):
        world.step(0.5)
        status = nav.update()
        if status.state is not NavState.RUNNING:
            break
    assert status.state is NavState.SUCCEEDED, status.reason
    assert world.collisions == 0
    assert (world.pose().x_m, world.pose().y_m) == pytest.approx((4.0, 2.0))
