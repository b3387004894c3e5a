"""Room cells, stop lattices, stop cells and wall pieces."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planning.dose import grids

# Rotated, with a hole and reflex corners so that cells are cut in every way.
ROOM = shapely.affinity.rotate(
    shapely.Polygon(
        [(0, 0), (5, 0), (5, 2), (3, 2), (3, 4), (0, 4)],
        holes=[[(1, 1), (1.7, 1), (1.7, 1.6), (1, 1.6)]],
    ),
    31.0,
    origin=(0, 0),
)



@pytest.mark.parametrize("k", [2, 3])
def test_split_cells_tile_the_split_cells_exactly_and_nest(k: int) -> None:
    cells = grids.room_cells(ROOM, 0.2)
    rng = np.random.default_rng(5)
    idx = np.sort(rng.choice(cells.n_cells, 120, replace=False))
    idx = np.union1d(idx, np.arange(cells.n_full, cells.n_full + 30))  # pieces for sure
    sub, of = grids.split_cells(cells, idx, k)
    parents = shapely.union_all(cells.geometries(idx))
    geoms = sub.geometries(np.arange(sub.n_cells))
    assert shapely.is_valid(geoms).all()
    assert np.allclose(shapely.area(geoms), sub.area_m2)
    assert sub.area_m2.sum() == pytest.approx(parents.area, abs=1e-9)
    assert shapely.union_all(geoms).area == pytest.approx(parents.area, abs=1e-9)  # disjoint
    assert shapely.covers(parents.buffer(1e-9), geoms).all()
    assert np.allclose(sub.area_m2[: sub.n_full], (0.2 / k) ** 2)
    pieces = geoms[sub.n_full :]
    assert np.allclose(shapely.area(shapely.convex_hull(pieces)), shapely.area(pieces), rtol=1e-9, atol=1e-15)
    assert shapely.intersects_xy(geoms, sub.centre_xy[:, 0], sub.centre_xy[:, 1]).all()
    # sub-square (k i + a, k j + b) lies in square (i, j): splitting again nests
    assert np.array_equal(sub.cell_ij // k, cells.cell_ij[idx[of]])
    parent_geoms = cells.geometries(idx[of])
    assert shapely.covers(shapely.buffer(parent_geoms, 1e-9), geoms).all()
    again, _ = grids.split_cells(sub, np.arange(sub.n_cells), 2)
    assert again.area_m2.sum() == pytest.approx(parents.area, abs=1e-9)


@pytest.mark.parametrize("spacing_m", [0.5, 0.2, 0.07])
def test_room_cells_tile_the_room_exactly(spacing_m: float) -> None:
    cells = grids.room_cells(ROOM, spacing_m)
    geoms = cells.geometries(np.arange(cells.n_cells))
    assert shapely.is_valid(geoms).all()
    assert abs(cells.area_m2.sum() - ROOM.area) < 1e-9
    assert np.allclose(shapely.area(geoms), cells.area_m2)
    # Disjoint interiors: the union has the same area; all inside the room.
    assert abs(shapely.union_all(geoms).area - ROOM.area) < 1e-9
    assert shapely.covers(ROOM.buffer(1e-9), geoms).all()
    # Every piece is convex.
    pieces = geoms[cells.n_full :]
    assert np.allclose(shapely.area(shapely.convex_hull(pieces)), shapely.area(pieces), rtol=1e-9, atol=1e-15)
    # Full cells are whole lattice squares.
    assert np.allclose(cells.area_m2[: cells.n_full], spacing_m**2)
    # Centres lie in their cells.
    assert shapely.intersects_xy(geoms, cells.centre_xy[:, 0], cells.centre_xy[:, 1]).all()


def test_reflex_corner_and_hole_pieces_are_split_into_triangles() -> None:
    cells = grids.room_cells(ROOM, 0.5)
    tri = cells.piece_nv == 3
    assert tri.any()
    # A square holding the reflex corner (3, 2) (rotated) is split into several pieces.
    corner = shapely.affinity.rotate(shapely.Point(3, 2), 31.0, origin=(0, 0))
    geoms = cells.geometries(np.arange(cells.n_full, cells.n_cells))
    assert np.sum(shapely.intersects(geoms, corner.buffer(1e-9))) >= 2


def test_cells_nest_in_coarser_cells_with_a_common_anchor() -> None:
    fine = grids.room_cells(ROOM, 0.05, anchor_m=0.2, unit_m=0.05)
    coarse = grids.room_cells(ROOM, 0.2, anchor_m=0.2, unit_m=0.05)
    assert fine.lattice_origin_xy == pytest.approx(coarse.lattice_origin_xy)
    fg = fine.geometries(np.arange(fine.n_cells))
    sq = fine.cell_ij // 4
    x0, y0 = coarse.lattice_origin_xy
    boxes = shapely.box(x0 + sq[:, 0] * 0.2, y0 + sq[:, 1] * 0.2, x0 + (sq[:, 0] + 1) * 0.2, y0 + (sq[:, 1] + 1) * 0.2)
    assert shapely.covers(boxes, fg).all()  # exactly: the lattice lines are shared
    with pytest.raises(ValueError, match="whole multiple"):
        grids.room_cells(ROOM, 0.2, unit_m=0.03)


def test_stop_points_are_in_the_reachable_region_on_the_lattice() -> None:
    reach = ROOM.buffer(-0.4)
    pts = grids.stop_points(reach, 0.2)
    assert len(pts) > 50
    assert shapely.intersects_xy(reach, pts[:, 0], pts[:, 1]).all()
    assert np.allclose(np.round(pts / 0.2) * 0.2, pts)
    # Every lattice point of the region is there (none missed at the edges).
    dense = grids.stop_points(reach, 0.1)
    on_coarse = np.all(np.isclose(np.round(dense / 0.2) * 0.2, dense), axis=1)
    assert on_coarse.sum() == len(pts)
    assert len(grids.stop_points(shapely.Polygon(), 0.2)) == 0


def test_stop_cells_cover_the_reachable_region_and_refine() -> None:
    reach = ROOM.buffer(-0.4)
    sc = grids.stop_cells(reach, 0.3)
    hulls = sc.geometries()
    assert reach.difference(shapely.union_all(hulls)).area < 1e-12
    assert shapely.covers(ROOM.buffer(1e-9), hulls).all()  # hulls of clipped squares stay in the room
    sc2, children = sc.refine(np.arange(0, sc.n, 2), reach)
    assert np.allclose(sc2.half_m[children], 0.075)
    hulls2 = sc2.geometries()
    assert reach.difference(shapely.union_all(hulls2)).area < 1e-12


def test_wall_pieces_follow_the_boundary_with_inward_normals() -> None:
    w = grids.wall_pieces(ROOM, 0.1)
    assert abs(w.length_m.sum() - ROOM.length) < 1e-9
    assert w.length_m.max() <= 0.1 + 1e-12
    mid = 0.5 * (w.a_xy + w.b_xy)
    probe = mid + 1e-4 * w.normal_xy
    assert shapely.contains_xy(ROOM, probe[:, 0], probe[:, 1]).all()
    assert np.allclose(np.hypot(w.normal_xy[:, 0], w.normal_xy[:, 1]), 1.0)


def test_clipping_leaves_no_zero_area_slivers_as_cells() -> None:
    """The right-hand room of the small_house scan, clipped by a zone box, once gave pieces
    of 2e-17 m^2: constraints that cost dwell and cover nothing."""
    from pathlib import Path

    from planning.maps.extract import extract_room
    from planning.maps.loader import load_map

    grid = load_map(Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "small_house.yaml")
    room = extract_room(grid, zone=shapely.box(4.75, -5.8, 9.8, 3.5)).polygon
    cells = grids.room_cells(room, 0.025, 0.1, 0.025)
    assert cells.n_cells > cells.n_full
    assert cells.area_m2.min() > grids.MIN_PIECE_AREA_M2
    assert abs(cells.area_m2.sum() - room.area) < 1e-9


def test_ring_points_keep_every_corner_and_their_spacing_between_corners() -> None:
    # A 4 x 3 m box with a 1 x 1 m hole, one vertex given twice (it must not hide the
    # corner), and a step 5 cm deep on one side (two corners closer than the spacing).
    outer = [(0, 0), (4, 0), (4, 0), (4, 3), (2.05, 3), (2.05, 2.95), (2, 2.95), (2, 3), (0, 3)]
    region = shapely.Polygon(outer, holes=[[(1.5, 1), (2.5, 1), (2.5, 2), (1.5, 2)]])
    pts = grids.ring_points(region, 0.3)
    corners = [(0, 0), (4, 0), (4, 3), (0, 3), (2.05, 3), (2.05, 2.95), (2, 2.95), (2, 3),
               (1.5, 1), (2.5, 1), (2.5, 2), (1.5, 2)]
    for c in corners:
        assert np.min(np.hypot(*(pts - np.array(c)).T)) < 1e-9, c
    assert shapely.intersects_xy(region.boundary.buffer(1e-9), pts[:, 0], pts[:, 1]).all()
    # consecutive points along the 4 m bottom edge: equal steps of at least 0.3 m
    bottom = np.sort(pts[np.abs(pts[:, 1]) < 1e-9, 0])
    steps = np.diff(bottom)
    assert bottom[0] == pytest.approx(0) and bottom[-1] == pytest.approx(4)
    assert steps.min() >= 0.3 - 1e-9 and np.ptp(steps) < 1e-9
    # around the hole (4 m, 4 corners 1 m apart): 3 steps of 1/3 m per side
    hole = pts[shapely.intersects_xy(shapely.box(1.5, 1, 2.5, 2).boundary.buffer(1e-9), pts[:, 0], pts[:, 1])]
    assert len(hole) == 12
    # a circle (no corner): equal steps from its first vertex, at least the spacing
    circle = grids.ring_points(shapely.Point(0, 0).buffer(1.0, quad_segs=32), 0.3)
    gaps = np.hypot(*(np.roll(circle, -1, axis=0) - circle).T)
    assert len(circle) == int(np.floor(shapely.Point(0, 0).buffer(1.0, quad_segs=32).length / 0.3))
    assert gaps.min() >= 0.29
