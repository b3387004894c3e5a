"""Unattended nights, start-up (issue 13, items 2, 6 and two of 11): a start that fails
before any dose (a driver that cannot be opened, a bad driver table, an unreadable
lamp-hours file) leaves the run directory startable for the next plain ``uvc run`` (the
cron line has no ``--resume``); every refusal names the command that gets past it; a run
nobody can confirm is refused at once instead of waiting in silence; the start-pose error
names the mission file.

Runs on a 3 x 2 m room built from ``sim_fixtures/missions/test_room.toml`` (a whole dry
run takes a few seconds); real-driver starts use the serial drivers on ports that do not
exist, as an unplugged USB cable leaves them.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import pty
import select
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from mission.cli import main
from mission.exitcodes import ExitCode
from mission.journal import Journal, recover
from trees.progress import MissionProgress, StopProgress

from .conftest import FIXTURES, REPO

BASE = FIXTURES / "missions" / "test_room.toml"

REAL_DRIVERS = """
[drivers.lamp]
kind = "numato"
url = "{port}"
relay = 0
[drivers.safety]
kind = "numato"
url = "{port}"
door_closed_gpio = 0
motion_gpio = 1
estop_gpio = 2
[drivers.drive]
kind = "roboteq"
url = "{port}-drive"
wheel_base_m = 0.42
wheel_diameter_m = 0.2
counts_per_rev = 4096
gear_ratio = 15.0
"""


def tiny_mission(folder: Path, *, drivers: str | None = None, replace: dict[str, str] | None = None) -> Path:
    """A mission on a 3 x 2 m room (the test room's settings); ``drivers`` replaces the
    sim driver tables, ``replace`` edits the text."""
    folder.mkdir(parents=True, exist_ok=True)
    room = folder / "room.geojson"
    room.write_text(json.dumps({"type": "Polygon", "coordinates": [[[0, 0], [3, 0], [3, 2], [0, 2], [0, 0]]]}))
    text = BASE.read_text().replace('"../maps/test_room.geojson"', json.dumps(str(room)))
    text = text.replace('name = "test_room"', 'name = "tiny"').replace('"../../out/runs/{name}"', '"runs/{name}"')
    if drivers is not None:
        text = text[: text.index("[drivers.drive]")] + drivers
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def run(mission: Path, run_dir: Path, *extra: str, dry_run: bool = True, headless: bool = True) -> int:
    argv = ["run", str(mission), *(["--dry-run"] if dry_run else []), *(["--headless"] if headless else []),
            "-o", str(run_dir), *extra]
    return main(argv)


def journal(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(t) for t in (run_dir / "journal.jsonl").read_text().splitlines() if t.strip()]


def report(run_dir: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((run_dir / "report.json").read_text())
    return doc


def commands_in(text: str) -> list[list[str]]:
    """The backquoted ``uvc run ...`` commands of a message, split as a shell would."""
    parts = text.split("`")
    return [shlex.split(p) for p in parts[1::2] if p.startswith("uvc run ")]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The tiny mission, and a run directory holding its plan (planned once)."""
    folder = tmp_path_factory.mktemp("tiny")
    mission = tiny_mission(folder)
    planned = folder / "planned"
    assert run(mission, planned) == ExitCode.OK
    return mission, planned / "plan"


@pytest.fixture
def run_dir(tmp_path: Path, tiny: tuple[Path, Path]) -> Path:
    out = tmp_path / "run"
    out.mkdir()
    shutil.copytree(tiny[1], out / "plan")
    return out


def _assert_never_lit(run_dir: Path) -> None:
    names = [e["event"] for e in journal(run_dir)]
    assert "lamp_on" not in names and "credit" not in names


# ------------------------------------------------- item 2: a failed start blocks nothing
def test_driver_that_cannot_be_opened_leaves_the_run_directory_startable(
    tmp_path: Path, run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    real = tiny_mission(tmp_path / "real", drivers=REAL_DRIVERS.format(port=tmp_path / "unplugged"))
    assert run(real, run_dir, dry_run=False) == ExitCode.DRIVER
    err = capsys.readouterr().err
    assert "unplugged" in err and "Traceback" not in err
    _assert_never_lit(run_dir)
    ev = journal(run_dir)
    ended = next(e for e in ev if e["event"] == "run_ended")
    assert "cannot open" in ended["error"]
    assert ev[-1]["event"] == "journal_closed"
    # the same night again (the cable still out): the same error, not "ended uncleanly"
    assert run(real, run_dir, dry_run=False) == ExitCode.DRIVER
    assert "uncleanly" not in capsys.readouterr().err
    # the cable is back (here: the dry run's sim drivers): the plain cron command runs
    assert run(tiny_mission(tmp_path / "back"), run_dir) == ExitCode.OK
    out = capsys.readouterr()
    assert "outcome: complete" in out.out
    rep = report(run_dir)
    assert rep["resumed"] == 0 and rep["delivered_dwell_s"] == pytest.approx(rep["planned_dwell_s"])
    # the failed starts are archived, not deleted
    assert len(list((run_dir / "history").iterdir())) == 2
    log = (run_dir / "run.log").read_text()
    assert "ended before any dose was delivered" in log and "cannot open" in log


def test_driver_config_error_leaves_the_run_directory_startable(
    tmp_path: Path, run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    drivers = REAL_DRIVERS.format(port=tmp_path / "port").replace("relay = 0", "relay = 0\nrelay_count = 99", 1)
    bad = tiny_mission(tmp_path / "bad", drivers=drivers)
    assert run(bad, run_dir, dry_run=False) == ExitCode.INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("uvc: error: ") and "drivers.lamp.relay_count" in err and str(bad) in err
    _assert_never_lit(run_dir)
    failed = [e for e in journal(run_dir) if e["event"] == "start_failed"]
    assert len(failed) == 1 and "relay_count" in failed[0]["error"]
    assert journal(run_dir)[-1] == {**journal(run_dir)[-1], "event": "journal_closed", "clean": False}
    assert run(tiny_mission(tmp_path / "fixed"), run_dir) == ExitCode.OK


def test_unreadable_lamp_hours_leaves_the_run_directory_startable(
    tiny: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    counter = run_dir / "lamp_hours.sim.json"
    counter.write_text("{not json")
    assert run(tiny[0], run_dir) == ExitCode.INPUT
    err = capsys.readouterr().err
    assert str(counter) in err and "lamp_hours" in err and len(err.strip().splitlines()) == 1
    assert counter.read_text() == "{not json"  # never "fixed" silently
    _assert_never_lit(run_dir)
    counter.write_text(json.dumps({"lamp_hours": 12.5}))
    assert run(tiny[0], run_dir) == ExitCode.OK
    assert json.loads(counter.read_text())["lamp_hours"] > 12.5


# ------------------------------------------------------ every refusal names its remedy
def _unclean_run_with_dose(run_dir: Path, delivered_s: float = 10.0) -> float:
    """Leave ``run_dir`` as a run that ended uncleanly in its first dwell leaves it (the
    run's own journal and state file, ``delivered_s`` credited at the first stop)."""
    plan = json.loads((run_dir / "plan" / "plan.json").read_text())
    order = plan["route"]["order"]
    stops = [StopProgress(index=k, x_m=plan["waypoints"][i]["x"], y_m=plan["waypoints"][i]["y"],
                          planned_s=plan["waypoints"][i]["dwell_s"]) for k, i in enumerate(order)]
    progress = MissionProgress(run_id="killed-1", plan_hash=plan["plan_hash"], stops=stops)
    j = Journal(run_dir)
    j.attach(progress)
    progress.event("run_started", t_s=0.0, dry_run=True, resumed=0, plan_source="cache", pid=1)
    progress.record_pose(0, 40.0, stops[0].x_m, stops[0].y_m, 0.0, "lamp_on")
    progress.credit(0, delivered_s, 40.0 + delivered_s, durable=True)
    j.close(clean=False)
    return sum(s.planned_s for s in stops)


def test_refusal_after_an_unclean_end_names_the_commands_and_they_work(
    tmp_path: Path, tiny: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # without the unattended resume policy (under it the plain run resumes: tests/test_nights_cron.py)
    refuse = tiny_mission(tmp_path / "refuse", replace={'unattended_resume = "resume"': 'unattended_resume = "refuse"'})
    planned = _unclean_run_with_dose(run_dir)
    assert run(refuse, run_dir) == ExitCode.REFUSED
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "10 s of" in err
    assert f'safety.unattended_resume = "resume" in {refuse}' in err
    cmds = commands_in(err)
    assert [c[-1] for c in cmds] == ["--resume", "--ack-unclean"]
    resume = cmds[0]
    assert resume[:3] == ["uvc", "run", str(refuse)] and resume[resume.index("-o") + 1] == str(run_dir)
    # headless, a resume needs the policy: the attended one is named (tests/test_nights_cron.py types it)
    assert "--headless" not in resume and "--headless" in cmds[1]
    # the mission with the policy: its headless --resume continues the run
    assert run(tiny[0], run_dir, "--resume") == ExitCode.OK
    rep = report(run_dir)
    assert rep["resumed"] == 1 and rep["delivered_dwell_s"] == pytest.approx(planned)
    # nothing left to resume: the refusal names the plain command, and that runs
    assert run(tiny[0], run_dir, "--resume") == ExitCode.REFUSED
    err = capsys.readouterr().err
    (plain,) = commands_in(err)
    assert "--resume" not in plain and "nothing to resume" in err
    assert main(plain[1:]) == ExitCode.OK


def test_headless_refusal_names_the_key_and_the_attended_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = tiny_mission(tmp_path / "m", replace={"unattended = true": "unattended = false"})
    assert run(mission, tmp_path / "run") == ExitCode.REFUSED
    err = capsys.readouterr().err
    assert "safety.unattended = true" in err and str(mission) in err
    (attended,) = commands_in(err)
    assert "--headless" not in attended and str(tmp_path / "run") in attended
    assert not (tmp_path / "run" / "journal.jsonl").exists()


def test_time_window_refusal_names_the_command_and_the_keys(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    now = dt.datetime.now()
    a, b = ((now + dt.timedelta(hours=h)).strftime("%H:%M") for h in (2, 3))
    mission = tiny_mission(tmp_path / "m")
    mission.write_text(mission.read_text() + f'\n[schedule]\nnot_before = "{a}"\nnot_after = "{b}"\n')
    assert run(mission, tmp_path / "run") == ExitCode.REFUSED
    err = capsys.readouterr().err.strip()
    assert f"opens at {a}" in err and "schedule.not_before" in err and str(mission) in err
    (cmd,) = commands_in(err)
    assert cmd[:3] == ["uvc", "run", str(mission)] and "--headless" in cmd
    assert not (tmp_path / "run" / "journal.jsonl").exists()


def test_start_pose_error_names_the_mission_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = tiny_mission(tmp_path / "m", replace={"pose = [1.0, 1.0, 0.0]": "pose = [9.0, 9.0, 0.0]"})
    assert run(mission, tmp_path / "run") == ExitCode.INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uvc: error: {mission}: start.pose = [9.0, 9.0, 0.0]: ")
    assert "not in the reachable region" in err and len(err.splitlines()) == 1


# ------------------------------------------------------------ item 6: no silent waits
def test_no_terminal_and_not_headless_refuses_at_once(
    tiny: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    with open(os.devnull, encoding="utf-8") as devnull:  # as cron, or `</dev/null`
        monkeypatch.setattr(sys, "stdin", devnull)
        t0 = time.monotonic()
        assert run(tiny[0], run_dir, headless=False) == ExitCode.REFUSED
        assert time.monotonic() - t0 < 5.0
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no terminal" in err and "safety.unattended = true" in err
        (headless,) = commands_in(err)
        assert "--headless" in headless and "--resume" not in headless
        assert not (run_dir / "journal.jsonl").exists()
        # a resume nobody can confirm: refused at once, the dose owed kept for later
        _unclean_run_with_dose(run_dir)
        before = (run_dir / "state.json").read_text()
        assert run(tiny[0], run_dir, "--resume", headless=False) == ExitCode.REFUSED
        err = capsys.readouterr().err
        assert 'safety.unattended_resume = "resume"' in err
        (headless,) = commands_in(err)
        assert headless[-1] == "--resume" and "--headless" in headless
        assert (run_dir / "state.json").read_text() == before
    # the command it names resumes the run (the test room's policy allows it)
    assert main(headless[1:]) == ExitCode.OK
    assert report(run_dir)["resumed"] == 1


def test_terminal_closed_while_waiting_for_confirmation_stops_and_refuses(run_dir: Path,
                                                                          tiny: tuple[Path, Path]) -> None:
    """An attended run on a real terminal (a pty) whose terminal goes away while the
    mission waits for the operator: it stops at once (lamp never on) and says why."""
    master, slave = pty.openpty()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", "run", str(tiny[0]), "--dry-run", "--speed", "20", "-o", str(run_dir)],
        stdin=slave, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=REPO,
    )
    os.close(slave)
    try:
        assert proc.stdout is not None
        seen = b""
        end = time.monotonic() + 120.0
        while b"Type 'yes'" not in seen:  # the prompt: the mission awaits the operator
            assert time.monotonic() < end and proc.poll() is None, seen
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            if ready:
                seen += os.read(proc.stdout.fileno(), 4096)
        os.close(master)  # the terminal goes away
        master = -1
        code = proc.wait(timeout=30)
    finally:
        if master >= 0:
            os.close(master)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert code == ExitCode.REFUSED, err
    assert "stdin closed" in err and "--resume" in err and "Traceback" not in err
    _assert_never_lit(run_dir)
    assert journal(run_dir)[-1]["event"] == "journal_closed"
    # nothing was delivered: the next plain run starts afresh
    rec = recover(run_dir)
    assert rec is not None and rec.progress is not None and rec.progress.delivered_total_s == 0
