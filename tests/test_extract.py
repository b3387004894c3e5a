"""Room extraction: outlines, selection, holes and specks, fidelity, reachable region, errors."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError, InputError, RoomError, ZoneError
from planning.maps.extract import (
    LOST_SHARE_WARN,
    close_free,
    extract_room,
    reachable_region,
    room_from_polygon,
    room_reachable,
)
from planning.maps.fidelity import measure_fidelity, outline_hausdorff
from planning.maps.loader import load_map
from planning.maps.occupancy import OccupancyGrid
from planning.maps.outline import component_polygon, mask_polygons, trace_rings
from sim_fixtures import synthetic

from .conftest import MAPS

RES = 0.05


def make_grid(
    free: np.ndarray,
    occupied: np.ndarray | None = None,
    *,
    resolution_m: float = RES,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> OccupancyGrid:
    """A grid from a free mask; non-free cells are occupied unless ``occupied`` says which."""
    free = np.asarray(free, dtype=bool)
    occ = ~free if occupied is None else np.asarray(occupied, dtype=bool) & ~free
    return OccupancyGrid(
        free=free,
        occupied=occ,
        unknown=~free & ~occ,
        resolution_m=resolution_m,
        origin_x_m=origin[0],
        origin_y_m=origin[1],
        origin_yaw_rad=origin[2],
    )


def room_mask(h: int, w: int, rooms: list[tuple[int, int, int, int]]) -> np.ndarray:
    """Free rectangles ``(r0, r1, c0, c1)`` in an occupied grid."""
    m = np.zeros((h, w), dtype=bool)
    for r0, r1, c0, c1 in rooms:
        m[r0:r1, c0:c1] = True
    return m


def cells_union(mask: np.ndarray) -> BaseGeometry:
    """Slow reference: the union of one box per True cell, pixel-edge coordinates."""
    rows, cols = np.nonzero(mask)
    return shapely.union_all(shapely.box(cols, rows, cols + 1, rows + 1))


# -- exact outlines -----------------------------------------------------------------------


def test_trace_rings_of_one_cell_and_orientation() -> None:
    m = np.zeros((3, 3), dtype=bool)
    m[1, 1] = True
    (ring,) = trace_rings(m)
    assert ring.tolist() == [[1, 1], [2, 1], [2, 2], [1, 2], [1, 1]]
    frame = np.ones((4, 4), dtype=bool)
    frame[1:3, 1:3] = False
    rings = trace_rings(frame)
    signs = sorted(float(np.sign(_signed(r))) for r in rings)
    assert signs == [-1.0, 1.0]  # outer ring positive, hole negative


def _signed(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def test_diagonal_cells_are_not_connected() -> None:
    m = np.zeros((4, 4), dtype=bool)
    m[1, 1] = m[2, 2] = True
    rings = trace_rings(m)
    assert len(rings) == 2
    polys = [shapely.Polygon(r) for r in rings]
    assert not polys[0].intersects(polys[1])  # the saddle corner is split apart


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 14), st.integers(1, 14))))
def test_mask_polygons_match_the_union_of_cells(mask: np.ndarray) -> None:
    got = mask_polygons(mask)
    assert got.is_valid
    ref = cells_union(mask)
    assert got.area == pytest.approx(mask.sum(), abs=1e-3)
    assert shapely.symmetric_difference(got, ref).area < 1e-3


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 16), st.integers(1, 16))))
def test_component_polygon_is_valid_and_exact(mask: np.ndarray) -> None:
    import cv2

    n, labels = cv2.connectedComponents(mask.view(np.uint8), connectivity=4)
    for label in range(1, n):
        region = labels == label
        polygon, hole_cells = component_polygon(region)
        assert polygon.is_valid
        assert isinstance(polygon, shapely.Polygon)
        assert polygon.area == pytest.approx(region.sum(), abs=1e-3)
        assert shapely.symmetric_difference(polygon, cells_union(region)).area < 1e-3
        assert len(hole_cells) == len(polygon.interiors)


def test_component_polygon_rejects_two_regions() -> None:
    m = np.zeros((3, 5), dtype=bool)
    m[1, 1] = m[1, 3] = True
    with pytest.raises(GeometryError, match="not 4-connected"):
        component_polygon(m)
    with pytest.raises(GeometryError, match="no cell"):
        component_polygon(np.zeros((2, 2), dtype=bool))


# -- closing --------------------------------------------------------------------------------


def test_closing_seals_a_missing_wall_pixel_and_keeps_thin_walls() -> None:
    free = room_mask(40, 81, [(2, 38, 2, 40), (2, 38, 41, 79)])  # a 1-cell wall at column 40
    free[20, 40] = True  # one missing wall pixel joins the rooms
    grid = make_grid(free)
    closed = close_free(grid, 0.1)
    assert not closed[20, 40]
    assert closed[10, 39] and closed[10, 41]  # free next to the thin wall stays free
    joined = extract_room(grid, seed_xy=(0.5, 1.0), closing_radius_m=0.0, simplify="none")
    sealed = extract_room(grid, seed_xy=(0.5, 1.0), closing_radius_m=0.1, simplify="none")
    assert joined.area_m2 > 1.9 * sealed.area_m2
    assert sealed.exact.area == pytest.approx(36 * 38 * RES**2 - 2 * RES**2, abs=0.02)


# -- selection ------------------------------------------------------------------------------


def test_closing_rounds_room_corners_slightly() -> None:
    # the opening of free space by the closing disk takes the corner cells a disk of
    # 2 cells cannot reach: 2 per corner of a rectangle
    free = room_mask(30, 40, [(2, 28, 2, 38)])
    room = extract_room(make_grid(free), simplify="none")
    assert room.exact.area == pytest.approx((26 * 36 - 8) * RES**2)


def test_default_takes_the_largest_region_away_from_the_edge() -> None:
    # a big region open to the map edge (like a floor plan's margin) and two rooms
    free = np.zeros((60, 100), dtype=bool)
    free[:, 80:] = True  # 60 x 20 cells touching the edge
    free[5:25, 5:35] = True  # 600 cells
    free[30:50, 5:30] = True  # 500 cells
    room = extract_room(make_grid(free), simplify="none", closing_radius_m=0.0)
    assert room.area_m2 == pytest.approx(600 * RES**2)
    assert room.selection.startswith("largest free region (3 region(s)")
    assert "touching the map edge passed over" in room.selection


def test_default_falls_back_to_the_largest_when_all_touch_the_edge() -> None:
    free = np.zeros((30, 30), dtype=bool)
    free[:, :10] = True
    free[:, 20:] = True
    free[:5, 20:] = True
    room = extract_room(make_grid(free), simplify="none", closing_radius_m=0.0)
    assert room.area_m2 == pytest.approx(30 * 10 * RES**2)
    assert "all touching the map edge" in room.selection


def test_seed_picks_its_region() -> None:
    free = room_mask(40, 80, [(2, 38, 2, 50), (2, 38, 52, 78)])
    grid = make_grid(free)
    small = extract_room(grid, seed_xy=(3.2, 1.0), simplify="none", closing_radius_m=0.0)
    assert small.area_m2 == pytest.approx(36 * 26 * RES**2)
    assert small.selection == "seed (3.2, 1)"
    assert small.seed_xy == (3.2, 1.0)
    assert extract_room(grid, simplify="none", closing_radius_m=0.0).area_m2 == pytest.approx(36 * 48 * RES**2)


def test_zone_keeps_the_largest_part_inside_and_says_what_it_dropped() -> None:
    free = room_mask(40, 80, [(2, 38, 2, 50), (2, 38, 52, 78)])
    grid = make_grid(free)
    # x 1.0..3.0 m: 30 columns of the left room (1.0..2.5) and 10 of the right one
    zone = shapely.box(1.0, 0.5, 3.1, 1.5)
    room = extract_room(grid, zone=zone, zone_file="zone.geojson", simplify="none", closing_radius_m=0.0)
    assert room.area_m2 == pytest.approx(1.5 * 1.0, abs=1e-9)
    assert room.selection.startswith("zone zone.geojson (largest of 2 free parts inside it; 1 dropped")
    assert room.zone is zone


# -- holes and specks -----------------------------------------------------------------------


def furnished_grid() -> tuple[OccupancyGrid, np.ndarray]:
    free = room_mask(60, 80, [(2, 58, 2, 78)])
    free[20:40, 20:40] = False  # a 1 m x 1 m table: a hole
    free[45:47, 60:62] = False  # a 2 x 2 cell chair leg: a speck (0.01 m^2)
    return make_grid(free), free


def test_furniture_stays_a_hole_and_specks_are_filled() -> None:
    grid, free = furnished_grid()
    for mode in ("none", "rectilinear", "dp"):
        room = extract_room(grid, simplify=mode, min_area_m2=0.1, closing_radius_m=0.0)
        assert room.hole_count == 1, mode
        assert room.specks_filled == 1
        assert room.specks_area_m2 == pytest.approx(4 * RES**2)
        assert len(room.exact.interiors) == 2  # the closed free region keeps both
        assert shapely.Polygon(room.polygon.interiors[0]).area == pytest.approx(1.0, abs=1e-9)
    exact = extract_room(grid, simplify="none", closing_radius_m=0.0)
    assert exact.fidelity is not None
    assert exact.fidelity.area_gained_m2 == pytest.approx(4 * RES**2)  # the filled speck
    assert exact.fidelity.area_lost_m2 == pytest.approx(0.0, abs=1e-12)
    assert exact.fidelity.hausdorff_m == pytest.approx(0.0, abs=1e-9)
    assert exact.area_m2 == pytest.approx(free.sum() * RES**2 + 4 * RES**2)
    kept = extract_room(grid, simplify="none", min_area_m2=0.0, closing_radius_m=0.0)
    assert kept.hole_count == 2 and kept.specks_filled == 0


# -- fidelity -------------------------------------------------------------------------------


def test_fidelity_numbers_on_a_hand_made_case() -> None:
    reference = shapely.box(0, 0, 2, 1)  # 2 m^2
    polygon = shapely.box(1, 0, 3, 1)  # shifted by 1 m
    f = measure_fidelity(polygon, reference)
    assert f.iou == pytest.approx(1 / 3)
    assert f.area_gained_m2 == pytest.approx(1.0)
    assert f.area_lost_m2 == pytest.approx(1.0)
    assert f.reference_area_m2 == pytest.approx(2.0)
    assert f.lost_share == pytest.approx(0.5)
    assert f.hausdorff_m == pytest.approx(1.0)
    # filled holes: overlay on the outline, the holes' area counted as gained
    with_hole = shapely.Polygon(reference.exterior, [[(0.2, 0.2), (0.4, 0.2), (0.4, 0.4), (0.2, 0.4)]])
    g = measure_fidelity(reference, with_hole, reference)
    assert g.area_gained_m2 == pytest.approx(0.04)
    assert g.area_lost_m2 == pytest.approx(0.0, abs=1e-12)
    assert g.iou == pytest.approx(1.96 / 2.0)
    assert g.hausdorff_m == pytest.approx(0.0)


def test_outline_hausdorff_sees_a_dropped_hole() -> None:
    a = shapely.box(0, 0, 10, 10)
    b = a.difference(shapely.box(4, 4, 5, 5))
    assert outline_hausdorff(a, b, step_m=0.05) == pytest.approx(math.hypot(0, 5.0))
    assert outline_hausdorff(a, a) == 0.0


def test_lost_share_warning() -> None:
    # a round room: a coarse rectilinear outline loses a visible share of it
    yy, xx = np.mgrid[0:80, 0:80]
    free = (yy - 39.5) ** 2 + (xx - 39.5) ** 2 < 35**2
    grid = make_grid(free)
    coarse = extract_room(grid, tolerance_m=0.4)
    fine = extract_room(grid, tolerance_m=0.02)
    assert coarse.fidelity is not None and fine.fidelity is not None
    assert coarse.fidelity.lost_share > LOST_SHARE_WARN
    assert any("loses" in w and "%" in w for w in coarse.warnings)
    assert fine.fidelity.lost_share <= LOST_SHARE_WARN
    assert not fine.warnings


# -- yaw ------------------------------------------------------------------------------------


def test_yaw_map_room_is_the_rotated_grid_room() -> None:
    free = room_mask(40, 60, [(2, 38, 2, 58)])
    free[10:20, 10:15] = False
    plain = make_grid(free)
    yaw = make_grid(free, origin=(1.5, -2.0, 0.5))
    a = extract_room(plain, simplify="rectilinear")
    b = extract_room(yaw, simplify="rectilinear")
    assert b.polygon.is_valid and b.hole_count == 1
    assert b.area_m2 == pytest.approx(a.area_m2, rel=1e-9)
    assert b.vertex_count == a.vertex_count == 8
    # the same room: the plain one moved by the origin's pose
    moved = affinity.rotate(a.polygon, 0.5, origin=(0, 0), use_radians=True)
    moved = affinity.translate(moved, 1.5, -2.0)
    assert shapely.symmetric_difference(moved, b.polygon).area < 1e-9
    # a free cell centre is inside, an obstacle cell centre is not
    fx, fy = yaw.cell_to_world(5, 5)
    ox, oy = yaw.cell_to_world(15, 12)
    assert b.polygon.contains(shapely.Point(float(fx), float(fy)))
    assert not b.polygon.contains(shapely.Point(float(ox), float(oy)))
    seed = yaw.cell_to_world(30, 40)
    c = extract_room(yaw, seed_xy=(float(seed[0]), float(seed[1])), simplify="none", closing_radius_m=0.0)
    assert c.area_m2 == pytest.approx(free.sum() * RES**2)


# -- real and synthetic maps ----------------------------------------------------------------

SMALL_HOUSE_SEEDS = [(-6.25, -3.0), (1.0, 3.75), (5.5, -2.5), (3.0, -3.75)]


@pytest.mark.parametrize("seed", SMALL_HOUSE_SEEDS)
def test_small_house_rooms(seed: tuple[float, float]) -> None:
    grid = load_map(MAPS / "small_house.yaml")
    room = extract_room(grid, seed_xy=seed)
    assert room.polygon.is_valid and room.exact.is_valid
    assert room.hole_count >= 4  # the furniture islands
    assert room.polygon.contains(shapely.Point(seed))
    assert room.fidelity is not None and room.fidelity.iou >= 0.97


@pytest.mark.parametrize("name", ["hri_lab", "tenbenham"])
def test_real_scans_rectilinear(name: str) -> None:
    grid = load_map(MAPS / f"{name}.yaml")
    room = extract_room(grid, tolerance_m=0.1)
    assert room.polygon.is_valid
    assert room.fidelity is not None
    # noisy GMapping outlines: 0.95 at 0.1 m (see the report), 0.97 from 0.025 m
    assert room.fidelity.iou >= 0.95
    assert 60 <= room.vertex_count <= 200
    fine = extract_room(grid, tolerance_m=0.025)
    assert fine.fidelity is not None and fine.fidelity.iou >= 0.97


@pytest.mark.parametrize("name", ["hri_lab", "tenbenham"])
@pytest.mark.parametrize("tol", [0.05, 0.1, 0.2])
def test_real_scans_stay_within_the_tolerance(name: str, tol: float) -> None:
    # the scans' ragged outlines once ended up to twice the tolerance away (points past a
    # corner, crossing lines of a thin wall's two sides)
    room = extract_room(load_map(MAPS / f"{name}.yaml"), tolerance_m=tol)
    assert room.fidelity is not None
    assert room.fidelity.hausdorff_m <= tol * math.sqrt(2) * (1 + 1e-6)


def test_an_outline_straying_past_the_corner_allowance_is_warned() -> None:
    # small_house at 0.3 m: holes smaller than the tolerance close, and their outlines
    # end 1.6 m from the room's; at 0.1 m nothing strays
    grid = load_map(MAPS / "small_house.yaml")
    for tol in (0.1, 0.3):
        room = extract_room(grid, seed_xy=SMALL_HOUSE_SEEDS[0], tolerance_m=tol)
        assert room.fidelity is not None
        strays = room.fidelity.hausdorff_m > tol * math.sqrt(2) * (1 + 1e-6)
        assert strays == (tol == 0.3)
        assert strays == any("strays up to" in w for w in room.warnings)


@pytest.mark.parametrize("tol", [0.1, 0.15, 0.2])
def test_small_house_stays_within_the_tolerance(tol: float) -> None:
    # at 0.15 m a hole's fold once strayed 1.67 x the tolerance: its far points lay
    # inside a long edge along an axis, between two fit points, and went unchecked
    room = extract_room(load_map(MAPS / "small_house.yaml"), seed_xy=SMALL_HOUSE_SEEDS[0], tolerance_m=tol)
    assert room.fidelity is not None
    assert room.fidelity.hausdorff_m <= tol * math.sqrt(2) * (1 + 1e-6)


@pytest.mark.parametrize("seed", [101, 202, 303, 404])
def test_unseen_noisy_synthetic_rooms(seed: int) -> None:
    m = synthetic.noisy_room(seed)
    img = m.image
    grid = make_grid(img == 254, img == 0)
    room = extract_room(grid)
    truth = measure_fidelity(room.polygon, m.free_polygon)
    assert truth.iou >= 0.97
    assert room.hole_count == len(m.free_polygon.interiors)


def test_two_rooms_by_seed_on_the_synthetic_map() -> None:
    grid = load_map(MAPS / "synthetic" / "two_rooms.yaml")
    room = extract_room(grid, seed_xy=(1.0, 1.0))
    assert room.polygon.is_valid
    assert room.fidelity is not None and room.fidelity.iou >= 0.97


# -- reachable ------------------------------------------------------------------------------


def door_grid(door_cells: int) -> OccupancyGrid:
    free = room_mask(60, 122, [(2, 58, 2, 60), (2, 58, 62, 120)])
    free[30 : 30 + door_cells, 60:62] = True
    return make_grid(free)


def test_narrow_door_splits_the_reachable_region() -> None:
    grid = door_grid(12)  # a 0.6 m door: a 0.8 m robot cannot pass
    room = extract_room(grid, simplify="none")
    reach = reachable_region(room.polygon, grid, robot_radius_m=0.4)
    assert len(reach.components) == 2
    assert reach.components[0].area >= reach.components[1].area
    assert reach.area_m2 == pytest.approx(sum(reach.component_areas_m2))
    assert reach.region.within(room.polygon.buffer(-0.4 + 1e-9))
    wide = door_grid(24)  # 1.2 m: one component
    room_w = extract_room(wide, simplify="none")
    assert len(reachable_region(room_w.polygon, wide, robot_radius_m=0.4).components) == 1


def exact_clearance(room: shapely.Polygon, grid: OccupancyGrid, blocked: np.ndarray, r: float) -> BaseGeometry:
    """Slow reference: the eroded room minus every blocked cell's square buffered by r."""
    rows, cols = np.nonzero(blocked)
    cells = shapely.box(cols, rows, cols + 1, rows + 1)
    world = affinity.affine_transform(shapely.union_all(cells), grid.pixel_to_world_affine())
    return room.buffer(-r).difference(world.buffer(r, quad_segs=32))


