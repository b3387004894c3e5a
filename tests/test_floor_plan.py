"""``uvc plan FLOOR.yaml --rooms FILE -o DIR``: every room of a floor planned in parallel.

A small floor made here (three 3 x 2.5 m rooms in a row joined by doors, and a closet
0.6 m wide that no robot of radius 0.4 m can enter), written as a map_server map with
its rooms file; the real command run in-process (and, for the interrupts, as a
subprocess) on the real process pool and on a real local Ray cluster, at coarse grids."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import mission.cli as cli
import mission.plan_floor as plan_floor
from mission.exitcodes import ExitCode
from mission.plan_floor import FloorProgress, dearest_lines, floor_table
from planning.floorplan import DOSE_RASTER, RoomRow, saved_hash, write_room_folder
from tests.conftest import REPO

RES_M = 0.05
#: Coarse grids, stops as points: each room plans in about a second.
COARSE = ["--eps-m", "0.5", "--room-eps-m", "0.2", "--audit-spacing-m", "0.05", "--position-error-m", "0"]
#: Free rectangles (x0, y0, x1, y1) in map metres; walls 0.15 m between them.
ROOMS_M = {
    "room_a": (0.3, 0.3, 3.3, 2.8),
    "room_b": (3.45, 0.3, 6.45, 2.8),
    "room_c": (6.6, 0.3, 9.6, 2.8),
}
CLOSET_M = (9.75, 0.3, 10.35, 2.8)
DOORS_M = [(3.3, 1.0, 3.45, 2.0), (6.45, 1.0, 6.6, 2.0), (9.6, 1.0, 9.75, 2.0)]
#: The rooms file's zones: each room with half the walls around it.
ZONES_M = {
    "room_a": (0.1, 0.1, 3.375, 3.0),
    "room_b": (3.375, 0.1, 6.525, 3.0),
    "room_c": (6.525, 0.1, 9.675, 3.0),
    "closet": (9.675, 0.1, 10.5, 3.0),
}
WIDTH_M, HEIGHT_M = 10.65, 3.1
PLAN_FILES = ("plan.json", "waypoints.csv", "dose.png", "route.png", DOSE_RASTER)


def write_floor(folder: Path, *, block_m: tuple[float, float, float, float] | None = None) -> Path:
    """The floor as ``floor.pgm`` + ``floor.yaml`` in ``folder`` (``block_m``: an
    occupied box, furniture); returns the YAML's path."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = int(round(HEIGHT_M / RES_M)), int(round(WIDTH_M / RES_M))
    img = np.zeros((h, w), dtype=np.uint8)  # occupied

    def paint(box: tuple[float, float, float, float], value: int) -> None:
        x0, y0, x1, y1 = (int(round(v / RES_M)) for v in box)
        img[h - y1 : h - y0, x0:x1] = value

    for box in [*ROOMS_M.values(), CLOSET_M, *DOORS_M]:
        paint(box, 254)
    if block_m is not None:
        paint(block_m, 0)
    (folder / "floor.pgm").write_bytes(f"P5\n{w} {h}\n255\n".encode("ascii") + img.tobytes())
    yaml = folder / "floor.yaml"
    yaml.write_text("image: floor.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n", encoding="utf-8")
    return yaml


def write_rooms(path: Path, labels: list[str]) -> Path:
    features = []
    for label in labels:
        x0, y0, x1, y1 = ZONES_M[label]
        ring = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
        features.append({"type": "Feature", "properties": {"label": label},
                         "geometry": {"type": "Polygon", "coordinates": [ring]}})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}), encoding="utf-8")
    return path


@dataclass
class Run:
    code: int
    out: str
    err: str
    #: every (label, stage, fraction) the workers reported, as the progress display got them
    events: list[tuple[str, str, float]] = field(default_factory=list)


