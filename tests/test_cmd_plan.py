"""``uvc plan``: the command run in-process on the HRI lab polygon at coarse grids, the
map-YAML path end to end, the files it writes, the summary, ``--compare``, the error
lines and exit codes, and the progress display (also on a real pty)."""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import os
import pty
import select
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

import mission.cli as cli
from mission.cmd_plan import StageProgress, parse_positive, parse_xy, register
from mission.exitcodes import ExitCode
from planning.errors import InputError
from tests.conftest import MAPS, REPO

HRI = MAPS / "hri_lab_polygon.geojson"
#: Stops as points (position error 0): the tests of other things than robustness keep
#: the point planner's speed; robustness is tested on the L room below.
POINT = ["--position-error-m", "0"]
COARSE = ["--eps-m", "0.5", "--room-eps-m", "0.2", "--audit-spacing-m", "0.05", *POINT]
#: Two stops of the coarse HRI plan: points of its reachable region.
IN_REGION_A = "2.0,-3.5"
IN_REGION_B = "2.5,-3.5"
#: The lower bound refined only to 0.2 m stop cells (fast, weaker).
COARSE_BOUND = ["--lb-min-eps-m", "0.2"]
#: A 16 m^2 L-shaped room.
L_ROOM = [[0, 0], [5, 0], [5, 2], [3, 2], [3, 4], [0, 4], [0, 0]]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@dataclass
class Run:
    code: int
    out: str
    err: str
    out_dir: Path | None = None


