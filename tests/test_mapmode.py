"""Map rooms are planned on every free cell as scanned (issue 12, part 2).

A room extracted from a map is planned, audited and hashed on its free cells' exact
outline (every non-free cell a hole, specks included); the simplified outline is for
display. Checked here on small synthetic maps with a known alcove (free cells the
simplified outline leaves out) and a one-pixel speck (a hole the outline fills), on a
noisy synthetic room against the acceptance figures, and for a polygon room that
nothing changed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely

from planning.dose.planner import PlanSettings, plan_dose
from planning.dose.render import dose_png_layout
from planning.dose.vispoly import visibility_polygon
from planning.maps.extract import close_free, reachable_region
from planning.pipeline import LoadedRoom, PlanRequest, PlanResult, RoomSpec, load_room, make_plan, summary
from planning.planfile import read_plan, write_plan
from sim_fixtures import synthetic
from tests.conftest import MAPS
from tests.shapes import as_polygon

RES_M = 0.05
#: Map of 100 x 50 px: a 3 m x 2 m room (rows 5..44, cols 5..64) in occupied cells.
ROWS, COLS = 50, 100
ROOM_ROWS, ROOM_COLS = (5, 45), (5, 65)
#: An alcove one pixel deep, three wide, above the room's top row: it survives the
#: closing (radius 0.1 m) and rectilinear simplification at 0.1 m drops it.
ALCOVE = (4, slice(30, 33))
#: A one-pixel occupied speck in the room (under the 0.1 m^2 minimum hole area).
SPECK = (25, 20)
#: A 0.25 m wide slot out of the room's right wall that turns a corner: the robot
#: cannot enter it, and no stop sees round the corner (not doseable).
SLOT = ((slice(20, 25), slice(65, 81)), (slice(20, 41), slice(76, 81)))
#: A cell round the slot's corner.
HIDDEN = (38, 78)
FAST = PlanSettings(eps_m=0.25, room_eps_m=0.05)


def write_map(folder: Path, name: str, image: np.ndarray) -> Path:
    """``image`` (0 occupied, 205 unknown, 254 free) as a map_server PGM + YAML."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = image.shape
    (folder / f"{name}.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode() + image.astype(np.uint8).tobytes())
    yaml = folder / f"{name}.yaml"
    yaml.write_text(
        f"image: {name}.pgm\nresolution: {RES_M}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return yaml


def room_image(*, alcove: bool = True, speck: bool = True) -> np.ndarray:
    img = np.zeros((ROWS, COLS), dtype=np.uint8)
    img[ROOM_ROWS[0] : ROOM_ROWS[1], ROOM_COLS[0] : ROOM_COLS[1]] = 254
    if alcove:
        img[ALCOVE] = 254
    if speck:
        img[SPECK] = 0
    for part in SLOT:
        img[part] = 254
    return img


def cell_centre_xy(row: int, col: int) -> tuple[float, float]:
    return ((col + 0.5) * RES_M, (ROWS - row - 0.5) * RES_M)


@dataclass(frozen=True)
class MapPlan:
    result: PlanResult
    out: Path


@pytest.fixture(scope="module")
def map_plan(tmp_path_factory: pytest.TempPathFactory) -> MapPlan:
    folder = tmp_path_factory.mktemp("mapmode")
    src = write_map(folder, "room", room_image())
    result = make_plan(PlanRequest(room=RoomSpec(source=src), settings=FAST))
    out = folder / "plan"
    write_plan(out, result)
    return MapPlan(result, out)


# ---------------------------------------------------------------- the planning geometry
def test_map_rooms_are_planned_on_the_free_cells_with_the_speck_as_a_hole(map_plan: MapPlan) -> None:
    loaded = map_plan.result.loaded
    assert loaded.is_map
    speck = shapely.Point(cell_centre_xy(*SPECK))
    # the simplified outline fills the speck; the planning geometry keeps it as a hole
    assert loaded.outline.covers(speck) and len(loaded.outline.interiors) == 0
    assert not loaded.polygon.covers(speck) and len(loaded.polygon.interiors) == 1
    assert shapely.Polygon(loaded.polygon.interiors[0]).area == pytest.approx(RES_M**2, rel=1e-6)
    # its area is the free cells' after closing (the closing rounds the room's corners
    # off, and keeps the alcove and the speck)
    assert loaded.grid is not None
    closed = close_free(loaded.grid, 0.1)
    assert closed[ALCOVE].all() and not closed[SPECK]
    assert loaded.polygon.area == pytest.approx(closed.sum() * RES_M**2, rel=1e-9)
    assert closed.sum() > (ROOM_ROWS[1] - ROOM_ROWS[0]) * (ROOM_COLS[1] - ROOM_COLS[0]) - 4 * 6
    # stops keep the robot radius from the speck, as from the walls
    assert map_plan.result.region.distance(speck) >= 0.4 - 1e-6
    s = summary(map_plan.result)
    assert s["room_kind"] == "map"
    assert s["room_area_m2"] == pytest.approx(loaded.polygon.area)
    assert s["outline_area_m2"] == pytest.approx(loaded.outline.area)


def test_a_free_cell_outside_the_outline_gets_a_row_and_is_dosed(map_plan: MapPlan) -> None:
    result = map_plan.result
    alcove = [shapely.Point(cell_centre_xy(ALCOVE[0], c)) for c in range(ALCOVE[1].start, ALCOVE[1].stop)]
    assert not any(result.loaded.outline.covers(p) for p in alcove)  # simplification dropped it
    assert all(result.loaded.polygon.contains(p) for p in alcove)
    # rows: the claimed area is every free cell but those no stop can dose, the alcove's included
    dose = result.dose
    assert dose.claimed_coverage_pct == pytest.approx(100.0 - dose.unseen_pct, abs=1e-6)
    top_edge_y = (ROWS - ROOM_ROWS[0]) * RES_M
    alcove_box = shapely.box(ALCOVE[1].start * RES_M, top_edge_y, ALCOVE[1].stop * RES_M, top_edge_y + RES_M)
    assert dose.unseen.intersection(alcove_box).area < 1e-9
    # and the independent audit finds every alcove sample dosed
    audit = result.audit
    assert audit is not None
    in_alcove = audit.samples_xy[:, 1] > top_edge_y
    assert in_alcove.sum() >= 3 * (RES_M / audit.spacing_m) ** 2 * 0.9
    assert np.all(audit.dose_j_m2[in_alcove] >= audit.threshold_j_m2 * (1 - 1e-9))
    b = result.breakdown
    assert b is not None and b.outside_outline_area_m2 is not None
    # (samples of 2 cm cells straddling the outline count inside it when their point is)
    assert b.outside_outline_area_m2 >= 0.8 * 3 * RES_M**2
    assert b.outside_outline_coverage_pct == pytest.approx(100.0)


def test_the_speck_casts_a_shadow_and_the_plan_doses_it_from_another_side(map_plan: MapPlan) -> None:
    result = map_plan.result
    audit = result.audit
    assert audit is not None
    q = audit.samples_xy
    pts = shapely.points(q)
    # the planning geometry's one hole is the speck; the outline with it punched out
    # differs from the outline by the speck alone
    speck = shapely.Polygon(result.loaded.polygon.interiors[0])
    with_speck = as_polygon(shapely.difference(result.loaded.outline, speck))
    shadowed = np.zeros(len(q), dtype=bool)
    for stop in result.stops_xy:
        p = (float(stop[0]), float(stop[1]))
        behind = shapely.difference(visibility_polygon(result.loaded.outline, p), visibility_polygon(with_speck, p))
        shapely.prepare(behind)
        shadowed |= shapely.contains(behind, pts)
    # Samples on the room's own edges (a notch of the closing at a corner) are lit only
    # by rays grazing the wall: both visibility polygons hold them on their boundary, so
    # they can come out as "behind the speck" and unlit; they are not the speck's shadow.
    shadowed &= shapely.distance(result.loaded.polygon.boundary, pts) > 1e-9
    # the speck hides floor from the stops (the lamp's view of the scan, not the outline's)
    assert shadowed.sum() > 20
    # those cells are dosed all the same: by stops on the other side of the speck
    assert np.all(audit.dose_j_m2[shadowed] >= audit.threshold_j_m2 * (1 - 1e-9))
    # and the audit agrees with the claim; every cell some stop can dose is dosed
    s = summary(result)
    assert s["audited_free_coverage_pct"] == s["audited_coverage_pct"] == audit.coverage_pct
    assert s["audited_free_coverage_pct"] >= s["coverage_pct"] - 0.2
    assert s["audited_doseable_coverage_pct"] >= 99.85


# ---------------------------------------------------------------- plan.json and dose.png
def test_plan_json_carries_the_free_cells_the_outline_and_the_not_doseable_parts(map_plan: MapPlan) -> None:
    doc = json.loads((map_plan.out / "plan.json").read_text())
    room = shapely.geometry.shape(doc["room"])
    outline = shapely.geometry.shape(doc["outline"])
    assert room.equals_exact(map_plan.result.loaded.polygon, 1e-9)
    assert outline.equals_exact(map_plan.result.loaded.outline, 1e-9)
    s = doc["summary"]
    assert s["audited_free_coverage_pct"] is not None
    parts = s["not_doseable_parts"]
    hidden = shapely.Point(cell_centre_xy(*HIDDEN))
    assert map_plan.result.dose.unseen.covers(hidden)  # round the slot's corner
    assert parts[0]["distance_to_reachable_m"] > 0.5
    breakdown = map_plan.result.breakdown
    assert breakdown is not None
    assert s["not_doseable_part_count"] == len(breakdown.not_doseable_parts) >= len(parts) > 0
    areas = [p["area_m2"] for p in parts]
    assert areas == sorted(areas, reverse=True)
    assert sum(p.area_m2 for p in breakdown.not_doseable_parts) == pytest.approx(
        s["not_doseable_area_m2"], rel=1e-9
    )
    assert s["not_doseable_area_m2"] == pytest.approx(map_plan.result.dose.unseen.area)
    unseen = map_plan.result.dose.unseen
    for p in parts:  # a part's centroid lies in or beside it (an L's may lie outside)
        assert unseen.distance(shapely.Point(p["x"], p["y"])) < 0.5
        assert p["distance_to_reachable_m"] >= 0
    assert s["doseable_area_m2"] + s["not_doseable_area_m2"] == pytest.approx(s["room_area_m2"], rel=0.01)
    saved = read_plan(map_plan.out / "plan.json")
    assert saved.outline is not None and saved.outline.equals_exact(outline, 1e-12)


def test_dose_png_outlines_the_simplified_room_and_colours_the_free_cells_beyond(map_plan: MapPlan) -> None:
    img = cv2.imread(str(map_plan.out / "dose.png"))
    assert img is not None
    lay = dose_png_layout(map_plan.result.loaded.polygon, title="t")
    magenta = np.all(img == (200, 0, 200), axis=-1)
    assert magenta.sum() > 50  # the outline is drawn where it leaves the free cells' outline
    # across the alcove's mouth, where the outline cuts the free cells off
    x, _ = cell_centre_xy(ALCOVE[0], ALCOVE[1].start + 1)
    u, v = lay.to_px(np.array([[x, (ROWS - ROOM_ROWS[0]) * RES_M]]))[0]
    assert magenta[v - 2 : v + 3, u - 2 : u + 3].any()
    # and the alcove beyond it is coloured with its dose (viridis, not the white background)
    u, v = lay.to_px(np.array([cell_centre_xy(ALCOVE[0], ALCOVE[1].start + 1)]))[0]
    assert not np.array_equal(img[v, u], [255, 255, 255])
    assert not magenta[v, u]


def test_polygon_rooms_have_no_outline_and_no_free_cell_figure(tmp_path: Path) -> None:
    room = tmp_path / "room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [3, 0], [3, 2], [0, 2], [0, 0]]]}))
    result = make_plan(PlanRequest(room=RoomSpec(source=room), settings=FAST))
    write_plan(tmp_path / "p", result)
    doc = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert doc["outline"] is None and doc["summary"]["room_kind"] == "polygon"
    assert doc["summary"]["audited_free_coverage_pct"] is None
    assert doc["summary"]["free_outside_outline_m2"] is None
    assert doc["summary"]["audited_doseable_coverage_pct"] >= 99.85
    img = cv2.imread(str(tmp_path / "p" / "dose.png"))
    assert not np.any(np.all(img == (200, 0, 200), axis=-1))


def test_polygon_room_plan_is_todays(tmp_path: Path) -> None:
    """A GeoJSON room: the pipeline plans on the polygon as given, with stops in its
    own reachable region: the same stops and dwell as planning the polygon directly."""
    src = MAPS / "hri_lab_polygon.geojson"
    settings = PlanSettings(eps_m=0.5, room_eps_m=0.2, search=False)
    result = make_plan(PlanRequest(room=RoomSpec(source=src), settings=settings, audit=False, route=False))
    given = as_polygon(shapely.geometry.shape(json.loads(src.read_text())["features"][0]["geometry"]))
    assert result.loaded.polygon.equals_exact(given, 0) and result.loaded.outline is result.loaded.polygon
    direct = plan_dose(given, reachable_region(given).components[0], settings)
    keep = direct.dwell_s > 1e-6
    np.testing.assert_array_equal(result.stops_xy, direct.stops_xy[keep])
    np.testing.assert_array_equal(result.dwell_s, direct.dwell_s[keep])


def test_runner_hash_matches_the_plans(map_plan: MapPlan) -> None:
    """The mission runner hashes ``loaded.polygon`` to find a saved plan: that is the
    geometry the plan was made on, so the hashes agree (and differ from the outline's)."""
    from planning.pipeline import plan_hash

    r = map_plan.result
    assert plan_hash(r.request, r.loaded.polygon, r.start_xy) == r.plan_hash
    assert plan_hash(r.request, r.loaded.outline, r.start_xy) != r.plan_hash


# ---------------------------------------------------------------- acceptance, noisy room
def test_noisy_synthetic_room_meets_the_map_mode_acceptance(tmp_path: Path) -> None:
    m = synthetic.noisy_room(202)
    src = m.write(tmp_path, "noisy")
    seed = m.seeds_xy[0]
    loaded: LoadedRoom = load_room(RoomSpec(source=src, seed_xy=seed))
    specks = len(loaded.polygon.interiors) - len(loaded.outline.interiors)
    assert specks > 0  # the scan's specks are holes of the planning geometry
    # coarse grids (the default plan's figures: benchmarks/bench_mapmode.py)
    settings = PlanSettings(eps_m=0.4, room_eps_m=0.1, search=False)
    result = make_plan(PlanRequest(room=RoomSpec(source=src, seed_xy=seed), settings=settings, route=False),
                       loaded=loaded)
    s = summary(result)
    assert s["audited_free_coverage_pct"] >= s["coverage_pct"] - 0.2
    assert s["audited_doseable_coverage_pct"] >= 99.85