def test_reachable_is_a_conservative_fit_of_the_exact_clearance() -> None:
    free = room_mask(50, 70, [(2, 48, 2, 68)])
    occupied = ~free
    free[20:23, 30:33] = False  # a pillar (a filled speck: the room covers it)
    grid = make_grid(free, occupied | ~free)
    room = extract_room(grid, simplify="none")
    assert room.hole_count == 0 and room.specks_filled == 1
    reach = reachable_region(room.polygon, grid, robot_radius_m=0.3)
    ref = exact_clearance(room.polygon, grid, grid.occupied, 0.3)
    assert reach.region.difference(ref).area < 1e-6  # never closer than the radius
    # at most one half-cell diagonal lost along the clearance outlines (walls and pillar)
    outline_m = ref.length
    assert 0 < ref.area - reach.area_m2 <= outline_m * RES * math.sqrt(2) / 2


def test_avoid_unknown_keeps_clear_of_unknown_cells() -> None:
    free = room_mask(50, 70, [(2, 48, 2, 68)])
    occupied = ~free
    free[20:30, 30:40] = False  # unknown patch inside the room (not occupied)
    grid = make_grid(free, occupied)
    room = extract_room(grid, simplify="none")
    assert room.hole_count == 1
    room_filled = room_from_polygon(shapely.Polygon(room.polygon.exterior), source="test")
    plain = reachable_region(room_filled.polygon, grid, robot_radius_m=0.3)
    careful = reachable_region(room_filled.polygon, grid, robot_radius_m=0.3, avoid_unknown=True)
    patch_x, patch_y = grid.cell_to_world(25, 35)
    centre = shapely.Point(float(patch_x), float(patch_y))
    assert plain.region.contains(centre)
    assert not careful.region.contains(centre)
    assert careful.avoid_unknown and careful.area_m2 < plain.area_m2