def run_uvc(argv: list[str]) -> Run:
    """``uvc ARGV`` in-process; the floor progress display's events recorded (the real
    display, given the workers' news through the real queue)."""
    stdout, stderr = io.StringIO(), io.StringIO()
    events: list[tuple[str, str, float]] = []

    class Recording(plan_floor.FloorProgress):
        def progress(self, label: str, stage: str, fraction: float) -> None:
            events.append((label, stage, fraction))
            super().progress(label, stage, fraction)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "SUBCOMMAND_MODULES", ("mission.cmd_plan",))
        mp.setattr(plan_floor, "FloorProgress", Recording)
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            code = cli.main(argv)
    return Run(int(code), stdout.getvalue(), stderr.getvalue(), events)


def assert_progress_of_every_room(run: Run, labels: list[str]) -> None:
    """Each room's worker reported its stages through the queue, from the room to the
    written files."""
    for label in labels:
        stages = [stage for lab, stage, _ in run.events if lab == label]
        assert stages[0] == "room" and stages[-1] == "write", (label, stages)
        assert {"route", "audit"} <= set(stages), (label, stages)
        assert (label, "write", 1.0) in run.events


def table_rows(out: str) -> dict[str, list[str]]:
    """The floor table's rows by room (and ``total``), split on blanks."""
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("room ") and "audited %" in line)
    rows: dict[str, list[str]] = {}
    for line in lines[start + 1 :]:
        parts = line.split()
        rows[parts[0]] = parts
        if parts[0] == "total":
            break
    return rows


def plan_doc(folder: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((folder / "plan.json").read_text())
    return doc


def error_line(run: Run) -> str:
    errors = [line for line in run.err.splitlines() if line.startswith("uvc:")]
    assert len(errors) == 1, run.err
    assert run.err.endswith(errors[0] + "\n"), run.err
    return errors[0]


@dataclass
class Floor:
    map_yaml: Path
    rooms: Path
    out: Path
    run: Run


@pytest.fixture(scope="module")
def floor(tmp_path_factory: pytest.TempPathFactory) -> Floor:
    """The three rooms planned on a pool of two workers."""
    base = tmp_path_factory.mktemp("floor")
    map_yaml = write_floor(base / "map")
    rooms = write_rooms(base / "rooms.geojson", ["room_a", "room_b", "room_c"])
    out = base / "plan"
    run = run_uvc(["plan", str(map_yaml), "--rooms", str(rooms), *COARSE, "--jobs", "2", "-o", str(out)])
    assert run.code == 0, run.err
    return Floor(map_yaml, rooms, out, run)


# ---------------------------------------------------------------- files and table
def test_every_room_gets_its_files_and_the_floor_its_summary(floor: Floor) -> None:
    for label in ROOMS_M:
        folder = floor.out / label
        for name in PLAN_FILES:
            assert (folder / name).is_file() and (folder / name).stat().st_size > 0, (label, name)
        doc = plan_doc(folder)
        assert doc["summary"]["stops"] > 0 and doc["summary"]["audited_coverage_pct"] > 99.0
        # each room is its own zone's free cells: about 3 x 2.5 m (and half the doors)
        assert 7.4 < doc["summary"]["room_area_m2"] < 7.8, label
    assert not [p.name for p in floor.out.iterdir() if p.name.startswith(".")]  # no partial folder left
    summary = json.loads((floor.out / "floor.json").read_text())
    assert summary["format"] == "uvc-floor/1"
    assert [r["label"] for r in summary["rooms"]] == list(ROOMS_M)
    assert all(r["status"] == "planned" for r in summary["rooms"])
    for r in summary["rooms"]:
        doc = plan_doc(floor.out / r["label"])
        assert r["plan_hash"] == doc["plan_hash"] and r["dwell_s"] == doc["summary"]["dwell_s"]
    total = summary["total"]
    assert total["planned"] == 3 and total["failed"] == 0
    assert total["dwell_s"] == pytest.approx(sum(r["dwell_s"] for r in summary["rooms"]))
    picture = cv2.imread(str(floor.out / "floor.png"))
    assert picture is not None and picture.shape[1] > 200
    assert_progress_of_every_room(floor.run, list(ROOMS_M))


def test_floor_png_shows_each_rooms_dose(floor: Floor) -> None:
    """Each room's middle has the dose colours (not the map's greys); the wall below it
    stays grey. The picture is the whole map (the rooms' bounds and 1 m, clipped to the
    map), the colour bar under it."""
    picture = cv2.imread(str(floor.out / "floor.png"))
    assert picture is not None
    grey = (np.abs(picture.astype(int) - picture.mean(axis=2, keepdims=True)) < 8).all(axis=2)
    px_per_m = picture.shape[1] / WIDTH_M
    assert picture.shape[0] - 56 == pytest.approx(HEIGHT_M * px_per_m, abs=1)

    def at(x: float, y: float) -> tuple[int, int]:
        return int(round((HEIGHT_M - y) * px_per_m)), int(round(x * px_per_m))

    for x0, y0, x1, y1 in ROOMS_M.values():
        r, c = at(0.5 * (x0 + x1), 0.5 * (y0 + y1))
        assert grey[r - 8 : r + 8, c - 20 : c + 20].mean() < 0.5, (x0, y0)
        r, c = at(0.5 * (x0 + x1), 0.12)  # the outer wall
        assert grey[r - 2 : r + 2, c - 20 : c + 20].all(), (x0, y0)


def test_table_has_a_row_per_room_and_a_total(floor: Floor) -> None:
    rows = table_rows(floor.run.out)
    assert list(rows) == [*ROOMS_M, "total"]
    for label in ROOMS_M:
        doc = plan_doc(floor.out / label)
        r = rows[label]
        assert float(r[1]) == pytest.approx(doc["summary"]["room_area_m2"], abs=0.01)
        assert int(r[2]) == doc["summary"]["stops"]
        assert float(r[3].replace(",", "")) == pytest.approx(doc["summary"]["dwell_s"], abs=0.5)
        assert r[-1] == "planned"
    assert rows["total"][-6:] == ["3", "planned,", "0", "cached,", "0", "failed"]
    # not a tty: one line per finished room on stderr, no bars
    done = [line for line in floor.run.err.splitlines() if line.startswith("room_")]
    assert sorted(line.split(":")[0] for line in done) == sorted(ROOMS_M)
    assert "[" not in floor.run.err


def test_floor_plan_equals_each_room_planned_alone(floor: Floor, tmp_path: Path) -> None:
    label = "room_b"
    out = tmp_path / "alone"
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), "--room", label, *COARSE,
                   "-o", str(out)])
    assert run.code == 0, run.err
    alone, in_floor = plan_doc(out), plan_doc(floor.out / label)
    assert alone["plan_hash"] == in_floor["plan_hash"]
    assert alone["summary"]["dwell_s"] == in_floor["summary"]["dwell_s"]
    assert alone["waypoints"] == in_floor["waypoints"]


