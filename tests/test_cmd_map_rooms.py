"""``uvc map rooms`` (rooms.geojson, rooms.png, the table) and ``uvc map inspect --rooms``:
the seed selects its room; a hand-merged rooms file is honoured; bad files are one line."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapely.geometry import mapping, shape

import sim_fixtures.synthetic as syn
from mission.cli import main
from mission.exitcodes import ExitCode
from planning.errors import InputError
from planning.maps.loader import load_map
from planning.maps.render import ROOM_COLOURS_BGR
from planning.maps.rooms import load_rooms_geojson, room_by_label, room_for_seed
from planning.pipeline import RoomSpec, load_room


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture()
def two(tmp_path: Path) -> tuple[syn.SyntheticMap, Path]:
    m = syn.two_rooms(4)
    return m, m.write(tmp_path, "two")


@pytest.mark.parametrize("method", ["morphological", "voronoi"])
def test_rooms_writes_both_files_and_a_table(
    method: str, two: tuple[syn.SyntheticMap, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m, floor = two
    code, out, err = run(["map", "rooms", str(floor), "--method", method, "-o", str(tmp_path / "out")], capsys)
    assert code == ExitCode.OK, err
    doc = json.loads((tmp_path / "out" / "rooms.geojson").read_text())
    assert doc["type"] == "FeatureCollection"
    props = [f["properties"] for f in doc["features"]]
    assert [p["label"] for p in props] == ["room_01", "room_02"]
    assert all(p["method"] == method for p in props)
    for f in doc["features"]:
        poly = shape(f["geometry"])
        assert poly.is_valid and f["properties"]["area_m2"] == pytest.approx(poly.area, abs=1e-3)
    png = cv2.imread(str(tmp_path / "out" / "rooms.png"))
    assert png is not None and png.shape[0] > 100
    # each room outlined in its own colour (the map is drawn in greys)
    for colour in ROOM_COLOURS_BGR[:2]:
        assert np.any(np.all(png == colour, axis=2))
    assert not np.any(np.all(png == ROOM_COLOURS_BGR[2], axis=2))  # no third room
    for key in (f"method:     {method}", "rooms:      2", "room_01", "room_02", "door:       room_01 - room_02",
                "wrote:"):
        assert key in out
    # one table row per room: label, area, floor area, centroid
    rows = [line.split() for line in out.splitlines() if line.startswith("room_")]
    assert len(rows) == 2 and all(len(r) == 5 for r in rows)


def test_inspect_seed_takes_its_room_not_the_floor(
    two: tuple[syn.SyntheticMap, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m, floor = two
    x, y = m.seeds_xy[0]
    seed = f"{x},{y}"
    code, out, _ = run(["map", "inspect", str(floor), "--seed", seed, "-o", str(tmp_path / "whole")], capsys)
    assert code == ExitCode.OK
    whole = json.loads((tmp_path / "whole" / "room.geojson").read_text())["features"][0]["properties"]
    run(["map", "rooms", str(floor), "-o", str(tmp_path / "r")], capsys)
    rooms_file = tmp_path / "r" / "rooms.geojson"
    for rooms in (str(rooms_file), "auto"):
        code, out, err = run(["map", "inspect", str(floor), "--seed", seed, "--rooms", rooms,
                              "-o", str(tmp_path / "one")], capsys)
        assert code == ExitCode.OK, err
        assert "selection:  room room_0" in out and "holding the seed" in out
        one = json.loads((tmp_path / "one" / "room.geojson").read_text())["features"][0]["properties"]
        assert one["free_area_m2"] == pytest.approx(m.room_polygons[0].area, rel=0.05)
        assert one["free_area_m2"] < 0.8 * whole["free_area_m2"]
    # the pipeline (uvc plan, the runner) takes the same room
    loaded = load_room(RoomSpec(source=floor, seed_xy=(x, y), rooms=str(rooms_file)))
    assert loaded.room.exact.area == pytest.approx(m.room_polygons[0].area, rel=0.05)


def test_a_hand_merged_rooms_file_is_honoured(
    two: tuple[syn.SyntheticMap, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m, floor = two
    run(["map", "rooms", str(floor), "-o", str(tmp_path / "r")], capsys)
    path = tmp_path / "r" / "rooms.geojson"
    doc = json.loads(path.read_text())
    for f in doc["features"]:
        f["properties"]["label"] = "ward"  # merge: one label
    path.write_text(json.dumps(doc))
    x, y = m.seeds_xy[1]
    code, out, err = run(["map", "inspect", str(floor), "--seed", f"{x},{y}", "--rooms", str(path),
                          "-o", str(tmp_path / "o")], capsys)
    assert code == ExitCode.OK, err
    assert "selection:  room ward of" in out
    props = json.loads((tmp_path / "o" / "room.geojson").read_text())["features"][0]["properties"]
    grid = load_map(floor)
    free_m2 = float(grid.free.sum()) * grid.cell_area_m2
    assert props["free_area_m2"] == pytest.approx(free_m2, rel=0.01)


@pytest.mark.parametrize(
    "content, extra, needle",
    [
        ('{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, "geometry": null}]}',
         [], "features[0].properties.label = None: every room needs a label"),
        ("not json", [], "not valid JSON at line 1"),
        (None, [], "no-such.geojson: no such file"),
        (None, ["--no-seed"], "--rooms = "),
    ],
)
def test_a_bad_rooms_file_is_one_line_and_exit_3(
    content: str | None, extra: list[str], needle: str, two: tuple[syn.SyntheticMap, Path], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    m, floor = two
    path = tmp_path / ("bad.geojson" if content is not None else "no-such.geojson")
    if content is not None:
        path.write_text(content)
    x, y = m.seeds_xy[0]
    seed = [] if "--no-seed" in extra else ["--seed", f"{x},{y}"]
    code, out, err = run(["map", "inspect", str(floor), *seed, "--rooms", str(path), "-o", str(tmp_path / "o")],
                         capsys)
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and err.startswith("uvc: error: ") and needle in err
    assert not (tmp_path / "o" / "room.geojson").exists()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--method", "voodoo"], "--method = 'voodoo': must be one of morphological, distance, voronoi"),
        (["--door-width-m", "-1"], "--door-width-m = '-1': must be a positive number"),
    ],
)
def test_bad_rooms_options_are_one_line(
    extra: list[str], needle: str, two: tuple[syn.SyntheticMap, Path], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, floor = two
    code, out, err = run(["map", "rooms", str(floor), *extra, "-o", str(tmp_path / "o")], capsys)
    assert code == ExitCode.INPUT and err.count("\n") == 1 and needle in err
    assert not (tmp_path / "o" / "rooms.geojson").exists()


def test_a_room_by_its_label_for_planning_room_by_room(
    two: tuple[syn.SyntheticMap, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    m, floor = two
    run(["map", "rooms", str(floor), "-o", str(tmp_path / "r")], capsys)
    rooms_file = tmp_path / "r" / "rooms.geojson"
    doc = json.loads(rooms_file.read_text())
    assert doc["uvc_rooms"]["map"] == str(floor) and doc["uvc_rooms"]["method"] == "morphological"
    areas = []
    for feature in doc["features"]:
        label = feature["properties"]["label"]
        loaded = load_room(RoomSpec(source=floor, rooms=str(rooms_file), room_label=label))
        assert f"room {label} of" in loaded.room.selection and "by its label" in loaded.room.selection
        assert loaded.room.exact.area == pytest.approx(feature["properties"]["floor_area_m2"], abs=1e-6)
        areas.append(loaded.room.exact.area)
    # the rooms planned one by one hold every free cell of the floor once
    grid = load_map(floor)
    assert sum(areas) == pytest.approx(float(grid.free.sum()) * grid.cell_area_m2, rel=1e-3)
    code, out, err = run(["map", "inspect", str(floor), "--rooms", str(rooms_file), "--room", "room_02",
                          "-o", str(tmp_path / "o")], capsys)
    assert code == ExitCode.OK, err
    assert "selection:  room room_02 of" in out and "by its label" in out
    code, out, err = run(["map", "inspect", str(floor), "--rooms", str(rooms_file), "--room", "lobby",
                          "-o", str(tmp_path / "o2")], capsys)
    assert code == ExitCode.INPUT and err.count("\n") == 1
    assert "room = 'lobby': no room of" in err and "(it has room_01, room_02)" in err
    with pytest.raises(InputError, match="a room label needs a rooms file"):
        load_room(RoomSpec(source=floor, room_label="room_01"))
    with pytest.raises(InputError, match="a seed or a room label .one."):
        load_room(RoomSpec(source=floor, rooms=str(rooms_file)))


def test_a_room_in_two_parts_takes_the_part_of_the_seed(
    two: tuple[syn.SyntheticMap, Path], tmp_path: Path
) -> None:
    m, floor = two
    grid = load_map(floor)
    a, b = m.room_polygons  # the generator's rooms, apart (the door passage between them)
    path = tmp_path / "r.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"label": "pair"}, "geometry": mapping(a)},
        {"type": "Feature", "properties": {"label": "pair"}, "geometry": mapping(b)}]}))
    zones = load_rooms_geojson(path)
    assert len(zones) == 1 and zones[0].geometry.geom_type == "MultiPolygon"
    for poly, xy in zip((a, b), m.seeds_xy, strict=True):
        room = room_for_seed(grid, xy, zones, rooms_source=str(path))
        assert room.exact.area == pytest.approx(poly.area, rel=0.01)
    whole = room_by_label(grid, "pair", zones, rooms_source=str(path))
    assert whole.exact.area == pytest.approx(max(a.area, b.area), rel=0.01)
    assert "largest of 2 free parts" in whole.selection