def test_exact_outline_holds_every_non_free_cell_as_a_hole() -> None:
    # one occupied speck, one unknown speck, one speck of free cells the closing removes
    free = room_mask(50, 70, [(2, 48, 2, 68)])
    occupied = ~free
    occupied[10, 10] = True
    free[10, 10] = False
    free[30, 50] = False  # unknown (neither free nor occupied)
    grid = make_grid(free, occupied)
    room = extract_room(grid)
    assert room.specks_filled == 2 and room.hole_count == 0
    assert len(room.exact.interiors) == 2
    holes = sorted(shapely.Polygon(r).centroid.coords[0] for r in room.exact.interiors)
    want = sorted(tuple(float(v) for v in grid.cell_to_world(r, c)) for r, c in ((10, 10), (30, 50)))
    assert holes == [pytest.approx(w) for w in want]
    assert room.exact.area == pytest.approx(close_free(grid, room.closing_radius_m).sum() * RES**2)


def test_room_reachable_is_the_exact_erosion_and_clears_every_non_free_cell() -> None:
    free = room_mask(50, 70, [(2, 48, 2, 68)])
    free[20, 30] = False  # an occupied speck (filled in the simplified room)
    free[30, 50] = False
    occupied = ~free
    occupied[30, 50] = False  # ... and an unknown one
    grid = make_grid(free, occupied)
    room = extract_room(grid)
    reach = room_reachable(room, robot_radius_m=0.3)
    assert reach.region.equals(reachable_region(room.exact, robot_radius_m=0.3).region)
    # the slow reference: the erosion of the room minus every non-free cell buffered by r
    ref = exact_clearance(room.polygon, grid, ~free, 0.3)
    assert reach.region.symmetric_difference(ref).area < 5e-3  # buffer arcs are chords
    assert reach.region.difference(ref.buffer(0.003)).area < 1e-9  # never closer than about the radius
    # the grid clearance is conservative: it keeps less than the exact erosion
    grid_reach = reachable_region(room.exact, grid, robot_radius_m=0.3)
    assert grid_reach.area_m2 < reach.area_m2
    for cell in ((20, 30), (30, 50)):  # both specks, the unknown one too
        x, y = grid.cell_to_world(*cell)
        assert reach.region.distance(shapely.Point(float(x), float(y))) >= 0.3 - 1e-6