def test_one_room_of_the_rooms_file_by_a_seed(floor: Floor, tmp_path: Path) -> None:
    """``--rooms F --seed X,Y``: the room holding the seed, the same plan as by its label."""
    out = tmp_path / "seed"
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), "--seed", "8.0,1.5", *COARSE,
                   "-o", str(out)])
    assert run.code == 0, run.err
    assert plan_doc(out)["plan_hash"] == plan_doc(floor.out / "room_c")["plan_hash"]
    assert not (out / "floor.json").exists()


# ---------------------------------------------------------------- the cache
def test_replanning_plans_only_the_room_whose_map_changed(floor: Floor, tmp_path: Path) -> None:
    out = tmp_path / "plan"
    shutil.copytree(floor.out, out)
    before = {label: plan_doc(out / label)["plan_hash"] for label in ROOMS_M}
    again = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE, "-o", str(out)])
    assert again.code == 0, again.err
    assert [r[-1] for k, r in table_rows(again.out).items() if k != "total"] == ["cached"] * 3
    assert {label: plan_doc(out / label)["plan_hash"] for label in ROOMS_M} == before

    # a table in room_b: its map changed, the other rooms' did not
    changed = write_floor(tmp_path / "map2", block_m=(4.5, 1.2, 5.0, 1.7))
    third = run_uvc(["plan", str(changed), "--rooms", str(floor.rooms), *COARSE, "-o", str(out)])
    assert third.code == 0, third.err
    status = {k: r[-1] for k, r in table_rows(third.out).items() if k != "total"}
    assert status == {"room_a": "cached", "room_b": "planned", "room_c": "cached"}
    after = {label: plan_doc(out / label)["plan_hash"] for label in ROOMS_M}
    assert after["room_b"] != before["room_b"]
    assert after["room_a"] == before["room_a"] and after["room_c"] == before["room_c"]
    assert plan_doc(out / "room_b")["summary"]["room_area_m2"] < plan_doc(floor.out / "room_b")["summary"][
        "room_area_m2"] - 0.2  # the table's 0.25 m^2 is no floor any more
    summary = json.loads((out / "floor.json").read_text())
    assert [r["status"] for r in summary["rooms"]] == ["cached", "planned", "cached"]


