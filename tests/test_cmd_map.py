"""``uvc map inspect``: the summary, the three files, and one-line refusals of bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from mission.cli import main
from mission.cmd_map import parse_seed
from mission.exitcodes import ExitCode
from planning.errors import InputError

from .conftest import MAPS, REPO
from .shapes import as_polygon

HRI = MAPS / "hri_lab.yaml"


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_inspect_a_map_writes_three_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["map", "inspect", str(HRI), "-o", str(tmp_path / "out")], capsys)
    assert code == ExitCode.OK, err
    for key in ("source:", "selection:  largest free region", "room:", "vertices", "hole(s)", "fidelity:   IoU",
                "Hausdorff", "reachable:", "component(s)", "wrote:"):
        assert key in out
    room_doc = json.loads((tmp_path / "out" / "room.geojson").read_text())
    assert room_doc["type"] == "FeatureCollection" and len(room_doc["features"]) == 1
    feature = room_doc["features"][0]
    polygon = as_polygon(shape(feature["geometry"]))
    assert polygon.geom_type == "Polygon" and polygon.is_valid
    props = feature["properties"]
    assert props["area_m2"] == pytest.approx(polygon.area)
    assert props["vertices"] == sum(len(r.coords) - 1 for r in [polygon.exterior, *polygon.interiors])
    assert 0.9 < props["iou"] <= 1.0 and props["simplify"] == "rectilinear"
    reach_doc = json.loads((tmp_path / "out" / "reachable.geojson").read_text())
    parts = [shape(f["geometry"]) for f in reach_doc["features"]]
    assert parts and all(p.within(polygon) for p in parts)
    areas = [f["properties"]["area_m2"] for f in reach_doc["features"]]
    assert areas == sorted(areas, reverse=True)
    png = cv2.imread(str(tmp_path / "out" / "room.png"))
    assert png is not None and png.shape[0] > 100 and png.shape[1] > 100
    # the room outline is drawn in its colour
    assert np.any(np.all(png == (200, 90, 0), axis=2))


def test_inspect_says_what_plans_are_made_on_and_its_reachable_region(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from planning.maps.extract import extract_room, polygon_vertex_count, room_reachable
    from planning.maps.loader import load_map

    code, out, err = run(["map", "inspect", str(HRI), "-o", str(tmp_path)], capsys)
    assert code == ExitCode.OK, err
    room = extract_room(load_map(HRI))
    line = next(x for x in out.splitlines() if x.startswith("planned on:"))
    assert (f"the free cells, {room.exact.area:.2f} m^2, {polygon_vertex_count(room.exact)} vertices,"
            f" {len(room.exact.interiors)} hole(s)") in line
    assert len(room.exact.interiors) > room.hole_count  # the specks are holes of what is planned on
    # reachable.geojson is the region `uvc plan` puts stops in
    reach = room_reachable(room, robot_radius_m=0.4)
    parts = [shape(f["geometry"]) for f in json.loads((tmp_path / "reachable.geojson").read_text())["features"]]
    assert shapely.union_all(parts).symmetric_difference(reach.region).area < 1e-9


def test_inspect_a_room_polygon_has_no_planned_on_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["map", "inspect", str(MAPS / "hri_lab_polygon.geojson"), "-o", str(tmp_path)], capsys)
    assert code == ExitCode.OK, err
    assert "planned on:" not in out


def test_inspect_with_seed_and_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["map", "inspect", str(MAPS / "small_house.yaml"), "--seed", "1,3.75", "--tolerance-m", "0.05",
            "--simplify", "dp", "--closing-m", "0.05", "--robot-radius-m", "0.3", "--avoid-unknown",
            "--max-pixels", "1000000", "-o", str(tmp_path)]
    code, out, err = run(argv, capsys)
    assert code == ExitCode.OK, err
    assert "selection:  seed (1, 3.75)" in out
    assert "(dp, tolerance 0.05 m)" in out
    assert "robot radius 0.3 m, avoiding unknown" in out
    room = as_polygon(shape(json.loads((tmp_path / "room.geojson").read_text())["features"][0]["geometry"]))
    assert room.contains(shapely.Point(1.0, 3.75)) and len(room.interiors) >= 4


def test_inspect_with_a_zone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    zone = tmp_path / "zone.geojson"
    ring = [[0.5, 0.5], [4, 0.5], [4, 4], [0.5, 4], [0.5, 0.5]]
    zone.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    code, out, err = run(["map", "inspect", str(HRI), "--zone", str(zone), "-o", str(tmp_path / "o")], capsys)
    assert code == ExitCode.OK, err
    assert f"selection:  zone {zone}" in out
    room = shape(json.loads((tmp_path / "o" / "room.geojson").read_text())["features"][0]["geometry"])
    assert room.within(shapely.box(0.5, 0.5, 4, 4).buffer(0.1 * 2 ** 0.5 + 1e-9))


def test_inspect_a_geojson_room(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = MAPS / "hri_lab_polygon.geojson"
    code, out, err = run(["map", "inspect", str(src), "-o", str(tmp_path)], capsys)
    assert code == ExitCode.OK, err
    assert "(room polygon, used as is)" in out and "85.12 m^2" in out and "fidelity" not in out
    room = shape(json.loads((tmp_path / "room.geojson").read_text())["features"][0]["geometry"])
    given = shape(json.loads(src.read_text())["features"][0]["geometry"])
    assert room.equals_exact(given, 0.0)
    png = cv2.imread(str(tmp_path / "room.png"))
    assert png is not None and max(png.shape[:2]) == 1000  # the blank canvas


def test_the_console_script_entry_runs(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from mission.cli import main; sys.exit(main())",
         "map", "inspect", str(HRI), "--seed", "x", "-o", str(tmp_path)],
        capture_output=True, text=True, cwd=REPO, check=False,
    )
    assert proc.returncode == ExitCode.INPUT
    assert proc.stderr.strip().count("\n") == 0
    assert proc.stderr.startswith("uvc: error: --seed = 'x': expected X,Y")
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--seed", "1,x"], "--seed = '1,x': expected X,Y"),
        (["--seed", "1,2,3"], "--seed = '1,2,3': expected X,Y"),
        (["--seed", "inf,2"], "--seed = 'inf,2': expected finite numbers"),
        (["--seed", "100,1"], "seed = (100.0, 1.0): the seed is outside the map"),
        (["--seed", "0.1,0.1"], "not in free space"),
        (["--seed", "1,1", "--zone", "z.geojson"], "--seed/--zone"),
        (["--tolerance-m", "-1"], "--tolerance-m = '-1': must be a positive number"),
        (["--tolerance-m", "abc"], "--tolerance-m = 'abc': expected a number"),
        (["--closing-m", "-0.1"], "--closing-m = '-0.1': must be a number >= 0"),
        (["--min-area-m2", "nan"], "--min-area-m2 = 'nan'"),
        (["--robot-radius-m", "0"], "--robot-radius-m = '0': must be a positive number"),
        (["--simplify", "spline"], "--simplify = 'spline': must be one of rectilinear, dp, none"),
        (["--max-pixels", "10"], "over the limit of 10"),
        (["--max-pixels", "ten"], "--max-pixels = 'ten': expected a whole number"),
        (["--max-pixels", "0"], "--max-pixels = '0': must be positive"),
        (["--zone", "missing.geojson"], "missing.geojson: no such file"),
    ],
)
def test_bad_input_is_one_line_and_exit_3(
    extra: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(["map", "inspect", str(HRI), *extra, "-o", str(tmp_path)], capsys)
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and err.startswith("uvc: error: ")
    assert needle in err
    assert not (tmp_path / "room.geojson").exists()


@pytest.mark.parametrize(
    "source, extra, needle",
    [
        ("nothing.yaml", [], "nothing.yaml"),
        ("room.txt", [], "expected a map (.yaml) or a room polygon (.geojson), not .txt"),
        (str(MAPS / "hri_lab_polygon.geojson"), ["--zone", "z.geojson"], "--zone needs a map"),
    ],
)
def test_bad_sources(
    source: str, extra: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run(["map", "inspect", source, *extra, "-o", str(tmp_path)], capsys)
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and needle in err


def test_nothing_reachable_is_exit_4(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(["map", "inspect", str(HRI), "--robot-radius-m", "5", "-o", str(tmp_path)], capsys)
    assert code == ExitCode.PLANNING
    assert err.count("\n") == 1 and "nothing is reachable" in err


def test_unwritable_output_is_exit_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, out, err = run(["map", "inspect", str(HRI), "-o", str(blocker / "out")], capsys)
    assert code == ExitCode.INPUT
    assert err.count("\n") == 1 and "--output" in err


def test_parse_seed() -> None:
    assert parse_seed("1.5,-2") == (1.5, -2.0)
    assert parse_seed(" 1 , 2 ") == (1.0, 2.0)
    with pytest.raises(InputError, match="expected X,Y"):
        parse_seed("")