def test_reachable_without_grid_is_the_erosion() -> None:
    room = shapely.box(0, 0, 4, 3)
    reach = reachable_region(room, robot_radius_m=0.5)
    assert reach.area_m2 == pytest.approx(3.0 * 2.0)
    assert reach.robot_radius_m == 0.5


def test_nothing_reachable_is_a_geometry_error() -> None:
    with pytest.raises(GeometryError, match="nothing is reachable"):
        reachable_region(shapely.box(0, 0, 0.6, 5), robot_radius_m=0.4)
    grid = door_grid(12)
    room = extract_room(grid, simplify="none")
    with pytest.raises(GeometryError, match="occupied cells"):
        reachable_region(room.polygon, grid, robot_radius_m=1.5)


def test_robot_radius_must_be_positive() -> None:
    with pytest.raises(InputError, match="robot_radius_m = 0"):
        reachable_region(shapely.box(0, 0, 1, 1), robot_radius_m=0)


# -- room from a polygon --------------------------------------------------------------------


def test_room_from_polygon_uses_it_as_is() -> None:
    poly = shapely.Polygon([(0, 0), (3, 0), (3, 2), (0, 2)], [[(1, 1), (1.5, 1), (1.5, 1.5), (1, 1.5)]])
    room = room_from_polygon(poly, source="room.geojson")
    assert room.polygon is poly and room.fidelity is None and room.simplify == "none"
    assert room.selection == "polygon from room.geojson"
    assert room.hole_count == 1 and room.vertex_count == 8
    multi = shapely.MultiPolygon([shapely.box(0, 0, 1, 1)])
    assert room_from_polygon(multi, source="m").area_m2 == 1.0