def test_a_changed_setting_replans_every_room(floor: Floor, tmp_path: Path) -> None:
    out = tmp_path / "plan"
    shutil.copytree(floor.out, out)
    coarser = [*COARSE[:-1], "0.05"]  # position error 0.05 m instead of 0
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *coarser, "-o", str(out)])
    assert run.code == 0, run.err
    assert [r[-1] for k, r in table_rows(run.out).items() if k != "total"] == ["planned"] * 3


def test_an_incomplete_room_folder_is_planned_again(floor: Floor, tmp_path: Path) -> None:
    out = tmp_path / "plan"
    shutil.copytree(floor.out, out)
    (out / "room_c" / DOSE_RASTER).unlink()
    assert saved_hash(out / "room_c") is None and saved_hash(out / "room_a") is not None
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE, "-o", str(out)])
    assert run.code == 0, run.err
    status = {k: r[-1] for k, r in table_rows(run.out).items() if k != "total"}
    assert status == {"room_a": "cached", "room_b": "cached", "room_c": "planned"}


def test_an_unaudited_floor_is_planned_drawn_and_cached(floor: Floor, tmp_path: Path) -> None:
    """``--no-audit``: no dose raster (nor dose.png); the picture still has every room, and
    a second run finds every room cached."""
    out = tmp_path / "plan"
    argv = ["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE, "--no-audit", "-o", str(out)]
    first = run_uvc(argv)
    assert first.code == 0, first.err
    assert not (out / "room_a" / DOSE_RASTER).exists() and not (out / "room_a" / "dose.png").exists()
    assert cv2.imread(str(out / "floor.png")) is not None
    rows = table_rows(first.out)
    assert rows["room_a"][5] == "-" and rows["room_a"][-1] == "planned"  # no audited coverage
    second = run_uvc(argv)
    assert second.code == 0, second.err
    assert [r[-1] for k, r in table_rows(second.out).items() if k != "total"] == ["cached"] * 3


# ---------------------------------------------------------------- failures and bad input
def test_a_failing_room_is_a_row_and_the_others_are_planned(floor: Floor, tmp_path: Path) -> None:
    rooms = write_rooms(tmp_path / "rooms.geojson", ["room_a", "closet"])
    out = tmp_path / "plan"
    (out / "closet").mkdir(parents=True)
    (out / "closet" / "plan.json").write_text("{}")  # a stale folder: removed
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(rooms), *COARSE, "-o", str(out)])
    assert run.code == ExitCode.PLANNING, run.err
    rows = table_rows(run.out)
    assert rows["room_a"][-1] == "planned"
    closet = " ".join(rows["closet"])
    assert "failed:" in closet and "reachable" in closet, closet
    assert (out / "room_a" / "plan.json").is_file() and not (out / "closet").exists()
    summary = json.loads((out / "floor.json").read_text())
    assert [r["status"] for r in summary["rooms"]] == ["planned", "failed"]
    assert summary["rooms"][1]["error"] and summary["total"]["failed"] == 1
    assert cv2.imread(str(out / "floor.png")) is not None
    assert any(line.startswith("closet: failed") for line in run.err.splitlines())


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (["--rooms", "nowhere.geojson"], "nowhere.geojson"),
        (["--jobs", "0"], "--jobs = '0': must be at least 1"),
        (["--start", "1,1"], "--start/--end: each room of a floor starts at its own default point"),
        (["--ray", "127.0.0.1:1"], "--ray = '127.0.0.1:1': no Ray cluster answers there"),
        (["--ray", "nohost"], "--ray = 'nohost': expected local, auto, HOST:PORT"),
    ],
)
def test_bad_input_is_one_line_and_exit_3(floor: Floor, tmp_path: Path, extra: list[str], expected: str) -> None:
    argv = ["plan", str(floor.map_yaml), *COARSE, "-o", str(tmp_path / "o")]
    if "--rooms" not in extra:
        argv += ["--rooms", str(floor.rooms)]
    run = run_uvc([*argv, *extra])
    assert run.code == ExitCode.INPUT, run.err
    assert expected in error_line(run)
    assert not (tmp_path / "o" / "room_a").exists()


