"""Room segmentation (planning.maps.rooms): doors found, rooms labelled and matched to the
generator's own rooms, furniture kept inside its room, slivers merged, and the rooms file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

import sim_fixtures.synthetic as syn
from planning.errors import RoomError, ZoneError
from planning.maps.extract import close_free
from planning.maps.loader import load_map
from planning.maps.occupancy import OccupancyGrid
from planning.maps.rooms import (
    load_rooms_geojson,
    room_for_seed,
    rooms_feature_collection,
    segment_rooms,
)

from .conftest import MAPS

SMALL_HOUSE = MAPS / "small_house.yaml"
#: one point in each of small_house's rooms: west, middle, east
HOUSE_WEST, HOUSE_MIDDLE, HOUSE_EAST = (-6.0, -2.5), (1.0, 2.5), (7.0, 0.0)


def grid_of(m: syn.SyntheticMap, tmp_path: Path, name: str = "map") -> OccupancyGrid:
    return load_map(m.write(tmp_path, name))


def room_iou(truth: NDArray[np.int32], labels: NDArray[np.int32], free: NDArray[np.bool_]) -> NDArray[np.float64]:
    """IoU (on the true free cells) of every generator room (rows) with every segmented room (columns)."""
    k, n = int(truth.max()), int(labels.max())
    inter = np.zeros((k + 1, n + 1), dtype=np.int64)
    np.add.at(inter, (truth[free], labels[free]), 1)
    a = np.bincount(truth[free], minlength=k + 1)
    b = np.bincount(labels[free], minlength=n + 1)
    union = a[:, None] + b[None, :] - inter
    return (inter / np.maximum(union, 1))[1:, 1:]


def label_at(grid: OccupancyGrid, labels: NDArray[np.int32], xy: tuple[float, float]) -> int:
    row, col = grid.world_to_cell(xy[0], xy[1])
    return int(labels[int(row), int(col)])


# -- two rooms and a door ---------------------------------------------------------------


@pytest.mark.parametrize("method", ["morphological", "distance", "voronoi"])
@pytest.mark.parametrize("seed", [4, 11])
def test_two_rooms_are_cut_at_their_door(method: str, seed: int, tmp_path: Path) -> None:
    m = syn.two_rooms(seed)
    grid = grid_of(m, tmp_path)
    seg = segment_rooms(grid, method=method)
    assert [r.label for r in seg.rooms] == ["room_01", "room_02"]
    assert m.room_labels is not None
    iou = room_iou(m.room_labels, seg.labels, m.free_mask)
    assert iou.max(axis=1).min() >= 0.95
    # each room's seed in its own room
    found = {label_at(grid, seg.labels, xy) for xy in m.seeds_xy}
    assert found == {1, 2}
    # one door, as wide as the generator's (0.8-1.2 m), between the two rooms' seeds in x
    assert len(seg.doors) == 1
    door = seg.doors[0]
    assert door.rooms == ("room_01", "room_02")
    assert 0.75 <= door.width_m <= 1.3
    xs = sorted(xy[0] for xy in m.seeds_xy)
    assert xs[0] < door.xy[0] < xs[1]
    # the rooms' floor adds up to the free cells after the closing (nothing lost)
    free_closed = close_free(grid, 0.1)
    assert sum(r.floor_area_m2 for r in seg.rooms) == pytest.approx(float(free_closed.sum()) * m.cell_area_m2)
    assert np.array_equal(seg.labels > 0, free_closed)


def test_segmentation_is_deterministic(tmp_path: Path) -> None:
    grid = grid_of(syn.floor_map(640, 480, 0.05, 3), tmp_path)
    a = segment_rooms(grid)
    b = segment_rooms(grid)
    assert np.array_equal(a.labels, b.labels)
    assert rooms_feature_collection(a) == rooms_feature_collection(b)
    # labels follow the image from the top left: the first cell of room_01 comes first
    first = [int(np.flatnonzero(a.labels.ravel() == i + 1)[0]) for i in range(len(a.rooms))]
    assert first == sorted(first)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), method=st.sampled_from(["morphological", "distance", "voronoi"]),
       noisy=st.booleans())
def test_every_free_cell_is_in_one_connected_room_of_at_least_the_minimum(seed: int, method: str, noisy: bool) -> None:
    m = syn.floor_map(400, 400, 0.05, seed, noisy=noisy)
    grid = OccupancyGrid(free=m.image == syn.FREE, occupied=m.image == syn.OCCUPIED, unknown=m.image == syn.UNKNOWN,
                         resolution_m=m.resolution_m)
    seg = segment_rooms(grid, method=method, min_room_area_m2=1.0)
    free = close_free(grid, 0.1)
    dropped = sum(x.area_m2 for x in seg.merged if not x.into)
    # every free cell (after the closing) in a room, but dropped isolated slivers
    assert float((free & (seg.labels == 0)).sum()) * grid.cell_area_m2 == pytest.approx(dropped, abs=1e-9)
    assert not (seg.labels[~(free | seg.free_filled)] > 0).any()
    assert sorted(np.unique(seg.labels[seg.labels > 0]).tolist()) == list(range(1, len(seg.rooms) + 1))
    for i, room in enumerate(seg.rooms, start=1):
        assert room.floor_area_m2 >= 1.0
        n, _ = cv2.connectedComponents((seg.labels == i).view(np.uint8), connectivity=4)
        assert n == 2, room.label
        assert room.polygon.is_valid
        assert room.polygon.area == pytest.approx(float((seg.labels == i).sum()) * grid.cell_area_m2)


# -- the synthetic office floor ---------------------------------------------------------


@pytest.fixture(scope="module")
def office(tmp_path_factory: pytest.TempPathFactory) -> tuple[syn.SyntheticMap, OccupancyGrid]:
    m = syn.office_floor(0)
    return m, grid_of(m, tmp_path_factory.mktemp("office"), "office")


def test_the_office_floor_is_the_benchmark_floor(office: tuple[syn.SyntheticMap, OccupancyGrid]) -> None:
    m, _ = office
    assert 20 <= len(m.room_polygons) <= 30
    assert 1_100 <= m.free_polygon.area <= 1_300  # of a 37 x 37 m floor
    assert m.island_labels is not None and int(m.island_labels.max()) >= 10


@pytest.mark.parametrize("method", ["morphological", "voronoi", "distance"])
def test_office_floor_rooms_match_the_generator(method: str, office: tuple[syn.SyntheticMap, OccupancyGrid]) -> None:
    m, grid = office
    seg = segment_rooms(grid, method=method)
    assert m.room_labels is not None
    iou = room_iou(m.room_labels, seg.labels, m.free_mask)
    best = iou.max(axis=1)
    assert (best >= 0.9).mean() >= 0.9  # the acceptance
    assert best.mean() >= 0.97
    # one-to-one: no two generator rooms matched to one segmented room
    match = iou.argmax(axis=1)
    assert len(set(match.tolist())) == len(match)
    # the corridors are rooms too, but few: no generator room was cut in pieces
    assert len(m.room_polygons) <= len(seg.rooms) <= len(m.room_polygons) + 3


@pytest.mark.parametrize("method", ["morphological", "voronoi"])
def test_furniture_stays_inside_its_room(method: str, office: tuple[syn.SyntheticMap, OccupancyGrid]) -> None:
    m, grid = office
    seg = segment_rooms(grid, method=method)
    assert m.room_labels is not None and m.island_labels is not None
    iou = room_iou(m.room_labels, seg.labels, m.free_mask)
    match = iou.argmax(axis=1) + 1  # generator room i + 1 -> segmented room
    furnished = np.unique(m.island_labels[m.island_labels > 0])
    assert furnished.size >= 10
    for i in furnished.tolist():
        island = m.island_labels == i
        # the free cells around the island, and the island itself (filled): one room, its own
        ring = np.zeros_like(island)
        ring[1:, :] |= island[:-1, :]
        ring[:-1, :] |= island[1:, :]
        ring[:, 1:] |= island[:, :-1]
        ring[:, :-1] |= island[:, 1:]
        ring &= m.free_mask
        around = np.unique(seg.labels[ring | island])
        assert around.tolist() == [match[i - 1]], f"island of generator room {i}"
    # the furniture is a hole of no room polygon: each room polygon covers it
    assert seg.islands_filled >= furnished.size


# -- small_house: a real scan -----------------------------------------------------------


def test_small_house_west_room_is_cut_at_its_wide_doorway() -> None:
    grid = load_map(SMALL_HOUSE)
    seg = segment_rooms(grid, method="distance")
    west, middle, east = (label_at(grid, seg.labels, xy) for xy in (HOUSE_WEST, HOUSE_MIDDLE, HOUSE_EAST))
    assert west > 0 and middle > 0 and west != middle
    # the middle and east rooms are joined by an opening about as wide as the east room:
    # one room here (split it by hand, next test)
    assert middle == east
    door = [d for d in seg.doors if set(d.rooms) == {seg.rooms[west - 1].label, seg.rooms[middle - 1].label}]
    assert len(door) == 1 and 2.0 <= door[0].width_m <= 4.0
    # the furniture (shelves, a table, a long low wall) splits nothing: no small rooms
    assert all(r.floor_area_m2 > 40 for r in seg.rooms)
    # with the default door width (1.2 m) nothing is cut: the doorways are 2-3 m wide
    assert len(segment_rooms(grid, method="morphological").rooms) == 1
    # the Voronoi method finds the same rooms when told the doors are 3.5 m wide (and nooks
    # under 4 m^2 are no rooms)
    vor = segment_rooms(grid, method="voronoi", door_width_m=3.5, min_room_area_m2=4.0)
    w, mid, e = (label_at(grid, vor.labels, xy) for xy in (HOUSE_WEST, HOUSE_MIDDLE, HOUSE_EAST))
    assert len(vor.rooms) == 2 and w != mid and mid == e


def test_small_house_split_by_hand_gives_three_rooms(tmp_path: Path) -> None:
    grid = load_map(SMALL_HOUSE)
    seg = segment_rooms(grid, method="distance")
    doc = rooms_feature_collection(seg)
    middle = label_at(grid, seg.labels, HOUSE_MIDDLE)
    joined = seg.rooms[middle - 1].polygon
    x_cut = 4.6  # the east room's west wall
    x0, y0, x1, y1 = joined.bounds
    halves = [joined.intersection(shapely.box(x0 - 1, y0 - 1, x_cut, y1 + 1)),
              joined.intersection(shapely.box(x_cut, y0 - 1, x1 + 1, y1 + 1))]
    features = [f for f in doc["features"] if f["properties"]["label"] != seg.rooms[middle - 1].label]
    for label, half in zip(("living", "kitchen"), halves, strict=True):
        features.append({"type": "Feature", "properties": {"label": label},
                         "geometry": shapely.geometry.mapping(half)})
    path = tmp_path / "rooms.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    zones = load_rooms_geojson(path)
    assert len(zones) == 3
    rooms = [room_for_seed(grid, xy, zones, rooms_source=str(path)) for xy in (HOUSE_WEST, HOUSE_MIDDLE, HOUSE_EAST)]
    assert "room living of" in rooms[1].selection and "room kitchen of" in rooms[2].selection
    areas = [r.exact.area for r in rooms]
    assert areas[1] + areas[2] == pytest.approx(seg.rooms[middle - 1].floor_area_m2, rel=0.02)
    assert all(a > 20 for a in areas)


# -- slivers ----------------------------------------------------------------------------


def nook_grid() -> tuple[OccupancyGrid, tuple[float, float]]:
    """A 6 x 5 m room with a 0.6 x 0.6 m nook behind a 0.5 m gap in its east wall."""
    res = 0.05
    free = np.zeros((120, 160), dtype=bool)
    free[10:110, 10:130] = True  # the room
    free[60:70, 131:143] = True  # the nook (12 x 10 cells) ...
    free[62:68, 130:131] = True  # ... through a gap of 6 cells in the wall column 130
    occupied = ~free
    grid = OccupancyGrid(free=free, occupied=occupied, unknown=np.zeros_like(free), resolution_m=res)
    x, y = grid.cell_to_world(65, 137)
    return grid, (float(x), float(y))


def test_a_sliver_never_forms_its_own_room_and_is_reported() -> None:
    grid, nook_xy = nook_grid()
    seg = segment_rooms(grid, min_room_area_m2=1.0)
    assert [r.label for r in seg.rooms] == ["room_01"]
    assert label_at(grid, seg.labels, nook_xy) == 1
    assert len(seg.merged) == 1
    merge = seg.merged[0]
    assert merge.into == "room_01" and 0.2 < merge.area_m2 < 1.0
    assert abs(merge.xy[0] - nook_xy[0]) < 0.7 and abs(merge.xy[1] - nook_xy[1]) < 0.7
    # a free pocket walled off from every room is dropped, and reported
    pocket = grid.free.copy()
    pocket[112:118, 20:30] = True  # 0.15 m^2 behind the south wall (rows 110-111 stay occupied)
    walled = OccupancyGrid(free=pocket, occupied=~pocket, unknown=np.zeros_like(pocket), resolution_m=0.05)
    seg_walled = segment_rooms(walled, min_room_area_m2=1.0)
    lost = [x for x in seg_walled.merged if not x.into]
    assert len(seg_walled.rooms) == 1 and len(lost) == 1
    pocket_m2 = float(close_free(walled, 0.1)[112:118, 20:30].sum()) * 0.05**2  # corners rounded
    assert lost[0].reason == "no room next to it" and lost[0].area_m2 == pytest.approx(pocket_m2)
    assert 0.1 < pocket_m2 <= 0.15
    with pytest.raises(ZoneError, match="min_room_area_m2 = 100.0: no free area of at least 100 m"):
        segment_rooms(grid, min_room_area_m2=100.0)
    # a nook large enough to matter is a room of its own
    seg_small = segment_rooms(grid, min_room_area_m2=0.1)
    assert len(seg_small.rooms) == 2 and not seg_small.merged


# -- the rooms file ---------------------------------------------------------------------


def write(path: Path, doc: object) -> Path:
    path.write_text(json.dumps(doc))
    return path


def square(x0: float, y0: float, side: float) -> dict[str, object]:
    return shapely.geometry.mapping(shapely.box(x0, y0, x0 + side, y0 + side))


def feature(label: object, geometry: object) -> dict[str, object]:
    return {"type": "Feature", "properties": {"label": label}, "geometry": geometry}


def test_rooms_of_one_label_are_merged(tmp_path: Path) -> None:
    doc = {"type": "FeatureCollection", "features": [
        feature("a", square(0, 0, 1)), feature("b", square(5, 0, 1)), feature("a", square(1, 0, 1))]}
    zones = load_rooms_geojson(write(tmp_path / "r.geojson", doc))
    assert [z.label for z in zones] == ["a", "b"]
    assert zones[0].area_m2 == pytest.approx(2.0) and zones[0].geometry.geom_type == "Polygon"


@pytest.mark.parametrize(
    "doc, needle",
    [
        ({"type": "Polygon", "coordinates": []}, "type = 'Polygon': a rooms file must be a GeoJSON FeatureCollection"),
        ({"type": "FeatureCollection", "features": []}, "features = []: must be a non-empty list"),
        ({"type": "FeatureCollection", "features": [feature("", square(0, 0, 1))]},
         "features[0].properties.label = '': every room needs a label"),
        ({"type": "FeatureCollection", "features": [feature(7, square(0, 0, 1))]},
         "features[0].properties.label = 7"),
        ({"type": "FeatureCollection", "features": [feature("a", {"type": "Point", "coordinates": [0, 0]})]},
         "features[0].geometry.type = 'Point': must be a Polygon or MultiPolygon"),
        ({"type": "FeatureCollection", "features": [
            feature("a", {"type": "Polygon", "coordinates": [[[0, 0], [1, 1], [1, 0], [0, 1], [0, 0]]]})]},
         "features[0].geometry.coordinates: invalid polygon"),
        ({"type": "FeatureCollection", "features": [feature("a", square(0, 0, 2)), feature("b", square(1, 1, 2))]},
         "rooms 'a' and 'b' overlap by 1.000 m^2"),
    ],
)
def test_a_bad_rooms_file_is_one_line(doc: object, needle: str, tmp_path: Path) -> None:
    path = write(tmp_path / "bad.geojson", doc)
    with pytest.raises(RoomError) as info:
        load_rooms_geojson(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(str(path)) and needle in text


def test_a_seed_outside_every_room_is_refused(tmp_path: Path) -> None:
    m = syn.two_rooms(4)
    grid = grid_of(m, tmp_path)
    zones = load_rooms_geojson(write(tmp_path / "r.geojson", {"type": "FeatureCollection",
                                                               "features": [feature("far", square(100, 100, 1))]}))
    with pytest.raises(ZoneError, match="no room of .* holds the seed .nearest: far"):
        room_for_seed(grid, m.seeds_xy[0], zones, rooms_source="r.geojson")