@pytest.mark.parametrize(
    "geom, match",
    [
        (shapely.LineString([(0, 0), (1, 1)]), "expected one Polygon"),
        (shapely.MultiPolygon([shapely.box(0, 0, 1, 1), shapely.box(2, 0, 3, 1)]), "expected one Polygon"),
        (shapely.Polygon(), "empty"),
        (shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]), "not valid"),
        (shapely.Polygon([(0, 0), (1, 0), (2, 0)]), "not valid"),
    ],
)
def test_room_from_polygon_errors(geom: BaseGeometry, match: str) -> None:
    with pytest.raises(RoomError, match=match) as err:
        room_from_polygon(geom, source="bad.geojson")
    assert str(err.value).startswith("bad.geojson: ")
    assert "\n" not in str(err.value)


def test_room_from_polygon_rejects_nan() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # shapely notes the NaN
        geom = shapely.Polygon([(0, 0), (1, 0), (1, math.nan)])
    with pytest.raises(RoomError, match="finite"):
        room_from_polygon(geom, source="bad.geojson")


# -- error paths ----------------------------------------------------------------------------


def simple_grid() -> OccupancyGrid:
    free = room_mask(40, 60, [(2, 38, 2, 58)])
    free[10, 10] = False  # an occupied cell
    unknown = np.zeros_like(free)
    unknown[20, 20] = True
    free[20, 20] = False
    g = make_grid(free, ~free & ~unknown)
    return OccupancyGrid(
        free=g.free, occupied=g.occupied, unknown=g.unknown, resolution_m=RES, source=None
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"seed_xy": (10.0, 1.0)}, r"seed = \(10.0, 1.0\): the seed is outside the map \(the map spans x 0.00..3.00"),
        ({"seed_xy": (-0.01, 1.0)}, "outside the map"),
        ({"seed_xy": (0.525, 1.475)}, "on an occupied cell"),
        ({"seed_xy": (1.025, 0.975)}, "on an unknown cell"),
        ({"seed_xy": (0.125, 1.875)}, "free cell that the closing"),  # a room corner
        ({"seed_xy": (math.nan, 1.0)}, "finite"),
    ],
)
def test_seed_errors(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ZoneError, match=match) as err:
        extract_room(simple_grid(), **kwargs)
    assert "\n" not in str(err.value)