def test_a_label_that_is_no_folder_name_is_refused(floor: Floor, tmp_path: Path) -> None:
    rooms = tmp_path / "rooms.geojson"
    doc = json.loads(floor.rooms.read_text())
    doc["features"][0]["properties"]["label"] = "../escape"
    rooms.write_text(json.dumps(doc))
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(rooms), *COARSE, "-o", str(tmp_path / "o")])
    assert run.code == ExitCode.INPUT
    assert f"{rooms}: label = '../escape': a room label names its folder" in error_line(run)


def test_jobs_and_ray_need_the_floor_form(floor: Floor, tmp_path: Path) -> None:
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), "--room", "room_a", "--jobs", "2",
                   *COARSE, "-o", str(tmp_path / "o")])
    assert run.code == ExitCode.USAGE
    assert "--jobs and --ray plan every room of a floor" in error_line(run)


# ---------------------------------------------------------------- Ray
def test_ray_plans_the_same_floor_as_the_pool(floor: Floor, tmp_path: Path) -> None:
    """``--ray local``: a real local Ray cluster of 2 CPUs started by the command (its
    start-up and its workers' imports take most of this test's 15-20 s): the same plans,
    float for float, as the pool's. The command runs as a process of its own: a Ray
    cluster started in this process would make it a process-group leader with Ray's
    reaper in its group (a SIGTERM to the group once took an xdist worker down)."""
    out = tmp_path / "ray"
    done = subprocess.run(
        [sys.executable, "-m", "mission.cli", "plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE,
         "--ray", "local", "--jobs", "2", "-o", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=300, start_new_session=True,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    assert done.returncode == 0, done.stderr
    assert "on a ray (local)" in done.stdout
    for label in ROOMS_M:
        by_ray, by_pool = plan_doc(out / label), plan_doc(floor.out / label)
        assert by_ray["plan_hash"] == by_pool["plan_hash"], label
        assert by_ray["summary"]["stops"] == by_pool["summary"]["stops"]
        assert by_ray["summary"]["dwell_s"] == by_pool["summary"]["dwell_s"]
        assert by_ray["waypoints"] == by_pool["waypoints"]
    assert [r[-1] for k, r in table_rows(done.stdout).items() if k != "total"] == ["planned"] * 3


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


#: where `ray start` notes the address of the cluster it started last (what ray.init joins
#: when given no address)
RAY_CURRENT_CLUSTER = Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"


@pytest.fixture
def ray_head() -> Iterator[str]:
    """A Ray cluster as an operator starts one on a machine of the site: ``ray start
    --head`` (2 CPUs, in the foreground with ``--block``, so that its processes are known:
    they are stopped at the end; ``ray stop`` would stop every cluster of this user); yields
    its address ``127.0.0.1:PORT``. The note of the last cluster started is put back as it was."""
    port, agent_port = _free_port(), _free_port()  # (no Ray client server: ray[client] is not installed)
    note = RAY_CURRENT_CLUSTER.read_bytes() if RAY_CURRENT_CLUSTER.exists() else None
    head = subprocess.Popen(
        [str(Path(sys.executable).with_name("ray")), "start", "--head", f"--port={port}", "--num-cpus=2",
         f"--dashboard-agent-listen-port={agent_port}",
         "--include-dashboard=false", "--disable-usage-stats", "--block"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    lines: list[str] = []
    up = threading.Event()

    def read() -> None:
        assert head.stdout is not None
        for line in head.stdout:
            lines.append(line)
            if "Ray runtime started" in line:
                up.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert up.wait(90), "ray start --head did not come up:\n" + "".join(lines[-20:])
        yield f"127.0.0.1:{port}"
    finally:
        # as `ray stop --force` does, for this cluster's processes only (SIGINT to `ray start
        # --block` took 30 s to end it once a client had used it; its GCS server and agents
        # outlive a SIGTERM by more than 10 s)
        cluster = _descendants(head.pid) | {head.pid}
        with contextlib.suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGKILL)  # its session: also what was reparented away
        for pid in cluster:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        left = _all_gone(cluster, 10)
        head.wait(10)
        if note is None:
            RAY_CURRENT_CLUSTER.unlink(missing_ok=True)
        else:
            RAY_CURRENT_CLUSTER.write_bytes(note)
        assert not left, "the ray start cluster outlived SIGKILL"


def test_ray_joins_a_cluster_started_with_ray_start_by_its_address(floor: Floor, ray_head: str,
                                                                   tmp_path: Path) -> None:
    """``--ray HOST:PORT`` joins a running cluster (not a local one of its own), plans every
    room there, the same plans as the pool's, every room's progress through the Ray queue,
    and leaves the cluster running. In this process: joining starts no Ray process here."""
    out = tmp_path / "ray"
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE, "--ray", ray_head,
                   "-o", str(out)])
    assert run.code == 0, run.err
    assert f"on a ray ({ray_head})" in run.out
    for label in ROOMS_M:
        by_ray, by_pool = plan_doc(out / label), plan_doc(floor.out / label)
        assert by_ray["plan_hash"] == by_pool["plan_hash"], label
        assert by_ray["waypoints"] == by_pool["waypoints"], label
    assert_progress_of_every_room(run, list(ROOMS_M))
    import ray

    assert not ray.is_initialized()  # the command let go of the cluster it joined
    # ... and the cluster is still there for the next client
    ray.init(address=ray_head, log_to_driver=False)
    try:
        assert ray.cluster_resources().get("CPU") == 2.0
    finally:
        ray.shutdown()


RAY_INTERRUPTS = ["SIGINT to the process group (Ctrl-C)", "SIGTERM to the command",
                  "SIGTERM to the command while Ray starts"]


@pytest.mark.parametrize("how", RAY_INTERRUPTS)
def test_an_interrupt_stops_a_ray_floor_plan_cleanly(floor: Floor, tmp_path: Path, how: str) -> None:
    """``--ray local``, stopped while two Ray tasks plan rooms (fine grids), or while the
    cluster it starts comes up (its GCS server running, ``ray.init`` not returned: Ray's
    own SIGTERM handler is in place then): exit 130 within seconds, the tasks cancelled and
    the cluster the command started gone with every one of its processes, no partial room
    folder and no floor summary."""
    out = tmp_path / "plan"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "plan", str(floor.map_yaml), "--rooms", str(floor.rooms),
         "--eps-m", "0.2", "--room-eps-m", "0.05", "--ray", "local", "--jobs", "2", "-o", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
    )
    starting = how.endswith("while Ray starts")
    seen: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        ready: set[int] = set()
        while time.monotonic() < deadline and len(ready) < (1 if starting else 2):
            time.sleep(0.05 if starting else 0.2)
            seen |= _descendants(proc.pid)
            ready = {p for p in seen if _alive(p) and ("gcs_server" if starting else "_ray_job") in _cmdline(p)}
            assert proc.poll() is None, proc.communicate()[1]
        assert ready, "Ray never got there: " + ", ".join(sorted({_cmdline(p)[:40] for p in seen}))
        if not starting:
            time.sleep(1.5)  # into the rooms' solves
        seen |= _descendants(proc.pid)
        assert proc.poll() is None
        err, took = _interrupt(proc, how, 60)
    finally:
        _kill_if_running(proc)
        left = _all_gone(seen, 15)
        for pid in left:  # whatever the verdict, nothing is left burning the machine's CPUs
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    assert not left, "Ray processes left running: " + "; ".join(str(p) for p in left)
    _assert_stopped_cleanly(proc, err, took, 20, out)


