"""The synthetic map generator (sim_fixtures/synthetic.py), its fixtures, and extraction on them."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from planning.maps.occupancy import OccupancyGrid
from sim_fixtures import synthetic as syn
from sim_fixtures.synthetic import FREE, OCCUPIED, UNKNOWN, SyntheticMap

SYNTHETIC_DIR = Path(__file__).resolve().parents[1] / "sim_fixtures" / "maps" / "synthetic"

ROOM_KINDS = [syn.rectangle_room, syn.l_shape_room, syn.furniture_room, syn.two_rooms, syn.noisy_room]
CLEAN_KINDS = [syn.rectangle_room, syn.l_shape_room, syn.furniture_room, syn.two_rooms]


def small_floor(seed: int, *, noisy: bool = True, resolution_m: float = 0.05) -> SyntheticMap:
    return syn.floor_map(640, 480, resolution_m, seed, noisy=noisy)


Kind = Callable[..., SyntheticMap]
ALL_KINDS: list[Kind] = [*ROOM_KINDS, small_floor]
KIND_IDS = [k.__name__ for k in ALL_KINDS]


def iou(a: BaseGeometry, b: BaseGeometry) -> float:
    return float(a.intersection(b).area / a.union(b).area)


def rasterize_centres(m: SyntheticMap, geom: BaseGeometry) -> NDArray[np.bool_]:
    """Cells whose centre lies inside ``geom`` (map metres), image order."""
    x, y = m.cell_centres_xy()
    return shapely.contains_xy(geom, x, y)


def seed_cells(m: SyntheticMap) -> list[tuple[int, int]]:
    """(row, col) of each seed, by inverting the map transform independently."""
    x0, y0, yaw = m.origin
    cells = []
    for x, y in m.seeds_xy:
        dx, dy = x - x0, y - y0
        gx = math.cos(yaw) * dx + math.sin(yaw) * dy
        gy = -math.sin(yaw) * dx + math.cos(yaw) * dy
        cells.append((int(math.floor(m.height_px - gy / m.resolution_m)), int(math.floor(gx / m.resolution_m))))
    return cells


# ------------------------------------------------------------------ determinism
@pytest.mark.parametrize("kind", ALL_KINDS, ids=KIND_IDS)
def test_same_seed_same_map(kind: Kind) -> None:
    a, b = kind(11), kind(11)
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.free_mask, b.free_mask)
    assert shapely.equals_exact(a.free_polygon, b.free_polygon, tolerance=0.0)
    assert a.seeds_xy == b.seeds_xy
    assert len(a.room_polygons) == len(b.room_polygons)


@pytest.mark.parametrize("kind", ALL_KINDS, ids=KIND_IDS)
def test_other_seed_other_map(kind: Kind) -> None:
    a, b = kind(11), kind(12)
    assert a.image.shape != b.image.shape or not np.array_equal(a.image, b.image)
    assert not shapely.equals_exact(a.free_polygon, b.free_polygon, tolerance=1e-9)


# --------------------------------------------------------- truth: mask vs polygon
@pytest.mark.parametrize("resolution_m", [0.05, 0.025, 0.1])
@pytest.mark.parametrize("kind", ALL_KINDS, ids=KIND_IDS)
def test_mask_and_polygon_agree(kind: Kind, resolution_m: float) -> None:
    if kind is small_floor:
        m = syn.floor_map(int(32 / resolution_m), int(24 / resolution_m), resolution_m, 3)
    else:
        m = kind(3, resolution_m=resolution_m)
    assert m.free_polygon.is_valid and isinstance(m.free_polygon, shapely.Polygon)
    mask_area = m.free_mask.sum() * m.cell_area_m2
    assert abs(m.free_polygon.area - mask_area) < m.cell_area_m2  # within a pixel's worth
    assert np.array_equal(rasterize_centres(m, m.free_polygon), m.free_mask)


@pytest.mark.parametrize("kind", [syn.l_shape_room, syn.furniture_room, syn.noisy_room], ids=lambda k: k.__name__)
def test_mask_and_polygon_agree_with_yaw(kind: Kind) -> None:
    m = kind(5, origin=(3.25, -7.5, 2.1))
    assert abs(m.free_polygon.area - m.free_mask.sum() * m.cell_area_m2) < m.cell_area_m2
    assert np.array_equal(rasterize_centres(m, m.free_polygon), m.free_mask)
    # the yaw only moves the map: same cells and area as at origin 0
    flat = kind(5)
    assert np.array_equal(flat.free_mask, m.free_mask)
    assert m.free_polygon.area == pytest.approx(flat.free_polygon.area, rel=1e-12)
    rotated = affinity.rotate(flat.free_polygon, 2.1, origin=(0.0, 0.0), use_radians=True)
    moved = affinity.translate(rotated, 3.25, -7.5)
    assert moved.symmetric_difference(m.free_polygon).area < 1e-9


@pytest.mark.parametrize("kind", ALL_KINDS, ids=KIND_IDS)
def test_rooms_partition_the_free_region(kind: Kind) -> None:
    m = kind(8)
    union = shapely.union_all(m.room_polygons)
    assert union.difference(m.free_polygon).area < 1e-9
    assert sum(p.area for p in m.room_polygons) == pytest.approx(union.area, rel=1e-12)  # disjoint
    if kind is not small_floor:
        # only door passages (at most 1.2 m x a wall) are outside the rooms
        assert m.free_polygon.area - union.area < 1.2 * 0.15 * len(m.room_polygons)


def test_island_counts_are_holes() -> None:
    for seed in range(6):
        m = syn.furniture_room(seed)
        holes = len(m.free_polygon.interiors)
        assert 2 <= holes <= 6
        # every hole of the polygon is an obstacle of the image, at least 0.15 m^2
        assert all(shapely.Polygon(h).area >= 0.15 for h in m.free_polygon.interiors)
        n, _ = cv2.connectedComponents((m.image == OCCUPIED).astype(np.uint8), connectivity=8)
        assert n - 2 == holes  # background + the wall ring + one per island


# ----------------------------------------------------------------------- seeds
@pytest.mark.parametrize("kind", ALL_KINDS, ids=KIND_IDS)
def test_seeds_lie_in_the_true_free_region(kind: Kind) -> None:
    for seed in (0, 21):
        m = kind(seed)
        assert len(m.seeds_xy) == len(m.room_polygons) >= 1
        xs, ys = np.array(m.seeds_xy).T
        assert shapely.contains_xy(m.free_polygon, xs, ys).all()
        for (x, y), room in zip(m.seeds_xy, m.room_polygons, strict=True):
            assert room.contains(shapely.Point(x, y))
            assert room.exterior.distance(shapely.Point(x, y)) > 0.5
        for r, c in seed_cells(m):
            assert m.free_mask[r, c]
            assert m.image[r, c] == FREE


def test_two_rooms_have_one_seed_each() -> None:
    m = syn.two_rooms(4)
    a, b = m.room_polygons
    assert a.disjoint(b)
    assert a.contains(shapely.Point(m.seeds_xy[0])) and b.contains(shapely.Point(m.seeds_xy[1]))


def test_floor_has_many_rooms_in_one_region() -> None:
    m = syn.floor_map(1000, 720, 0.05, 6)
    assert len(m.room_polygons) >= 20
    assert isinstance(m.free_polygon, shapely.Polygon)  # all joined through doors and corridors
    n, labels = cv2.connectedComponents(m.free_mask.astype(np.uint8), connectivity=4)
    assert n == 2
    assert m.origin == (-25.0, -18.0, 0.0)  # centred, as GMapping writes it


# ---------------------------------------------------------------- clean images
@pytest.mark.parametrize("kind", [*CLEAN_KINDS, lambda s: small_floor(s, noisy=False)], ids=[*map(str, range(5))])
def test_clean_image_free_pixels_are_the_truth(kind: Kind) -> None:
    m = kind(2)
    assert set(np.unique(m.image)) <= {OCCUPIED, UNKNOWN, FREE}
    assert np.array_equal(m.image == FREE, m.free_mask)
    # free space never touches unknown: walls all round
    grown = cv2.dilate(m.free_mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert not (grown & (m.image == UNKNOWN)).any()


# ----------------------------------------------------------------------- noise
def reference_cleanup(m: SyntheticMap, kernel: NDArray[np.uint8]) -> NDArray[np.bool_]:
    """Independent reference of the extraction the noise is bounded by: close the
    non-free cells, keep the 4-connected free part holding the first seed, fill holes
    under 0.1 m^2."""
    k = kernel.shape[0] // 2
    nonfree = np.pad((m.image != FREE).astype(np.uint8), k, constant_values=1)
    closed = cv2.morphologyEx(nonfree, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1)
    free = closed[k:-k, k:-k] == 0
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    r, c = seed_cells(m)[0]
    assert labels[r, c] > 0
    region = labels == labels[r, c]
    n, holes, stats, _ = cv2.connectedComponentsWithStats((~region).astype(np.uint8), connectivity=8)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] * m.cell_area_m2 < syn.MIN_SPECK_AREA_M2)
    filled: NDArray[np.bool_] = region | np.isin(holes, small[small > 0])
    return filled


def kernels(r_px: int) -> list[NDArray[np.uint8]]:
    y, x = np.mgrid[-r_px : r_px + 1, -r_px : r_px + 1]
    disc = (x * x + y * y <= r_px * r_px).astype(np.uint8)
    ellipse = np.asarray(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_px + 1, 2 * r_px + 1)), dtype=np.uint8)
    return [ellipse, disc]


def assert_noise_within_bounds(m: SyntheticMap) -> None:
    r_px = max(1, round(syn.CLOSING_RADIUS_M / m.resolution_m))
    truth = m.free_mask
    # cells within r_px + 1 of the true boundary (inside or outside)
    inner = cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_C, 3)
    outer = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_C, 3)
    band = np.where(truth, inner, outer) <= r_px + 1
    for kernel in kernels(r_px):
        cleaned = reference_cleanup(m, kernel)
        wrong = cleaned ^ truth
        assert not (wrong & ~band).any(), "noise left beyond the closing radius"
        assert wrong.sum() * m.cell_area_m2 < 0.01 * m.free_polygon.area
        # the islands stay holes (nothing joined, nothing dropped)
        n_holes = cv2.connectedComponents((~cleaned).astype(np.uint8), connectivity=8)[0] - 2
        assert n_holes == len(m.free_polygon.interiors)


def test_noisy_room_has_every_kind_of_noise() -> None:
    m = syn.noisy_room(5)
    img, truth = m.image, m.free_mask
    assert ((img == OCCUPIED) & truth).sum() >= 3  # speckle in free space
    wall_band = ~truth & (cv2.dilate(truth.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0)
    assert ((img == FREE) & wall_band).sum() >= 5  # free pixels in walls and gaps
    far = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_C, 3) > 4
    assert ((img == FREE) & far).sum() >= 20  # laser streaks out in the unknown
    # walls 1 to 3 px thick, all three thicknesses present, nothing thicker
    depth = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_C, 3)[(img == OCCUPIED) & ~truth]
    assert set(np.unique(depth).tolist()) == {1.0, 2.0, 3.0}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(min_value=0, max_value=2**32 - 1))
def test_noise_is_removed_by_the_reference_cleanup(seed: int) -> None:
    assert_noise_within_bounds(syn.noisy_room(seed))


@pytest.mark.parametrize("resolution_m", [0.025, 0.1])
def test_noise_bounds_hold_at_other_resolutions(resolution_m: float) -> None:
    for seed in range(3):
        assert_noise_within_bounds(syn.noisy_room(seed, resolution_m=resolution_m))


def test_noise_bounds_hold_on_a_noisy_floor() -> None:
    assert_noise_within_bounds(syn.floor_map(1000, 720, 0.05, 6))


def test_lattice_picks_are_spaced() -> None:
    rng = np.random.default_rng(0)
    candidates = rng.random((300, 400)) < 0.5
    rows, cols = syn._lattice_pick(candidates, 6, 1.0, rng)
    assert rows.size > 300 and candidates[rows, cols].all()
    gap = np.maximum(abs(rows[:, None] - rows[None, :]), abs(cols[:, None] - cols[None, :]))
    np.fill_diagonal(gap, 10**6)
    assert gap.min() > 6


def test_streaks_never_overwrite_walls() -> None:
    for seed in range(8):
        m = syn.noisy_room(seed)
        clean_walls = ~m.free_mask & (cv2.distanceTransform((~m.free_mask).astype(np.uint8), cv2.DIST_C, 3) <= 1)
        # every cell next to the true free region is a wall, a gap or speckle; never unknown
        assert not (clean_walls & (m.image == UNKNOWN)).any()


# ---------------------------------------------------------------- files
def test_write_gives_a_readable_pgm_and_yaml(tmp_path: Path) -> None:
    m = syn.l_shape_room(3, origin=(1.5, -2.25, 0.4))
    yaml_path = m.write(tmp_path / "out", "room")
    assert yaml_path == tmp_path / "out" / "room.yaml"
    raw = (tmp_path / "out" / "room.pgm").read_bytes()
    assert raw.startswith(f"P5\n{m.width_px} {m.height_px}\n255\n".encode())
    image = cv2.imread(str(tmp_path / "out" / "room.pgm"), cv2.IMREAD_UNCHANGED)
    assert image is not None and image.dtype == np.uint8 and np.array_equal(image, m.image)
    meta = yaml.safe_load(yaml_path.read_text())
    assert meta == {
        "image": "room.pgm",
        "resolution": 0.05,
        "origin": [1.5, -2.25, 0.4],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }


def test_negate_inverts_the_written_image(tmp_path: Path) -> None:
    m = dataclasses.replace(syn.two_rooms(2), negate=True)
    m.write(tmp_path, "neg")
    image = cv2.imread(str(tmp_path / "neg.pgm"), cv2.IMREAD_UNCHANGED)
    assert image is not None and np.array_equal(image, 255 - m.image)
    assert set(np.unique(image)) == {255 - OCCUPIED, 255 - UNKNOWN, 255 - FREE}
    assert yaml.safe_load((tmp_path / "neg.yaml").read_text())["negate"] == 1
    # map_server's reading: occupancy = value / 255 when negated
    occ = image.astype(float) / 255.0
    assert np.array_equal(occ < syn.FREE_THRESH, m.free_mask)
    assert np.array_equal(occ > syn.OCCUPIED_THRESH, m.image == OCCUPIED)


@pytest.mark.parametrize("spec", syn.FIXTURES, ids=[s.name for s in syn.FIXTURES])
def test_bundled_fixture_is_what_the_generator_makes(spec: syn.FixtureSpec) -> None:
    m = spec.build()
    image = cv2.imread(str(SYNTHETIC_DIR / f"{spec.name}.pgm"), cv2.IMREAD_UNCHANGED)
    assert image is not None and np.array_equal(image, m.stored_image())
    assert (SYNTHETIC_DIR / f"{spec.name}.yaml").read_text() == m.yaml_text(f"{spec.name}.pgm")


def test_bundled_fixture_variants() -> None:
    yaw = yaml.safe_load((SYNTHETIC_DIR / "l_shape_yaw.yaml").read_text())
    assert yaw["origin"][2] == pytest.approx(math.pi / 6)
    neg = yaml.safe_load((SYNTHETIC_DIR / "two_rooms_negate.yaml").read_text())
    assert neg["negate"] == 1
    readme = (SYNTHETIC_DIR / "README.md").read_text()
    for spec in syn.FIXTURES:
        assert f"`{spec.name}`" in readme


def test_script_writes_all_fixtures(tmp_path: Path) -> None:
    specs = syn.FIXTURES[:2]
    paths = syn.write_fixtures(tmp_path, specs)
    assert [p.name for p in paths] == [f"{s.name}.yaml" for s in specs]
    readme = (tmp_path / "README.md").read_text()
    assert "`rectangle`" in readme and "`l_shape`" in readme and "`furniture`" not in readme
    assert "python -m sim_fixtures.synthetic -o sim_fixtures/maps/synthetic" in readme


def test_main_writes_the_readme_and_maps(tmp_path: Path) -> None:
    assert syn.main(["-o", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.yaml")) == sorted(f"{s.name}.yaml" for s in syn.FIXTURES)
    assert (tmp_path / "README.md").read_text() == (SYNTHETIC_DIR / "README.md").read_text()


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("resolution_m", [0.0, -0.05, 0.5, float("nan"), float("inf")])
def test_bad_resolution_is_refused(resolution_m: float) -> None:
    with pytest.raises(ValueError, match="resolution_m"):
        syn.rectangle_room(0, resolution_m=resolution_m)


@pytest.mark.parametrize("origin", [(0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, float("nan"), 0.0)])
def test_bad_origin_is_refused(origin: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="origin"):
        syn.noisy_room(0, origin=origin)


def test_too_small_floor_is_refused() -> None:
    with pytest.raises(ValueError, match="floor_map needs at least"):
        syn.floor_map(300, 2000, 0.05, 0)


def test_fractional_floor_size_is_refused() -> None:
    with pytest.raises(ValueError, match="integers"):
        syn.floor_map(640.5, 480, 0.05, 0)  # type: ignore[arg-type]  # the error under test


def test_empty_rectangle_is_refused() -> None:
    with pytest.raises(ValueError, match="empty rectangle"):
        syn.Rect(5, 5, 0, 3)


def test_disconnected_plan_is_refused() -> None:
    with pytest.raises(ValueError, match="one valid polygon"):
        syn._polygon_px([syn.Rect(0, 10, 0, 10), syn.Rect(20, 30, 0, 10)], [])


# ------------------------------------------- extraction (planning.maps.extract)
def grid_of(m: SyntheticMap) -> OccupancyGrid:
    x0, y0, yaw = m.origin
    return OccupancyGrid(
        free=m.image == FREE,
        occupied=m.image == OCCUPIED,
        unknown=m.image == UNKNOWN,
        resolution_m=m.resolution_m,
        origin_x_m=x0,
        origin_y_m=y0,
        origin_yaw_rad=yaw,
    )


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(min_value=0, max_value=2**32 - 1))
def test_unseen_noisy_rooms_extract_with_iou_097(seed: int) -> None:
    """Acceptance: unseen noisy synthetic rooms (any seed of the generator): IoU >= 0.97 of
    the extracted room against the true free region."""
    from planning.maps.extract import extract_room

    m = syn.noisy_room(seed)
    room = extract_room(grid_of(m), seed_xy=m.seeds_xy[0])
    assert room.polygon.is_valid
    assert iou(room.polygon, m.free_polygon) >= 0.97
    assert len(room.polygon.interiors) == len(m.free_polygon.interiors)  # islands kept as holes


@pytest.mark.parametrize("kind", ROOM_KINDS, ids=[k.__name__ for k in ROOM_KINDS])
def test_every_kind_extracts_from_every_seed(kind: Kind) -> None:
    from planning.maps.extract import extract_room

    for seed in range(3):
        m = kind(seed)
        grid = grid_of(m)
        for seed_xy in m.seeds_xy:
            room = extract_room(grid, seed_xy=seed_xy)
            assert iou(room.polygon, m.free_polygon) >= 0.97, (kind.__name__, seed, seed_xy)


def test_default_selection_on_a_noisy_room_is_the_room() -> None:
    from planning.maps.extract import extract_room

    m = syn.noisy_room(9)
    room = extract_room(grid_of(m))
    assert iou(room.polygon, m.free_polygon) >= 0.97


def test_zone_picks_one_of_two_rooms() -> None:
    from planning.maps.extract import extract_room

    m = syn.two_rooms(4)
    for room_polygon in m.room_polygons:
        room = extract_room(grid_of(m), zone=room_polygon)
        assert iou(room.polygon, room_polygon) >= 0.97


# ----------------------------------------------- loading (planning.maps.loader)
@pytest.mark.parametrize("spec", syn.FIXTURES, ids=[s.name for s in syn.FIXTURES])
def test_load_map_reads_the_bundled_fixture(spec: syn.FixtureSpec) -> None:
    from planning.maps.loader import load_map

    m = spec.build()
    grid = load_map(SYNTHETIC_DIR / f"{spec.name}.yaml")
    assert grid.shape == m.image.shape
    assert np.array_equal(grid.free, m.image == FREE)
    assert np.array_equal(grid.occupied, m.image == OCCUPIED)
    assert np.array_equal(grid.unknown, m.image == UNKNOWN)
    assert (grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad) == pytest.approx(m.origin)
    # the loader's transform and the generator's agree: every true free cell centre is in the polygon
    rows, cols = np.nonzero(m.free_mask)
    x, y = grid.cell_to_world(rows, cols)
    assert shapely.contains_xy(m.free_polygon, x, y).all()
    assert np.allclose(
        grid.pixel_to_world_affine(), syn.pixel_to_world_affine(m.height_px, m.resolution_m, m.origin)
    )
    r, c = grid.world_to_cell(*np.array(m.seeds_xy).T)
    assert grid.free[r, c].all()


@pytest.mark.parametrize("name", ["noisy_room", "l_shape_yaw", "two_rooms_negate", "floor"])
def test_load_and_extract_bundled_fixture(name: str) -> None:
    from planning.maps.extract import extract_room
    from planning.maps.loader import load_map

    spec = next(s for s in syn.FIXTURES if s.name == name)
    m = spec.build()
    grid = load_map(SYNTHETIC_DIR / f"{name}.yaml")
    room = extract_room(grid, seed_xy=m.seeds_xy[0])
    assert iou(room.polygon, m.free_polygon) >= 0.97