def test_seed_in_a_region_under_the_minimum_area() -> None:
    free = room_mask(40, 60, [(2, 38, 2, 40), (10, 14, 50, 54)])  # a 0.04 m^2 pocket
    with pytest.raises(ZoneError, match="only 0.040 m\\^2, under the minimum room area 0.1"):
        extract_room(make_grid(free), seed_xy=(2.6, 1.4), closing_radius_m=0.0)


def test_no_free_cell() -> None:
    grid = make_grid(np.zeros((5, 5), dtype=bool))
    with pytest.raises(ZoneError, match="the map has no free cell"):
        extract_room(grid)


def test_no_free_cell_after_closing() -> None:
    free = room_mask(20, 20, [(5, 8, 2, 18)])  # a 3-cell (0.15 m) corridor
    with pytest.raises(ZoneError, match=r"closing_radius_m = 0.1: no free cell is left after closing"):
        extract_room(make_grid(free), closing_radius_m=0.1)


def test_no_region_reaches_the_minimum_area() -> None:
    free = room_mask(20, 20, [(5, 10, 5, 10)])  # 0.0625 m^2
    with pytest.raises(ZoneError, match="no free region reaches the minimum room area 0.1 m\\^2"):
        extract_room(make_grid(free), closing_radius_m=0.0)