def test_without_ray_the_ray_form_says_to_install_the_cluster_extra(floor: Floor, tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("ray", "ray.util", "ray.util.queue"):
        monkeypatch.setitem(sys.modules, name, None)  # import ray raises ImportError, as when not installed
    run = run_uvc(["plan", str(floor.map_yaml), "--rooms", str(floor.rooms), *COARSE, "--ray", "local",
                   "-o", str(tmp_path / "o")])
    assert run.code == ExitCode.INPUT
    assert "--ray = 'local': Ray is not installed: pip install 'uvc-mission[cluster]'" in error_line(run)


# ---------------------------------------------------------------- interrupts
def _descendants(pid: int) -> set[int]:
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            for tid in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{tid}/children") as fh:
                    kids = {int(c) for c in fh.read().split()}
                    todo.extend(kids - out)
                    out |= kids
        except OSError:
            continue
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ")[1][0] != "Z"
    except OSError:
        return False


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _all_gone(pids: set[int], within_s: float) -> set[int]:
    """The processes of ``pids`` still alive after up to ``within_s`` seconds."""
    deadline = time.monotonic() + within_s
    alive = {p for p in pids if _alive(p)}
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = {p for p in alive if _alive(p)}
    return alive


def _interrupt(proc: subprocess.Popen[str], how: str, timeout_s: float) -> tuple[str, float]:
    """The signal ``how`` names (SIGINT to the process group, as Ctrl-C sends it; else
    SIGTERM to the command); returns the command's stderr and the seconds it took to end."""
    t0 = time.monotonic()
    if how.startswith("SIGINT"):
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=timeout_s)
    return err, time.monotonic() - t0