def run_uvc(argv: list[str], out_dir: Path | None = None) -> Run:
    """``uvc ARGV`` in-process (``plan`` registered even before cli.py lists it)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "SUBCOMMAND_MODULES", ("mission.cmd_plan",))
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            code = cli.main(argv)
    return Run(int(code), stdout.getvalue(), stderr.getvalue(), out_dir)


def load_doc(run: Run) -> dict[str, Any]:
    assert run.out_dir is not None
    doc: dict[str, Any] = json.loads((run.out_dir / "plan.json").read_text())
    return doc


def error_line(run: Run) -> str:
    """The one error line of a failed run (progress lines before it are allowed)."""
    errors = [line for line in run.err.splitlines() if line.startswith("uvc:")]
    assert len(errors) == 1, run.err
    assert run.err.endswith(errors[0] + "\n"), run.err  # the last thing written, one line
    return errors[0]


@pytest.fixture(scope="module")
def hri(tmp_path_factory: pytest.TempPathFactory) -> Run:
    out = tmp_path_factory.mktemp("hri") / "plan"
    run = run_uvc(["plan", str(HRI), *COARSE, "-o", str(out)], out)
    assert run.code == 0, run.err
    return run


# ---------------------------------------------------------------- plan.json
def test_plan_json_summary(hri: Run) -> None:
    doc = load_doc(hri)
    assert doc["format"] == "uvc-plan/1"
    s = doc["summary"]
    for key in ("method", "eps_m", "room_eps_m", "dwell_s", "coverage_pct", "audited_coverage_pct",
                "unreachable_pct", "solve_s", "travel_s", "route_length_m", "mission_s"):
        assert key in s, key
    assert s["method"] == "pessimistic"
    assert s["eps_m"] == 0.5 and s["room_eps_m"] == 0.2
    assert s["lower_bound_s"] is None  # not computed by a pessimistic plan
    assert s["dwell_s"] == pytest.approx(sum(w["dwell_s"] for w in doc["waypoints"]), rel=1e-12)
    assert s["stops"] == len(doc["waypoints"]) > 1
    assert 90.0 < s["coverage_pct"] <= 100.0
    # the audit never finds less than the plan claims (0.2 points slack)
    assert s["audited_coverage_pct"] >= s["coverage_pct"] - 0.2
    assert s["coverage_pct"] + s["unreachable_pct"] == pytest.approx(100.0, abs=1e-6)
    assert s["solve_s"] > 0
    assert s["mission_s"] == pytest.approx(s["dwell_s"] + s["travel_s"], rel=1e-12)
    assert s["audit_spacing_m"] == 0.05
    p = doc["parameters"]
    assert p["eps_m"] == 0.5 and p["room_eps_m"] == 0.2 and p["audit_spacing_m"] == 0.05
    assert p["method"] == "pessimistic" and p["robot_radius_m"] == 0.4 and p["start_is_default"] is True


def test_plan_json_room_reachable_waypoints(hri: Run) -> None:
    doc = load_doc(hri)
    room = shape(doc["room"])
    given = shape(json.loads(HRI.read_text())["features"][0]["geometry"])
    assert room.equals_exact(given, 1e-9)  # a GeoJSON room is used as given
    reachable = shape(doc["reachable"])
    assert reachable.geom_type == "Polygon" and reachable.is_valid
    assert room.covers(reachable) and 0 < reachable.area < room.area
    pts = np.array([[w["x"], w["y"]] for w in doc["waypoints"]])
    assert all(set(w) == {"x", "y", "dwell_s"} for w in doc["waypoints"])
    assert all(w["dwell_s"] > 0 for w in doc["waypoints"])
    assert shapely.covers(reachable.buffer(1e-6), shapely.points(pts)).all()


def test_route_legs_join_the_stops_inside_the_reachable_region(hri: Run) -> None:
    doc = load_doc(hri)
    route = doc["route"]
    n = len(doc["waypoints"])
    assert sorted(route["order"]) == list(range(n))
    assert len(route["legs"]) == n
    reachable = shape(doc["reachable"]).buffer(1e-6)
    stops = np.array([[w["x"], w["y"]] for w in doc["waypoints"]])
    at = np.array(route["start"], dtype=float)
    assert np.allclose(at, doc["parameters"]["start_xy"], atol=1e-6)
    total = 0.0
    for k, leg in enumerate(route["legs"]):
        path = np.array(leg["path"], dtype=float)
        assert np.allclose(path[0], at, atol=1e-9), k  # legs are contiguous
        assert np.allclose(path[-1], stops[route["order"][k]], atol=1e-6), k  # leg k ends at order[k]
        geom = shapely.Point(path[0]) if len(path) == 1 else shapely.LineString(path)
        assert reachable.covers(geom), k
        length = float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0
        assert leg["length_m"] == pytest.approx(length, abs=1e-9)
        total += leg["length_m"]
        at = path[-1]
    assert route["final_leg"] is None  # open tour, no end
    assert route["length_m"] == pytest.approx(total, rel=1e-9)
    assert route["travel_s"] > route["length_m"] / 0.3  # speed limit plus acceleration and turns


def test_waypoints_csv_in_visiting_order(hri: Run) -> None:
    doc = load_doc(hri)
    assert hri.out_dir is not None
    with (hri.out_dir / "waypoints.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["x", "y", "time", "orient"]
    body = np.array(rows[1:], dtype=float)
    order = doc["route"]["order"]
    waypoints = doc["waypoints"]
    expect = np.array([[waypoints[i]["x"], waypoints[i]["y"], waypoints[i]["dwell_s"]] for i in order])
    assert body.shape == (len(order), 4)
    assert np.allclose(body[:, :2], expect[:, :2], atol=1e-4)
    assert np.allclose(body[:, 2], expect[:, 2], atol=0.005)
    assert np.allclose(body[:, 3], doc["route"]["arrival_heading_rad"], atol=1e-4)


@pytest.mark.parametrize("name", ["route.png", "dose.png"])
def test_images_are_png(hri: Run, name: str) -> None:
    assert hri.out_dir is not None
    data = (hri.out_dir / name).read_bytes()
    assert data[:8] == PNG_MAGIC
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
    assert len(np.unique(img[::5, ::5].reshape(-1, 3), axis=0)) > 3  # something is drawn


def test_summary_printed_matches_the_plan(hri: Run) -> None:
    s = load_doc(hri)["summary"]
    lines = {line.split("  ", 1)[0]: line for line in hri.out.splitlines()}
    assert "pessimistic" in lines["method"]
    assert s["search_eps_m"] == 0.125 and "stops every 0.5 m, searched every 0.125 m" in lines["method"]
    assert lines["stops"].split()[-1] == str(s["stops"])
    assert f"{s['dwell_s']:,.0f} s" in lines["dwell"]
    assert f"{s['coverage_pct']:.2f} %" in lines["claimed coverage"]
    assert f"{s['audited_coverage_pct']:.2f} %" in lines["audited coverage"]
    assert f"{s['unreachable_pct']:.2f} %" in lines["unreachable"]
    assert f"{s['audited_doseable_coverage_pct']:.3f} %" in lines["doseable cells"]
    assert "position error    0 m" in lines["position error"]
    assert "beyond outline" not in lines  # a polygon room has no simplified outline
    assert s["position_error_m"] == s["position_error_requested_m"] == 0.0
    assert f"{s['route_length_m']:.2f} m" in lines["route"] and f"{s['travel_s']:,.0f} s travel" in lines["route"]
    assert f"{s['mission_s']:,.0f} s" in lines["mission"]
    assert f"{s['solve_s']:.2f} s" in lines["solve"]
    assert "lower bound" not in lines  # not computed
    assert hri.out_dir is not None
    for name in ("plan.json", "waypoints.csv", "dose.png", "route.png"):
        assert str(hri.out_dir / name) in hri.out


def test_progress_not_a_tty_one_line_per_stage(hri: Run) -> None:
    assert "\r" not in hri.err
    stages = [line.split(":")[0] for line in hri.err.splitlines()]
    assert stages[0] == "room" and stages[-1] == "write"
    for stage in ("grids", "views", "pessimistic", "route", "audit"):
        assert stages.count(stage) == 1, hri.err
    assert all(line.endswith(" s") for line in hri.err.splitlines())


# ---------------------------------------------------------------- options
def test_start_end_and_rerun_without_audit_removes_stale_files(hri: Run, tmp_path: Path) -> None:
    out = tmp_path / "naive"
    first = run_uvc(["plan", str(HRI), "--method", "naive", "--audit-spacing-m", "0.05", "-o", str(out)], out)
    assert first.code == 0, first.err
    assert (out / "dose.png").exists()
    run = run_uvc(["plan", str(HRI), "--method", "naive", "--no-audit", f"--start={IN_REGION_A}",
                   f"--end={IN_REGION_B}", "--max-speed-mps", "0.5", "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    assert not (out / "dose.png").exists()  # the earlier plan's image is gone
    assert doc["summary"]["audited_coverage_pct"] is None
    assert "audited coverage  - (--no-audit)" in run.out
    route = doc["route"]
    assert route["start"] == pytest.approx([2.0, -3.5]) and route["end"] == pytest.approx([2.5, -3.5])
    assert doc["parameters"]["start_is_default"] is False
    assert doc["parameters"]["motion_max_speed_mps"] == 0.5
    final = np.array(route["final_leg"]["path"])
    assert np.allclose(final[-1], [2.5, -3.5])
    legs_m = sum(g["length_m"] for g in route["legs"])
    assert route["length_m"] == pytest.approx(legs_m + route["final_leg"]["length_m"])
    assert shape(doc["reachable"]).buffer(1e-6).covers(shapely.LineString(final))


def test_closed_tour_returns_to_the_start(tmp_path: Path) -> None:
    out = tmp_path / "closed"
    run = run_uvc(["plan", str(HRI), "--method", "naive", "--no-audit", f"--start={IN_REGION_A}", "--closed",
                   "-o", str(out)], out)
    assert run.code == 0, run.err
    route = load_doc(run)["route"]
    assert route["closed"] is True
    assert np.allclose(route["final_leg"]["path"][-1], [2.0, -3.5])
    assert route["length_m"] > 2 * 0.99 * math.dist([2.0, -3.5], load_doc(run)["route"]["legs"][0]["path"][-1])


def test_naive_reproduces_the_paper(tmp_path: Path) -> None:
    out = tmp_path / "naive"
    run = run_uvc(["plan", str(HRI), "--method", "naive", "--no-audit", *POINT, "-o", str(out)], out)
    assert run.code == 0, run.err
    s = load_doc(run)["summary"]
    assert s["stops"] == 1
    assert s["dwell_s"] == pytest.approx(99_937, rel=0.005)
    assert s["coverage_pct"] == pytest.approx(41.65, rel=0.005)
    assert "naive (one stop" in run.out


def test_map_yaml_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "l_shape"
    src = MAPS / "synthetic" / "l_shape.yaml"
    run = run_uvc(["plan", str(src), "--seed", "1.5,1.5", "--simplify", "rectilinear", "--tolerance-m", "0.05",
                   "--robot-radius-m", "0.35", *COARSE, "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    room = shape(doc["room"])
    assert room.area == pytest.approx(29.0, rel=0.03)  # the true free area of the fixture
    assert room.covers(shapely.Point(1.5, 1.5))
    reachable = shape(doc["reachable"])
    assert reachable.area == pytest.approx(room.buffer(-0.35).area, rel=0.02)
    assert doc["parameters"]["seed_xy"] == [1.5, 1.5] and doc["parameters"]["robot_radius_m"] == 0.35
    s = doc["summary"]
    assert s["coverage_pct"] > 99.0 and s["audited_coverage_pct"] >= s["coverage_pct"] - 0.2
    for k, leg in enumerate(doc["route"]["legs"]):
        path = np.array(leg["path"])
        geom = shapely.Point(path[0]) if len(path) == 1 else shapely.LineString(path)
        assert reachable.buffer(1e-6).covers(geom), k
    assert "seed (1.5, 1.5)" in run.out
    for name in ("plan.json", "waypoints.csv", "dose.png", "route.png"):
        assert (out / name).read_bytes()
    # planned on the free cells: the room is their exact outline, the simplified one beside it
    outline = shape(doc["outline"])
    assert s["room_kind"] == "map" and s["outline_area_m2"] == pytest.approx(outline.area)
    assert s["audited_free_coverage_pct"] == s["audited_coverage_pct"]
    assert s["audited_doseable_coverage_pct"] >= 99.85
    lines = {line.split("  ", 1)[0]: line for line in run.out.splitlines()}
    assert f"free cells {s['room_area_m2']:.2f} m^2 (simplified outline {outline.area:.2f} m^2)" in lines["room"]
    assert "of the free cells" in lines["claimed coverage"] and "of the free cells" in lines["audited coverage"]
    outside = f"{s['free_outside_outline_m2']:.2f} m^2 of free cells outside the simplified outline"
    assert outside in lines["beyond outline"]


def test_zone_selects_one_room_of_a_map(tmp_path: Path) -> None:
    zone = tmp_path / "zone.geojson"
    zone.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]]]}))
    out = tmp_path / "zone"
    run = run_uvc(["plan", str(MAPS / "synthetic" / "l_shape.yaml"), "--zone", str(zone), "--method", "naive",
                   "--no-audit", "-o", str(out)], out)
    assert run.code == 0, run.err
    room = shape(load_doc(run)["room"])
    assert shapely.box(0, 0, 4, 4).buffer(0.06).covers(room)
    assert f"zone {zone}" in run.out


def test_compare_prints_three_methods(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    run = run_uvc(["plan", str(HRI), "--compare", *COARSE, *COARSE_BOUND, "-o", str(out)], out)
    assert run.code == 0, run.err
    lines = run.out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("method"))
    assert lines[head].split() == ["method", "delta", "m", "stops", "dwell", "s", "mission", "s", "claimed", "%",
                                   "audited", "%", "solve", "s", "/", "bound"]
    rows = {line.split()[0]: line.split()[1:] for line in lines[head + 1 : head + 4]}
    # at position error 0 the pessimistic row is the delta = 0 plan: no extra row
    assert list(rows) == ["naive", "pessimistic", "lower-bound"]
    assert lines[head + 4] == "naive:"  # the files follow, no fourth row
    assert "position error 0 m" in run.out
    docs = {m: json.loads((out / m / "plan.json").read_text())["summary"] for m in rows}
    bound = docs["lower-bound"]["dwell_s"]
    assert docs["lower-bound"]["is_bound"] is True
    assert docs["lower-bound"]["room_eps_m"] == docs["pessimistic"]["room_eps_m"] == 0.2
    params = json.loads((out / "lower-bound" / "plan.json").read_text())["parameters"]
    assert params["lb_min_eps_m"] == 0.2 and params["lb_eps_m"] == 0.2
    assert bound <= docs["pessimistic"]["dwell_s"]
    for m, cols in rows.items():
        assert cols[2] == f"{docs[m]['dwell_s']:,.0f}"
        assert cols[4] == f"{docs[m]['coverage_pct']:.2f}"
        assert cols[-1] == f"{docs[m]['dwell_s'] / bound:.3f}"
    assert rows["lower-bound"][-1] == "1.000"
    assert rows["lower-bound"][5] == "-"  # a bound is not audited
    assert rows["pessimistic"][5] == f"{docs['pessimistic']['audited_coverage_pct']:.2f}"
    assert not (out / "lower-bound" / "waypoints.csv").exists()
    stages = run.err.splitlines()
    assert stages[0].startswith("room: ")  # loaded once for the three methods
    assert not any(line.startswith(("naive: room", "pessimistic: room")) for line in stages)
    assert any(line.startswith("pessimistic: grids: ") for line in stages)  # progress per method


def test_compare_adds_a_delta_0_row_and_the_cost_of_robustness(tmp_path: Path) -> None:
    room = tmp_path / "l_room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [L_ROOM]}))
    out = tmp_path / "cmp"
    run = run_uvc(["plan", str(room), "--compare", "--eps-m", "0.5", "--room-eps-m", "0.2", "--audit-spacing-m", "0.05",
                   "--lb-min-eps-m", "0.2", "--position-error-m", "0.15", "-o", str(out)], out)
    assert run.code == 0, run.err
    lines = run.out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("method"))
    rows = {line.split()[0]: line.split()[1:] for line in lines[head + 1 : head + 5]}
    assert list(rows) == ["naive", "pessimistic", "delta=0", "lower-bound"]
    docs = {m: json.loads((out / d / "plan.json").read_text()) for m, d in (
        ("naive", "naive"), ("pessimistic", "pessimistic"), ("delta=0", "delta0"), ("lower-bound", "lower-bound"))}
    # delta column: what each plan was made for (the planner's own figure when it gives one)
    for m in rows:
        used = docs[m]["summary"]["position_error_m"]
        assert rows[m][0] == f"{docs[m]['summary']['position_error_requested_m'] if used is None else used:g}", m
    assert rows["delta=0"][0] == "0" and rows["pessimistic"][0] == rows["lower-bound"][0] == "0.15"
    assert docs["delta=0"]["parameters"]["position_error_m"] == 0.0
    assert docs["pessimistic"]["parameters"]["position_error_m"] == 0.15
    assert docs["lower-bound"]["parameters"]["position_error_m"] == 0.15
    assert docs["delta=0"]["parameters"]["method"] == "pessimistic"
    robust_s, point_s = docs["pessimistic"]["summary"]["dwell_s"], docs["delta=0"]["summary"]["dwell_s"]
    assert rows["delta=0"][2] == f"{point_s:,.0f}" and rows["pessimistic"][2] == f"{robust_s:,.0f}"
    bound = docs["lower-bound"]["summary"]["dwell_s"]
    assert rows["pessimistic"][-1] == f"{robust_s / bound:.3f}"
    # the bound is for plans at 0.15 m: no ratio for the plans made for exact stops
    assert rows["delta=0"][-1] == "-" and rows["naive"][-1] == "-"
    note = next(line for line in lines if line.startswith("robustness:"))
    assert f"position error 0.15 m costs {robust_s - point_s:,.0f} s of dwell over delta = 0" in note
    assert f"({100 * (robust_s - point_s) / point_s:+.1f} %)" in note
    assert "position error 0.15 m (delta=0: the pessimistic plan at 0" in lines[0]
    assert any(line.startswith("delta=0: grids: ") for line in run.err.splitlines())  # its own progress prefix


def test_position_error_is_recorded_and_printed(tmp_path: Path) -> None:
    room = tmp_path / "l_room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [L_ROOM]}))
    out = tmp_path / "d"
    run = run_uvc(["plan", str(room), "--eps-m", "0.5", "--room-eps-m", "0.2", "--no-audit", "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    assert doc["parameters"]["position_error_m"] == 0.15  # the default: arrival 0.1 + localisation 0.05
    s = doc["summary"]
    assert s["position_error_requested_m"] == 0.15
    line = next(x for x in run.out.splitlines() if x.startswith("position error"))
    assert s["position_error_m"] == 0.15 and "0.15 m: the dose holds wherever the robot stands" in line
    # a method that plans for exact stops says so instead of claiming the disc
    out_n = tmp_path / "n"
    run_n = run_uvc(["plan", str(room), "--method", "naive", "--no-audit", "-o", str(out_n)], out_n)
    assert run_n.code == 0, run_n.err
    assert load_doc(run_n)["summary"]["position_error_m"] == 0.0
    line_n = next(x for x in run_n.out.splitlines() if x.startswith("position error"))
    assert "0.15 m requested; the naive method plans for exact stops" in line_n
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    assert parser.parse_args(["plan", "x.geojson"]).position_error_m == "0.15"


def test_lower_bound_method_writes_only_plan_json(tmp_path: Path) -> None:
    room = tmp_path / "l_room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [L_ROOM]}))
    out = tmp_path / "lb"
    (out).mkdir()
    (out / "waypoints.csv").write_text("x,y,time,orient\n")  # an earlier plan's file
    run = run_uvc(["plan", str(room), "--method", "lower-bound", *COARSE, "--lb-min-eps-m", "0.1", "-o", str(out)], out)
    assert run.code == 0, run.err
    doc = load_doc(run)
    s = doc["summary"]
    assert s["is_bound"] is True and s["method"] == "lower-bound" and s["dwell_s"] > 0
    assert doc["parameters"]["lb_min_eps_m"] == 0.1 and doc["parameters"]["lb_eps_m"] == 0.2
    assert sorted(p.name for p in out.iterdir()) == ["plan.json"]
    assert f"{s['dwell_s']:,.0f} s" in run.out and "a bound no plan can beat" in run.out
    # a bound is below the guaranteed plan of the same room
    plan = run_uvc(["plan", str(room), *COARSE, "-o", str(tmp_path / "p")], tmp_path / "p")
    assert plan.code == 0, plan.err
    assert s["dwell_s"] <= load_doc(plan)["summary"]["dwell_s"]


def test_walls_add_wall_constraints(tmp_path: Path) -> None:
    room = tmp_path / "l_room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [L_ROOM]}))
    floor = run_uvc(["plan", str(room), *COARSE, "--no-audit", "-o", str(tmp_path / "f")], tmp_path / "f")
    walls = run_uvc(["plan", str(room), *COARSE, "--no-audit", "--walls", "-o", str(tmp_path / "w")], tmp_path / "w")
    assert floor.code == walls.code == 0, walls.err
    assert load_doc(walls)["parameters"]["walls"] is True and load_doc(floor)["parameters"]["walls"] is False
    assert load_doc(walls)["summary"]["dwell_s"] >= load_doc(floor)["summary"]["dwell_s"] * (1 - 1e-9)
    assert any(line.startswith("walls ") for line in walls.out.splitlines())
    assert not any(line.startswith("walls ") for line in floor.out.splitlines())


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--seed", "1"], "--seed = '1': expected X,Y"),
        (["--seed", "a,b"], "--seed = 'a,b': expected X,Y"),
        (["--start", "1,2,3"], "--start = '1,2,3': expected X,Y"),
        (["--start", "nan,1"], "--start = 'nan,1': coordinates must be finite"),
        (["--end", "1;2"], "--end = '1;2': expected X,Y"),
        (["--eps-m", "-1"], "--eps-m = '-1': must be a positive number"),
        (["--room-eps-m", "abc"], "--room-eps-m = 'abc': expected a number"),
        (["--audit-spacing-m", "inf"], "--audit-spacing-m = 'inf': must be a positive number"),
        (["--lb-min-eps-m", "-0.1"], "--lb-min-eps-m = '-0.1': must be a positive number"),
        (["--robot-radius-m", "0"], "--robot-radius-m = '0': must be a positive number"),
        (["--max-speed-mps", "-0.3"], "--max-speed-mps = '-0.3': must be a positive number"),
        (["--tolerance-m", "x"], "--tolerance-m = 'x': expected a number"),
        (["--method", "magic"], "--method = 'magic': unknown method"),
        (["--simplify", "bogus"], "--simplify = 'bogus': must be one of rectilinear, dp, none"),
        (["--closed", "--end", "1,1"], "--end = '1,1': a closed tour returns to the start"),
        (["--seed", "1,1", "--zone", "z.geojson"], "--seed/--zone: give a seed or a zone, not both"),
        (["--zone", "z.geojson"], "--zone = 'z.geojson': a zone applies to maps"),
        (["--start", "100,100"], "start = [100.0, 100.0]: is not in the reachable region"),
        (["--seed", "100,100"], "seed = (100.0, 100.0): the seed lies outside the room polygon"),
        (["--position-error-m", "-0.1"], "--position-error-m = '-0.1': must be a number >= 0 and below the robot"
                                         " radius (0.4 m)"),
        (["--position-error-m", "0.4"], "--position-error-m = '0.4': must be a number >= 0 and below the robot"),
        (["--position-error-m", "0.3", "--robot-radius-m", "0.3"], "--position-error-m = '0.3': must be a number >= 0"
                                                                   " and below the robot radius (0.3 m)"),
        (["--position-error-m", "nan"], "--position-error-m = 'nan': must be a number >= 0"),
        (["--position-error-m", "abc"], "--position-error-m = 'abc': expected a number"),
    ],
)
def test_bad_values_one_line_exit_3(tmp_path: Path, extra: list[str], needle: str) -> None:
    run = run_uvc(["plan", str(HRI), *extra, "-o", str(tmp_path / "x")])
    assert run.code == ExitCode.INPUT and run.code == 3
    assert needle in error_line(run)


def test_bad_files_one_line_exit_3(tmp_path: Path) -> None:
    missing = run_uvc(["plan", str(tmp_path / "nope.geojson"), "-o", str(tmp_path / "o")])
    assert missing.code == 3 and "nope.geojson: no such file" in error_line(missing)
    broken = tmp_path / "broken.geojson"
    broken.write_text("{not json")
    bad = run_uvc(["plan", str(broken), "-o", str(tmp_path / "o")])
    assert bad.code == 3 and "not valid JSON" in error_line(bad)
    no_map = run_uvc(["plan", str(tmp_path / "nope.yaml"), "-o", str(tmp_path / "o")])
    assert no_map.code == 3 and "nope.yaml" in error_line(no_map)
    no_zone = run_uvc(["plan", str(MAPS / "synthetic" / "l_shape.yaml"), "--zone", str(tmp_path / "z.geojson"),
                       "-o", str(tmp_path / "o")])
    assert no_zone.code == 3 and "z.geojson: no such file" in error_line(no_zone)
    a_file = tmp_path / "file"
    a_file.write_text("")
    not_dir = run_uvc(["plan", str(HRI), "-o", str(a_file)])
    assert not_dir.code == 3 and "-o: exists and is not a directory" in error_line(not_dir)
    assert not_dir.err.count("\n") == 1  # refused before any planning


def test_usage_errors_exit_2(tmp_path: Path) -> None:
    no_out = run_uvc(["plan", str(HRI)])
    assert no_out.code == ExitCode.USAGE and "-o DIR is required" in error_line(no_out)
    both = run_uvc(["plan", str(HRI), "--compare", "--method", "point"])
    assert both.code == ExitCode.USAGE and "give no --method" in error_line(both)


def test_planning_failure_exit_4(tmp_path: Path) -> None:
    small = tmp_path / "closet.geojson"
    small.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]]}))
    run = run_uvc(["plan", str(small), "--robot-radius-m", "0.6", "-o", str(tmp_path / "o")])
    assert run.code == ExitCode.PLANNING and run.code == 4
    assert "nothing is reachable" in error_line(run)
    # reachable = the square 0.6..0.9 m: no point of the 0.5 m stop lattice in it
    off = tmp_path / "off_lattice.geojson"
    ring = [[0.2, 0.2], [1.3, 0.2], [1.3, 1.3], [0.2, 1.3], [0.2, 0.2]]
    off.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    tiny = run_uvc(["plan", str(off), "--eps-m", "0.5", "-o", str(tmp_path / "o")])
    assert tiny.code == 4 and "eps_m = 0.5: no stop-lattice point" in error_line(tiny)


def test_compare_reports_a_failed_method_and_exits_4(tmp_path: Path) -> None:
    off = tmp_path / "off_lattice.geojson"
    ring = [[0.2, 0.2], [1.3, 0.2], [1.3, 1.3], [0.2, 1.3], [0.2, 0.2]]
    off.write_text(json.dumps({"type": "Polygon", "coordinates": [ring]}))
    run = run_uvc(["plan", str(off), "--compare", "--eps-m", "0.5", "--no-audit"])
    assert run.code == 4
    rows = {line.split()[0]: line for line in run.out.splitlines() if line.split()}
    assert rows["naive"].split()[-1] == "-"  # no bound to compare with
    assert "pessimistic: failed: eps_m = 0.5: no stop-lattice point" in run.out
    assert "lower-bound: failed:" in run.out
    assert "no lower bound: the ratio column is empty" in run.out


# ---------------------------------------------------------------- units
def test_parse_values() -> None:
    assert parse_xy("1.5,-2", "--seed") == (1.5, -2.0)
    assert parse_xy(" 3 , 4 ", "--seed") == (3.0, 4.0)
    assert parse_xy(None, "--seed") is None
    assert parse_positive("0.25", "--eps-m") == 0.25
    with pytest.raises(InputError, match=r"^--seed = '1,2,': expected X,Y"):
        parse_xy("1,2,", "--seed")
    with pytest.raises(InputError, match=r"^--eps-m = 'nan': must be a positive number$"):
        parse_positive("nan", "--eps-m")


def test_negative_coordinates_without_equals_sign() -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["plan", "room.geojson", "--start", "-1.5,2", "--end", "-.5,-3", "--seed", "-1e-3,4",
                              "-o", "d"])
    assert (args.start, args.end, args.seed) == ("-1.5,2", "-.5,-3", "-1e-3,4")
    with pytest.raises(SystemExit):  # still an option where an option is meant
        parser.parse_args(["plan", "room.geojson", "--start", "-o", "d"])


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_stage_progress_lines_when_not_a_tty() -> None:
    stream, clock = io.StringIO(), FakeClock()
    p = StageProgress(stream, tty=False, clock=clock)
    p("room", 0.0)
    clock.t += 1.0
    p("room", 1.0)
    clock.t += 2.0
    p("grids", 1.0)  # reported when done: it ran since the room was done
    clock.t += 0.5
    p("lp", 0.2)
    clock.t += 4.0
    p("lp", 0.9)
    clock.t += 1.0
    p("route", 0.0)  # lp last said 90 %: it ran until now
    clock.t += 0.25
    p.close()
    assert stream.getvalue().splitlines() == ["room: 1.00 s", "grids: 2.00 s", "lp: 5.50 s", "route: 0.25 s"]
    p.close()  # idempotent
    assert stream.getvalue().count("\n") == 4


def test_stage_progress_redraws_in_place_on_a_tty() -> None:
    stream, clock = io.StringIO(), FakeClock()
    p = StageProgress(stream, tty=True, clock=clock, width=10, min_interval_s=0.1, prefix="x: ")
    p("doseable", 0.0)
    clock.t += 0.01
    p("doseable", 0.3)  # too soon: not redrawn
    clock.t += 0.2
    p("doseable", 0.5)
    clock.t += 0.3
    p("audit", 0.0)
    clock.t += 1.0
    p.close()
    text = stream.getvalue()
    assert text.count("\n") == 2  # one finished line per stage
    first, second = text.split("\n")[:2]
    frames = first.split("\r")[1:]
    assert frames[0].startswith("x: doseable     [----------]   0%")
    assert frames[1].startswith("x: doseable     [#####-----]  50%")
    assert len(frames) == 3 and frames[2].rstrip().endswith("0.5 s")
    assert second.split("\r")[-1].startswith("x: audit") and second.rstrip().endswith("1.0 s")
    assert not any("30%" in f for f in frames)


def test_progress_on_a_real_pty_uses_carriage_returns(tmp_path: Path) -> None:
    """The command in a subprocess whose stderr is a pty: the bar is redrawn with \\r."""
    code = (
        "import sys, mission.cli as c; c.SUBCOMMAND_MODULES = ('mission.cmd_plan',); "
        "sys.exit(c.main(sys.argv[1:]))"
    )
    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "plan", str(HRI), "--method", "naive", "--audit-spacing-m", "0.05",
         "-o", str(tmp_path / "pty")],
        stdout=subprocess.PIPE, stderr=slave, cwd=REPO, env=env,
    )
    os.close(slave)
    chunks: list[bytes] = []
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed the pty
            break
        if not data:
            break
        chunks.append(data)
    out, _ = proc.communicate(timeout=60)
    os.close(master)
    err = b"".join(chunks).decode()
    assert proc.returncode == 0, err
    assert "\r" in err and "audit" in err and "[" in err
    assert b"claimed coverage" in out



def test_a_cell_that_forces_most_of_the_dwell_is_named_in_the_summary_and_plan_json(tmp_path: Path) -> None:
    room = tmp_path / "slot.geojson"
    shape_ = shapely.union(shapely.box(0, 0, 4, 4), shapely.box(1.9, 4.0, 2.1, 6.5)).buffer(0)
    room.write_text(json.dumps(shapely.geometry.mapping(shape_)))
    out = tmp_path / "slot"
    run = run_uvc(["plan", str(room), "--room-eps-m", "0.05", "--no-audit", *POINT, "-o", str(out)], out)
    assert run.code == 0, run.err
    line = next(x for x in run.out.splitlines() if x.startswith("dearest cell"))
    assert "% of the dwell" in line and "candidate stops" in line
    top = load_doc(run)["summary"]["dearest_cells"][0]
    assert top["y"] > 6.4 and top["dwell_share"] > 0.3
    assert f"({top['x']:.3f}, {top['y']:.3f})" in line
    # The room is open: planned on the coarser lattice and the ring (and a bounded search),
    # and the summary says so.
    assert load_doc(run)["summary"]["open_room"] is True and load_doc(run)["summary"]["search_eps_m"] == 0.05
    assert "open room: stops every 0.4 m and every 0.1 m along the reachable boundary, searched every 0.05 m" in run.out
    # Planned like any other room (--no-open-room): with the search, and without it
    # (lattice stops only, more dwell); each plan says how it was made.
    searched_out, lattice_out = tmp_path / "slot-searched", tmp_path / "slot-lattice"
    searched = run_uvc(
        ["plan", str(room), "--room-eps-m", "0.05", "--no-audit", "--no-open-room", *POINT, "-o", str(searched_out)],
        searched_out,
    )
    lattice = run_uvc(
        ["plan", str(room), "--room-eps-m", "0.05", "--no-audit", "--no-open-room", "--no-search", *POINT,
         "-o", str(lattice_out)],
        lattice_out,
    )
    assert searched.code == 0 and lattice.code == 0, searched.err + lattice.err
    with_search, without = load_doc(searched), load_doc(lattice)
    assert with_search["summary"]["open_room"] is False and with_search["parameters"]["open_room"] is False
    assert with_search["parameters"]["search"] is True and without["parameters"]["search"] is False
    assert with_search["summary"]["search_eps_m"] == 0.05 and without["summary"]["search_eps_m"] is None
    assert "searched every" not in lattice.out
    assert without["summary"]["dwell_s"] > with_search["summary"]["dwell_s"]