@pytest.mark.parametrize(
    "zone, match",
    [
        (shapely.box(50, 50, 60, 60), "lies outside the map"),
        (shapely.box(0.0, 0.0, 0.05, 3.0), "touches no free cell"),
        (shapely.box(0.5, 0.5, 0.7, 0.7), "at most 0.040 m\\^2 in one piece"),
        (shapely.Polygon([(0, 0), (2, 2), (2, 0), (0, 2)]), "one valid polygon"),
    ],
)
def test_zone_errors(zone: shapely.Polygon, match: str) -> None:
    with pytest.raises(ZoneError, match=match) as err:
        extract_room(simple_grid(), zone=zone, zone_file="z.geojson")
    assert str(err.value).startswith("z.geojson: zone: ")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"closing_radius_m": -0.1}, "closing_radius_m = -0.1"),
        ({"min_area_m2": -1.0}, "min_area_m2 = -1.0"),
        ({"simplify": "smooth"}, "simplify = 'smooth': must be one of rectilinear, dp, none"),
        ({"tolerance_m": 0.0}, "tolerance_m = 0.0: must be a positive number"),
        ({"seed_xy": (1.0, 1.0), "zone": shapely.box(0, 0, 1, 1)}, "a seed or a zone, not both"),
    ],
)
def test_parameter_errors(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(InputError, match=match):
        extract_room(simple_grid(), **kwargs)


def test_simplification_that_leaves_nothing() -> None:
    free = room_mask(20, 20, [(5, 11, 5, 11)])  # 0.3 m x 0.3 m
    with pytest.raises(GeometryError, match="left nothing"):
        extract_room(make_grid(free), min_area_m2=0.0, closing_radius_m=0.0, tolerance_m=1.0)


def test_error_names_the_map_file() -> None:
    grid = load_map(MAPS / "hri_lab.yaml")
    with pytest.raises(ZoneError) as err:
        extract_room(grid, seed_xy=(100.0, 1.0))
    assert str(err.value).startswith(str(MAPS / "hri_lab.yaml"))