def _kill_if_running(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _assert_stopped_cleanly(proc: subprocess.Popen[str], err: str, took_s: float, limit_s: float, out: Path) -> None:
    """Exit 130 with the interrupt's one line, within ``limit_s``; no floor summary, no
    partial folder, and every room folder left a whole plan."""
    assert proc.returncode == ExitCode.INTERRUPTED, err
    assert err.splitlines()[-1].startswith("uvc: interrupted by SIG"), err
    assert took_s < limit_s, took_s
    leftovers = [p.name for p in out.iterdir()] if out.exists() else []
    assert "floor.json" not in leftovers  # the floor is not planned: no summary claims it
    assert not [n for n in leftovers if n.startswith(".")], leftovers
    for name in leftovers:  # a room finished before the signal is whole
        if (out / name).is_dir():
            assert saved_hash(out / name) is not None, name


@pytest.mark.parametrize("how", ["SIGINT to the process group (Ctrl-C)", "SIGTERM to the command"])
def test_an_interrupt_stops_the_floor_plan_cleanly(floor: Floor, tmp_path: Path, how: str) -> None:
    """While both workers plan (fine grids: tens of seconds a room), the signal ends the
    command with 130 within seconds, its workers gone and no partial room folder."""
    out = tmp_path / "plan"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "plan", str(floor.map_yaml), "--rooms", str(floor.rooms),
         "--eps-m", "0.2", "--room-eps-m", "0.05", "--jobs", "2", "-o", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 30
        workers: set[int] = set()
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.2)
            workers = {p for p in _descendants(proc.pid) if _alive(p)}
        assert len(workers) >= 2, "the pool's workers never started"
        time.sleep(1.5)  # into the rooms' solves
        assert proc.poll() is None
        err, took = _interrupt(proc, how, 20)
    finally:
        _kill_if_running(proc)
    _assert_stopped_cleanly(proc, err, took, 10, out)
    assert not _all_gone(workers, 0.5), "workers left running"


