"""Routes: legs, timing, JSON form and the PNG overlay (planning.route.planner)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, box
from shapely.geometry.base import BaseGeometry

from planning.errors import InputError
from planning.route.geodesic import GeodesicGraph
from planning.route.planner import MotionLimits, Route, plan_route, render_route_png, travel_time_s
from tests.shapes import as_polygon, as_region

HRI_LAB = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "hri_lab_polygon.geojson"
LIMITS = MotionLimits()  # 0.3 m/s, 0.3 m/s^2, 0.8 rad/s, 1.0 rad/s^2


def room_with_holes() -> shapely.Polygon:
    holes = [box(2.0, 2.0, 4.0, 3.0), box(6.0, 1.0, 6.8, 4.5), Point(3.0, 6.0).buffer(0.7)]
    return as_polygon(box(0, 0, 10, 8).difference(shapely.union_all(holes)).buffer(-0.3))


def random_points(region: BaseGeometry, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = region.bounds
    out = np.zeros((0, 2))
    while len(out) < n:
        c = rng.uniform((x0, y0), (x1, y1), size=(4 * n + 10, 2))
        out = np.vstack((out, c[shapely.contains_xy(region, c[:, 0], c[:, 1])]))
    return out[:n]


def check_route(region: BaseGeometry, route: Route, stops: np.ndarray) -> None:
    """Every leg inside the region, legs joined end to end through the stops in order."""
    closed_region = region.buffer(1e-9)
    here = np.asarray(route.start_xy)
    all_legs = [*route.legs, *([route.final_leg] if route.final_leg else [])]
    assert len(route.legs) == len(route.order)
    for k, leg in enumerate(all_legs):
        np.testing.assert_allclose(leg.path_xy[0], here, atol=0)
        if len(leg.path_xy) >= 2 and leg.length_m > 0:
            assert closed_region.covers(LineString(leg.path_xy)), k
        assert leg.length_m == pytest.approx(float(np.hypot(*np.diff(leg.path_xy, axis=0).T).sum()))
        if k < len(route.legs):
            np.testing.assert_allclose(leg.path_xy[-1], stops[route.order[k]], atol=1e-6)
        here = leg.path_xy[-1]
    assert route.length_m == pytest.approx(sum(leg.length_m for leg in all_legs))
    assert route.travel_s == pytest.approx(sum(leg.travel_s for leg in all_legs))


# ------------------------------------------------------------------- time model
def test_straight_leg_time_by_hand() -> None:
    # 3 m at 0.3 m/s, 0.3 m/s^2: 1 s up (0.15 m), 1 s down (0.15 m), 2.7 m at 0.3 m/s = 9 s
    assert travel_time_s([[0, 0], [3, 0]], LIMITS) == pytest.approx(11.0, abs=1e-12)
    # too short to reach full speed: triangle, 2 sqrt(s / a)
    assert travel_time_s([[0.0, 0.0], [0.1, 0.0]], LIMITS) == pytest.approx(2 * math.sqrt(0.1 / 0.3))
    # exactly v^2 / a = 0.3 m: both formulas agree (2 s)
    assert travel_time_s([[0.0, 0.0], [0.0, 0.3]], LIMITS) == pytest.approx(2.0)


def test_corner_turn_time_by_hand() -> None:
    # 90 degrees at 0.8 rad/s, 1.0 rad/s^2 (0.64 rad needed to reach full rate): pi/2 / 0.8 + 0.8
    turn_90 = (math.pi / 2) / 0.8 + 0.8
    path = [[0, 0], [3, 0], [3, 3]]
    assert travel_time_s(path, LIMITS) == pytest.approx(11.0 + turn_90 + 11.0)
    # facing backwards at the start: a half turn first
    turn_180 = math.pi / 0.8 + 0.8
    assert travel_time_s(path, LIMITS, initial_heading_rad=math.pi) == pytest.approx(22.0 + turn_90 + turn_180)
    # headings wrap: -170 deg -> 170 deg is a 20 degree turn (triangle profile, 0.35 rad < 0.64)
    small = math.radians(20)
    got = travel_time_s([[0, 0], [1, 0]], LIMITS, initial_heading_rad=math.radians(-20)) - travel_time_s(
        [[0, 0], [1, 0]], LIMITS
    )
    assert got == pytest.approx(2 * math.sqrt(small / 1.0))
    # repeated points are no segments
    assert travel_time_s([[0, 0], [0, 0], [3, 0], [3, 0]], LIMITS) == pytest.approx(11.0)
    assert travel_time_s([[1, 1]], LIMITS) == 0.0
    assert travel_time_s([[1, 1], [1, 1]], LIMITS, initial_heading_rad=2.0) == 0.0


def test_motion_limits_and_time_errors() -> None:
    with pytest.raises(InputError, match="max_speed_mps = 0.0: must be a positive finite number"):
        MotionLimits(max_speed_mps=0.0)
    with pytest.raises(InputError, match="max_turn_accel_radps2 = inf"):
        MotionLimits(max_turn_accel_radps2=math.inf)
    with pytest.raises(InputError, match=r"path_xy = \(2, 3\): must be an \(n, 2\) array"):
        travel_time_s(np.zeros((2, 3)), LIMITS)
    with pytest.raises(InputError, match="initial_heading_rad = nan: must be finite"):
        travel_time_s([[0, 0], [1, 0]], LIMITS, initial_heading_rad=math.nan)


# --------------------------------------------------------------------- planning
@pytest.mark.parametrize(("closed", "with_end"), [(False, False), (False, True), (True, False)])
def test_route_in_room_with_holes(closed: bool, with_end: bool) -> None:
    region = room_with_holes()
    pts = random_points(region, 32, seed=1)
    start, stops, end = pts[0], pts[1:31], pts[31]
    route = plan_route(region, stops, start, end_xy=end if with_end else None, closed=closed)
    assert sorted(route.order) == list(range(30)) and route.unreachable == []
    check_route(region, route, stops)
    if with_end or closed:
        assert route.final_leg is not None
        np.testing.assert_allclose(route.final_leg.path_xy[-1], end if with_end else start)
    else:
        assert route.final_leg is None
    assert route.length_m <= route.nearest_neighbour_m + 1e-9
    # heading on arrival = direction of the leg's last segment
    for leg, heading in zip(route.legs, route.arrival_heading_rad, strict=True):
        dx, dy = leg.path_xy[-1] - leg.path_xy[-2]
        assert heading == pytest.approx(math.atan2(dy, dx)) and leg.arrival_heading_rad == heading
    # each leg's time: its own polyline, starting from the previous arrival heading
    previous = None
    for leg in route.legs:
        assert leg.travel_s == pytest.approx(travel_time_s(leg.path_xy, LIMITS, initial_heading_rad=previous))
        previous = leg.arrival_heading_rad


def test_route_on_fixture_room() -> None:
    feature = json.loads(HRI_LAB.read_text())["features"][0]
    region = as_region(shapely.geometry.shape(feature["geometry"]).buffer(-0.4))
    pts = random_points(region, 41, seed=4)
    route = plan_route(region, pts[1:], pts[0], closed=True)
    assert sorted(route.order) == list(range(40))
    check_route(region, route, pts[1:])
    assert any(len(leg.path_xy) > 2 for leg in route.legs)  # some legs go round corners


@pytest.mark.parametrize("map_yaml", sorted((HRI_LAB.parent).glob("*.yaml")), ids=lambda p: p.stem)
def test_route_on_every_fixture_map(map_yaml: Path) -> None:
    """Room extracted from the map, eroded by the robot radius (planning.maps.extract)."""
    from planning.maps.extract import extract_room, reachable_region
    from planning.maps.loader import load_map

    grid = load_map(map_yaml)
    reach = reachable_region(extract_room(grid).polygon, grid, robot_radius_m=0.4)
    region = reach.region
    main = reach.components[0]
    stops = random_points(region, 50, seed=3)  # some may fall in other components
    start = random_points(main, 1, seed=4)[0]
    route = plan_route(region, stops, start, closed=True)
    in_main = shapely.intersects_xy(main, stops[:, 0], stops[:, 1])
    assert sorted(route.order) == np.flatnonzero(in_main).tolist()
    assert route.unreachable == np.flatnonzero(~in_main).tolist()
    check_route(region, route, stops)


def test_unreachable_stops_are_reported_not_visited() -> None:
    region = shapely.MultiPolygon([box(0, 0, 4, 4), box(6, 0, 9, 3)])
    stops = np.array([[1, 1], [7, 1], [3, 3], [5, 1], [2, 3]], dtype=float)
    route = plan_route(region, stops, [0.5, 0.5])
    assert route.unreachable == [1, 3]  # other component, outside
    assert sorted(route.order) == [0, 2, 4]
    check_route(region, route, stops)
    assert route.to_json()["unreachable"] == [1, 3]


def test_initial_heading_adds_the_first_turn() -> None:
    region = box(0, 0, 10, 10)
    free = plan_route(region, [[4, 1]], [1, 1])
    facing_back = plan_route(region, [[4, 1]], [1, 1], initial_heading_rad=math.pi)
    assert free.travel_s == pytest.approx(11.0)
    assert facing_back.travel_s == pytest.approx(11.0 + math.pi / 0.8 + 0.8)


def test_degenerate_routes() -> None:
    region = as_polygon(box(0, 0, 10, 10).difference(box(4, 4, 6, 6)))
    # no stops
    empty = plan_route(region, np.zeros((0, 2)), [1, 1])
    assert empty.order == [] and empty.legs == [] and empty.final_leg is None
    assert empty.length_m == 0.0 and empty.travel_s == 0.0
    to_end = plan_route(region, np.zeros((0, 2)), [1, 1], end_xy=[9, 9])
    assert to_end.final_leg is not None and to_end.length_m == pytest.approx(2 * math.hypot(3, 5), abs=1e-5)
    loop = plan_route(region, np.zeros((0, 2)), [1, 1], closed=True)
    assert loop.final_leg is not None and loop.final_leg.length_m == 0.0 and loop.travel_s == 0.0
    assert loop.final_leg.arrival_heading_rad == 0.0
    # one stop
    one = plan_route(region, [[1, 5]], [1, 1])
    assert one.order == [0] and one.length_m == pytest.approx(4.0)
    assert one.arrival_heading_rad == [pytest.approx(math.pi / 2)]
    # the start is a stop: a zero-length leg that faces the way the robot will drive
    same = plan_route(region, [[1, 1], [5, 1]], [1, 1])
    assert same.order == [0, 1]
    assert same.legs[0].length_m == 0.0 and same.legs[0].travel_s == 0.0
    assert same.arrival_heading_rad == [pytest.approx(0.0), pytest.approx(0.0)]
    assert same.travel_s == pytest.approx(travel_time_s([[1, 1], [5, 1]], LIMITS))
    # ... unless an initial heading is known
    known = plan_route(region, [[1, 1], [5, 1]], [1, 1], initial_heading_rad=1.0)
    assert known.arrival_heading_rad[0] == 1.0
    check_route(region, same, np.array([[1, 1], [5, 1]], dtype=float))


def test_json_form() -> None:
    region = room_with_holes()
    pts = random_points(region, 8, seed=2)
    route = plan_route(region, pts[1:7], pts[0], end_xy=pts[7])
    doc = json.loads(json.dumps(route.to_json(), allow_nan=False))
    assert set(doc) >= {"start", "order", "legs", "length_m", "travel_s", "unreachable", "end", "closed"}
    assert doc["start"] == list(route.start_xy) and doc["end"] == pytest.approx(pts[7].tolist())
    assert doc["order"] == route.order and doc["closed"] is False
    assert len(doc["legs"]) == 6
    for leg_doc, leg in zip(doc["legs"], route.legs, strict=True):
        assert leg_doc["path"] == leg.path_xy.tolist()
        assert leg_doc["length_m"] == leg.length_m
    assert doc["final_leg"]["path"][-1] == pytest.approx(pts[7].tolist())
    assert doc["length_m"] == route.length_m and doc["travel_s"] == route.travel_s


def test_mission_time_is_dwell_plus_travel() -> None:
    region = shapely.MultiPolygon([box(0, 0, 4, 4), box(6, 0, 9, 3)])
    route = plan_route(region, [[1, 1], [7, 1], [3, 3]], [0.5, 0.5])
    assert route.mission_s([10.0, 1000.0, 5.0]) == pytest.approx(15.0 + route.travel_s)  # stop 1 not visited
    with pytest.raises(InputError, match=r"dwell_s = \(2,\): must be 3 finite non-negative times"):
        route.mission_s([1.0, 2.0])
    with pytest.raises(InputError, match="dwell_s"):
        route.mission_s([1.0, -2.0, 3.0])


def test_bad_route_input() -> None:
    region = shapely.MultiPolygon([box(0, 0, 4, 4), box(6, 0, 9, 3)])
    with pytest.raises(InputError, match=r"start_xy = \[5.0, 1.0\]: is outside the reachable region"):
        plan_route(region, [[1, 1]], [5, 1])
    with pytest.raises(InputError, match=r"end_xy = \[5.0, 1.0\]: is outside the reachable region"):
        plan_route(region, [[1, 1]], [1, 2], end_xy=[5, 1])
    with pytest.raises(InputError, match=r"end_xy = \[7.0, 1.0\]: is not reachable from the start"):
        plan_route(region, [[1, 1]], [1, 2], end_xy=[7, 1])
    with pytest.raises(InputError, match="end_xy = .*a closed tour returns to the start"):
        plan_route(region, [[1, 1]], [1, 2], end_xy=[2, 2], closed=True)
    with pytest.raises(InputError, match=r"stops_xy = \(3,\)"):
        plan_route(region, [1, 2, 3], [1, 2])
    with pytest.raises(InputError, match=r"start_xy = \(1, 3\)"):
        plan_route(region, [[1, 1]], [1, 2, 3])
    with pytest.raises(InputError, match="initial_heading_rad = nan"):
        plan_route(region, [[1, 1]], [1, 2], initial_heading_rad=math.nan)
    with pytest.raises(InputError, match="graph = 'GeodesicGraph': was built for another region"):
        plan_route(region, [[1, 1]], [1, 2], graph=GeodesicGraph(box(0, 0, 1, 1)))


def test_graph_reuse_gives_the_same_route() -> None:
    region = room_with_holes()
    pts = random_points(region, 12, seed=9)
    graph = GeodesicGraph(region)
    a = plan_route(region, pts[1:], pts[0], graph=graph)
    b = plan_route(region, pts[1:], pts[0])
    assert a.order == b.order and a.length_m == b.length_m


# --------------------------------------------------------------------- rendering
def test_render_route_png(tmp_path: Path) -> None:
    region = as_polygon(box(0, 0, 10, 8).difference(box(4, 2, 6, 6)))
    stops = np.array([[8.0, 4.0], [2.0, 4.0]])
    route = plan_route(region, stops, [5.0, 1.0])
    out = tmp_path / "route.png"
    img = render_route_png(out, region, route, px_per_m=20.0)
    back = cv2.imread(str(out))
    # the map (8 x 10 m at 20 px/m, 20 px margins) under a 34 px title, over a 36 px scale
    # band (the map area at least 300 px high), a 250 px legend on its right
    assert back is not None and back.shape == img.shape == (34 + 300 + 36, 10 * 20 + 40 + 250, 3)
    np.testing.assert_array_equal(back, img)

    def pixel(x: float, y: float) -> tuple[int, ...]:
        return tuple(int(c) for c in img[int(round((8 - y) * 20 + 20 + 34)), int(round(x * 20 + 20))])

    assert pixel(5.0, 4.0) == (255, 255, 255)  # inside the hole: background
    assert pixel(1.0, 7.0) == (225, 240, 225)  # free floor
    assert pixel(8.0, 4.0) == (0, 140, 255)  # a stop
    leg_mid = route.legs[0].path_xy[:2].mean(axis=0)
    assert pixel(*leg_mid) in {(200, 90, 20)}  # the first leg's first segment


def test_render_route_png_errors(tmp_path: Path) -> None:
    region = box(0, 0, 2, 2)
    route = plan_route(region, [[1, 1]], [0.5, 0.5])
    with pytest.raises(InputError, match="missing/route.png: cannot write the route image"):
        render_route_png(tmp_path / "missing" / "route.png", region, route)
    with pytest.raises(InputError, match="px_per_m = 0.0: must be a positive number"):
        render_route_png(tmp_path / "route.png", region, route, px_per_m=0.0)


def _ink(img: np.ndarray, rows: slice, cols: slice) -> int:
    """Pixels that are neither background nor free floor in a part of the image."""
    part = img[rows, cols].reshape(-1, 3)
    bg = np.all(part == (255, 255, 255), axis=1) | np.all(part == (225, 240, 225), axis=1)
    return int(np.count_nonzero(~bg))


def test_route_png_has_a_title_a_legend_and_a_scale_bar(tmp_path: Path) -> None:
    region = as_polygon(box(0, 0, 10, 8).difference(box(4, 2, 6, 6)))
    route = plan_route(region, np.array([[8.0, 4.0], [2.0, 4.0]]), [5.0, 1.0])
    img = render_route_png(tmp_path / "route.png", region, route, px_per_m=20.0, title="test room")
    h, w = img.shape[:2]
    map_w = 10 * 20 + 40
    assert _ink(img, slice(0, 34), slice(0, w)) > 200  # the title's text
    assert _ink(img, slice(34, h - 36), slice(map_w, w)) > 500  # the legend: markers and text
    # the scale bar: 2 m (a fifth of the 10 m map, rounded to 1-2-5) is 40 px at 20 px/m
    row = img[h - 18, 20:map_w]
    dark = np.flatnonzero(np.all(row == (60, 60, 60), axis=1))
    run = dark[: np.argmax(np.diff(np.append(dark, 10**6)) > 1) + 1]  # the bar: the first dark run
    assert run.size and run[0] <= 1 and 40 <= run[-1] - run[0] <= 43  # 40 px, the line's caps
    plain = render_route_png(tmp_path / "plain.png", region, route, px_per_m=20.0)
    assert not np.array_equal(plain[:34], img[:34])  # the title is what was asked for


def test_stop_numbers_never_overlap_on_a_dense_route() -> None:
    """422 stops on a small image (the HRI Lab plan's count): numbers that would overlap
    another number or stop are left out, the rest are drawn apart."""
    from planning.route.planner import place_labels

    rng = np.random.default_rng(3)
    anchors = rng.integers(10, 650, size=(422, 2))
    sizes = np.tile([22, 10], (422, 1))
    taken = np.zeros((660, 660), dtype=bool)
    for x, y in anchors:
        taken[y - 3:y + 4, x - 3:x + 4] = True
    dots = taken.copy()
    boxes = place_labels(anchors, sizes, 3, (660, 660), taken)
    placed = [b for b in boxes if b is not None]
    assert 50 < len(placed) < 422
    cover = np.zeros((660, 660), dtype=np.int64)
    for x0, y0, x1, y1 in placed:
        assert 0 <= x0 < x1 <= 660 and 0 <= y0 < y1 <= 660
        cover[y0:y1, x0:x1] += 1
    assert cover.max() == 1  # no two numbers share a pixel
    assert not (cover.astype(bool) & dots).any()  # no number over a stop
    # a sparse route gets every number
    sparse = place_labels(np.array([[100, 100], [300, 300]]), np.array([[22, 10], [22, 10]]), 3, (660, 660))
    assert all(b is not None for b in sparse)
