"""Issue 13, item 10 (absurd grids; ``--dry-run`` checks ``[drivers]``) and the two
messages of item 11 this branch takes (the serial path once: test_nights_locks.py; a
sim config run without ``--dry-run``).

The grids' memory is estimated before anything is allocated and refused over the cap
(``--max-grid-mib`` / ``planner.max_grid_mib``, default a quarter of the machine's
memory) with one line naming the spacing, the estimate and the cap. The subprocesses
run under an address-space limit, so that code which does allocate first fails fast
instead of eating the machine (``--room-eps-m 1e-6`` was killed by the kernel at 21 GB).
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from mission.exitcodes import ExitCode

from .conftest import MAPS
from .nights_rig import uvc, write_mission
from .shapes import as_region

ROOM = MAPS / "test_room.geojson"
#: Address-space cap of the planning subprocesses (bytes).
AS_LIMIT = 3 * 1024**3


def _limited() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("uvc:")]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.parametrize(
    ("option", "what"),
    [("--eps-m", "candidate stops"), ("--room-eps-m", "room cells")],
)
def test_an_absurd_spacing_is_refused_with_the_memory_it_would_take(tmp_path: Path, option: str, what: str) -> None:
    t0 = time.monotonic()
    done = uvc("plan", str(ROOM), option, "1e-6", "-o", str(tmp_path / "p"), timeout_s=120, preexec_fn=_limited)
    assert done.returncode == ExitCode.INPUT, done.stderr[-2000:]
    line = _one_line(done.stderr)
    assert f"{option} = 1e-06: the {what} grid would have" in line, line
    assert "PiB of memory" in line or "TiB of memory" in line, line
    assert "more than the cap of" in line and "(--max-grid-mib)" in line, line
    assert time.monotonic() - t0 < 60
    assert not (tmp_path / "p" / "plan.json").exists()


def test_the_cap_is_an_option_and_names_the_estimate(tmp_path: Path) -> None:
    done = uvc("plan", str(ROOM), "--room-eps-m", "0.01", "--max-grid-mib", "10", "-o", str(tmp_path / "p"),
               timeout_s=120, preexec_fn=_limited)
    assert done.returncode == ExitCode.INPUT, done.stderr[-2000:]
    line = _one_line(done.stderr)
    # the test room's bounding box (6 x 4 m) at 0.01 m: 601 x 401 squares, ~200 bytes each
    assert "--room-eps-m = 0.01: the room cells grid would have 2.41e+05 points (601 x 401)" in line, line
    assert "about 46 MiB of memory, more than the cap of 10 MiB (--max-grid-mib)" in line, line
    bad = uvc("plan", str(ROOM), "--max-grid-mib", "-3", "-o", str(tmp_path / "q"), timeout_s=120)
    assert bad.returncode == ExitCode.INPUT and "--max-grid-mib = '-3': must be a positive number" in bad.stderr


def test_a_mission_config_names_its_file_and_keys(tmp_path: Path) -> None:
    mission = write_mission(tmp_path / "m.toml", {"planner": {"room_eps_m": 1e-6}})
    done = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(tmp_path / "run"), timeout_s=120,
               preexec_fn=_limited)
    assert done.returncode == ExitCode.INPUT, done.stderr[-2000:]
    line = _one_line(done.stderr)
    assert line.startswith(f"uvc: error: {mission}: planner.room_eps_m = 1e-06: the room cells grid would have"), line
    assert "(planner.max_grid_mib)" in line
    capped = write_mission(tmp_path / "c.toml", {"planner": {"max_grid_mib": 0.25}})
    done = uvc("run", str(capped), "--dry-run", "--headless", "-o", str(tmp_path / "run2"), timeout_s=120)
    assert done.returncode == ExitCode.INPUT, done.stderr[-2000:]
    line = _one_line(done.stderr)
    assert "planner.room_eps_m = 0.1: the room cells grid would have" in line and "cap of 256 KiB" in line, line


def test_the_grid_estimate_bounds_the_grids_built() -> None:
    """The estimate counts at least every lattice square and point the builders make."""
    from planning.dose import grids
    from planning.dose.planner import PlanSettings, check_grids

    room = as_region(shapely.box(0.0, 0.0, 6.0, 4.0).difference(shapely.box(2.0, 1.5, 2.6, 2.1)))
    reach = as_region(room.buffer(-0.4))
    for spacing in (0.5, 0.1, 0.05):
        cells = grids.room_cells(room, spacing)
        est = grids.estimate_grid("room cells", "room_eps_m", room.bounds, spacing, grids.ROOM_SQUARE_BYTES)
        squares = cells.n_full + len(np.unique(cells.piece_ij, axis=0))
        assert squares <= est.points <= 2 * squares + 4 * (est.nx + est.ny)
        pts = grids.stop_points(reach, spacing)
        est = grids.estimate_grid("stops", "eps_m", reach.bounds, spacing, grids.STOP_POINT_BYTES, pad=2)
        assert est.points >= len(pts)
    check_grids(room, reach, PlanSettings(eps_m=0.2, room_eps_m=0.025))  # the defaults fit
    # the search lattice (eps_m / 4) is the largest: it is refused under the setting the user gave
    with pytest.raises(grids.GridTooLarge, match=r"^eps_m = 1\.0: the stop search \(eps_m / 4\) grid"):
        check_grids(room, reach, PlanSettings(eps_m=1.0, room_eps_m=2.0, max_grid_mib=0.0055))


# ----------------------------------------------------------------- driver tables
def test_a_dry_run_checks_the_driver_tables_before_planning(tmp_path: Path) -> None:
    unknown = write_mission(tmp_path / "m.toml", {"drivers.beacon": {"kind": "simm"}})
    t0 = time.monotonic()
    done = uvc("run", str(unknown), "--dry-run", "--headless", "-o", str(tmp_path / "run"), timeout_s=120)
    assert done.returncode == ExitCode.INPUT, done.stdout + done.stderr
    line = _one_line(done.stderr)
    assert "drivers.beacon.kind = 'simm': unknown beacon driver (known: numato, sim)" in line, line
    assert not (tmp_path / "run" / "plan").exists()  # refused before planning
    assert time.monotonic() - t0 < 60
    bad_setting = write_mission(tmp_path / "n.toml", {"drivers.lamp": {"kind": "numato", "url": "/dev/null",
                                                                          "relay": "zero"}})
    done = uvc("run", str(bad_setting), "--dry-run", "--headless", "-o", str(tmp_path / "run2"), timeout_s=120)
    assert done.returncode == ExitCode.INPUT, done.stdout + done.stderr
    assert "drivers.lamp.relay = 'zero'" in _one_line(done.stderr)
    role = write_mission(tmp_path / "r.toml", {"drivers.horn": {"kind": "sim"}})
    done = uvc("run", str(role), "--dry-run", "--headless", "-o", str(tmp_path / "run3"), timeout_s=120)
    assert done.returncode == ExitCode.INPUT and "drivers.horn: unknown driver role" in _one_line(done.stderr)


def test_a_sim_config_without_dry_run_says_what_to_do(tmp_path: Path) -> None:
    mission = write_mission(tmp_path / "m.toml")
    done = uvc("run", str(mission), "--headless", "-o", str(tmp_path / "run"), timeout_s=300)
    assert done.returncode == ExitCode.INPUT, done.stdout + done.stderr
    line = _one_line(done.stderr)
    assert "drivers.lamp.kind = 'sim'" in line or "drivers.drive.kind = 'sim'" in line, line
    assert "runs only in a dry run (uvc run --dry-run" in line and "configure its real driver" in line, line
    assert "shared[" not in line and "SimWorld" not in line, line