def test_a_room_folder_is_replaced_whole(tmp_path: Path) -> None:
    (tmp_path / "room_a").mkdir()
    (tmp_path / "room_a" / "old.txt").write_text("old")
    write_room_folder(tmp_path, "room_a", {"plan.json": b"{}", DOSE_RASTER: b"x"})
    assert sorted(p.name for p in (tmp_path / "room_a").iterdir()) == [DOSE_RASTER, "plan.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["room_a"]


# ---------------------------------------------------------------- progress display
def test_progress_on_a_tty_draws_a_bar_per_running_room() -> None:
    stream = io.StringIO()
    now = [0.0]
    progress = FloorProgress(stream, tty=True, min_interval_s=0.0, clock=lambda: now[0])
    progress.start(["room_a", "room_b"])
    progress.progress("room_a", "pessimistic", 0.5)
    now[0] = 2.0
    progress.progress("room_b", "room", 0.0)
    text = stream.getvalue()
    assert "room_a       pessimistic [##########----------]  50%     2.0 s" in text
    assert "0/2 rooms done" in text
    progress.done(RoomRow("room_a", "planned", "h", 7.5, stops=12, dwell_s=345.0, job_s=3.25))
    progress.close()
    text = stream.getvalue()
    assert "room_a: planned in 3.2 s (12 stops, 345 s dwell)\n" in text
    assert "1/2 rooms done" in text
    assert "\x1b[" in text  # redrawn in place
    assert text.endswith("\x1b[J")  # closed: the block cleared, the finished lines stay


def test_progress_off_a_tty_is_one_line_per_room() -> None:
    stream = io.StringIO()
    progress = FloorProgress(stream, tty=False)
    progress.start(["room_a", "closet"])
    progress.progress("room_a", "pessimistic", 0.5)
    progress.done(RoomRow("room_a", "cached", "h", 7.5, stops=12, dwell_s=1345.0))
    progress.done(RoomRow("closet", "failed", None, float("nan"), error="nothing reachable", job_s=0.5))
    progress.close()
    assert stream.getvalue() == ("room_a: cached (12 stops, 1,345 s dwell)\n"
                                 "closet: failed after 0.5 s: nothing reachable\n")


def test_floor_table_totals_weight_coverage_by_area() -> None:
    rows = [RoomRow("a", "planned", "h", 10.0, stops=3, dwell_s=100.0, coverage_pct=100.0,
                    audited_coverage_pct=99.0, solve_s=1.0),
            RoomRow("b", "cached", "h", 30.0, stops=5, dwell_s=300.0, coverage_pct=100.0,
                    audited_coverage_pct=95.0, solve_s=2.0),
            RoomRow("c", "failed", None, float("nan"), error="boom")]
    lines = floor_table(rows)
    assert lines[-1].split() == ["total", "40.00", "8", "400", "100.00", "96.00", "3.0", "1", "planned,", "1",
                                 "cached,", "1", "failed"]
    assert lines[3].split()[-2:] == ["failed:", "boom"] and lines[3].split()[1] == "-"


def test_the_cells_that_make_the_floor_s_dwell_are_named_under_the_table() -> None:
    """A room's dearest cell is named when it carries at least a tenth of the whole floor's
    dwell; the others are not."""
    def cell(dwell_s: float, x: float) -> dict[str, Any]:
        return {"x": x, "y": 2.0, "kind": "floor", "area_m2": 0.005, "dwell_share": 0.5, "dwell_s": dwell_s,
                "stops_seeing": 15, "candidate_stops": 1484}

    rows = [RoomRow("corridor", "planned", "h", 200.0, stops=300, dwell_s=1_000_000.0, dearest=cell(600_000.0, 23.8)),
            RoomRow("office", "cached", "h", 30.0, stops=50, dwell_s=20_000.0, dearest=cell(9_000.0, 1.0)),
            RoomRow("closet", "failed", None, float("nan"), error="nothing reachable")]
    lines = dearest_lines(rows)
    assert len(lines) == 1
    assert lines[0].startswith("dearest cell: corridor (23.80, 2.00), 50.0 cm^2: 59 % of the floor's dwell")
    assert "15 of 1484 candidate stops" in lines[0] and "--max-cell-dwell-s" in lines[0]
    assert dearest_lines(rows[1:]) == ["dearest cell: office (1.00, 2.00), 50.0 cm^2: 45 % of the floor's dwell"
                                       " (9,000 s by the LP duals); dosed whole from 15 of 1484 candidate stops"
                                       " (--max-cell-dwell-s S leaves such cells out of the plan, reported)"]
