"""Issue 13, item 9: one robot, one run.

A run holds a lock per robot (``[robot] id``, default the mission name) in the lock
folder (``UVC_LOCK_DIR``; this test session's own, see conftest), across run
directories; serial ports are opened exclusively, so a second process gets a one-line
error naming the port. Real ``uvc`` subprocesses, a real pty for the serial port.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial

from drivers.clock import SimClock
from drivers.errors import DriverDisconnected
from drivers.protocols.serialport import PortClient, PortSettings, SerialPort
from mission.config import load_config
from mission.errors import ConfigError
from mission.exitcodes import ExitCode

from .nights_rig import (
    copy_plan,
    credited,
    env,
    spawn,
    stop,
    uvc,
    wait_for,
    write_mission,
)


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test room planned once (its cached plan is copied into each run directory)."""
    folder = tmp_path_factory.mktemp("locks_plan")
    mission = write_mission(folder / "m.toml")
    done = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(folder / "run"))
    assert done.returncode == 0, done.stderr
    return folder / "run" / "plan"


def test_a_second_run_of_the_robot_in_another_run_directory_is_busy(tmp_path: Path, planned: Path,
                                                                    robot_lock_dir: Path) -> None:
    mission = write_mission(tmp_path / "m.toml")
    run_a = copy_plan(planned, tmp_path / "A")
    run_b = copy_plan(planned, tmp_path / "B")
    proc = spawn("run", str(mission), "--dry-run", "--headless", "--speed", "40", "-o", str(run_a))
    try:
        wait_for(lambda: credited(run_a, 1.0), what="run A dosing")
        second = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(run_b), timeout_s=120)
        assert second.returncode == ExitCode.BUSY, second.stderr
        lines = second.stderr.strip().splitlines()
        assert len(lines) == 1, second.stderr
        assert "robot test_room is busy" in lines[0] and f"pid {proc.pid}" in lines[0], lines[0]
        assert str(robot_lock_dir / "robot-test_room.lock") in lines[0]
        # run B never started: nothing journalled there, its directory stays startable
        assert not (run_b / "journal.jsonl").exists()
        # the lock file names its holder while A runs
        holder = json.loads((robot_lock_dir / "robot-test_room.lock").read_text())
        assert holder["pid"] == proc.pid and str(run_a) in holder["command"]
        proc.terminate()
        assert proc.wait(timeout=30) == ExitCode.INTERRUPTED
    finally:
        stop(proc)
    # A released the robot: B runs now
    again = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(run_b))
    assert again.returncode == ExitCode.OK, again.stderr
    assert (robot_lock_dir / "robot-test_room.lock").read_text() == ""  # released, emptied


def test_the_robot_id_not_the_mission_names_the_lock(tmp_path: Path, planned: Path) -> None:
    """Two missions (different names) on one robot id exclude each other; another
    robot id runs beside them."""
    ward_a = write_mission(tmp_path / "a.toml", {"mission": {"name": "ward_a"}, "robot": {"id": "bot-7"}})
    ward_b = write_mission(tmp_path / "b.toml", {"mission": {"name": "ward_b"}, "robot": {"id": "bot-7"}})
    other = write_mission(tmp_path / "c.toml", {"mission": {"name": "ward_c"}, "robot": {"id": "bot-8"}})
    run_a = copy_plan(planned, tmp_path / "A")
    proc = spawn("run", str(ward_a), "--dry-run", "--headless", "--speed", "40", "-o", str(run_a))
    try:
        wait_for(lambda: credited(run_a, 1.0), what="ward A dosing")
        busy = uvc("run", str(ward_b), "--dry-run", "--headless", "-o", str(copy_plan(planned, tmp_path / "B")),
                   timeout_s=120)
        assert busy.returncode == ExitCode.BUSY and "robot bot-7 is busy" in busy.stderr, busy.stderr
        free = uvc("run", str(other), "--dry-run", "--headless", "-o", str(copy_plan(planned, tmp_path / "C")))
        assert free.returncode == ExitCode.OK, free.stderr
        assert proc.poll() is None  # A went on meanwhile
        proc.terminate()
        assert proc.wait(timeout=30) == ExitCode.INTERRUPTED
    finally:
        stop(proc)


def test_lock_folder_from_the_environment_then_the_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mission.runlock import DEFAULT_LOCK_DIR, LOCK_DIR_ENV, robot_lock_dir

    monkeypatch.delenv(LOCK_DIR_ENV, raising=False)
    assert robot_lock_dir(None) == DEFAULT_LOCK_DIR
    cfg = load_config(write_mission(tmp_path / "m.toml", {"robot": {"lock_dir": "locks"}}))
    assert cfg.robot.lock_dir == str(tmp_path / "locks")
    assert robot_lock_dir(cfg.robot.lock_dir) == tmp_path / "locks"
    monkeypatch.setenv(LOCK_DIR_ENV, str(tmp_path / "env"))
    assert robot_lock_dir(cfg.robot.lock_dir) == tmp_path / "env"
    assert load_config(write_mission(tmp_path / "n.toml", {"mission": {"name": "Ward 3 (east)"}})).robot_id \
        == "Ward_3_east"


def test_an_unwritable_lock_folder_is_a_one_line_input_error(tmp_path: Path, planned: Path) -> None:
    from mission.runlock import LOCK_DIR_ENV

    blocker = tmp_path / "not_a_folder"
    blocker.write_text("x")
    mission = write_mission(tmp_path / "m.toml")
    done = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(copy_plan(planned, tmp_path / "R")),
               timeout_s=120, env={**env(), LOCK_DIR_ENV: str(blocker / "locks")})
    assert done.returncode == ExitCode.INPUT, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "lock of robot test_room" in lines[0] and LOCK_DIR_ENV in lines[0], done.stderr


@pytest.mark.parametrize("bad", ["", "a b", "../x", "-x", "x" * 65])
def test_a_bad_robot_id_is_refused_on_one_line(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigError, match=r"robot\.id = .*1-64 letters"):
        load_config(write_mission(tmp_path / "m.toml", {"robot": {"id": bad}}))


# -------------------------------------------------------------------- serial ports
@pytest.fixture
def pty_path() -> Iterator[str]:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    yield path
    os.close(slave)
    os.close(master)


def _numato_lamp(tmp_path: Path, url: str) -> Path:
    path = tmp_path / "drivers.toml"
    path.write_text(f'[drivers.lamp]\nkind = "numato"\nurl = "{url}"\nrelay = 0\n')
    return path


def test_a_serial_port_is_opened_exclusively(tmp_path: Path, pty_path: str) -> None:
    """While this process holds the port, ``uvc drivers check`` in another process is
    told, on one line naming the port once, that it is in use."""
    held = SerialPort(pty_path, SimClock(), PortSettings())
    client = PortClient(held)  # a driver's handle; acquire() only registers it
    held.acquire(client)
    try:
        done = uvc("drivers", "check", str(_numato_lamp(tmp_path, pty_path)), timeout_s=60)
        assert done.returncode == ExitCode.DRIVER, done.stdout + done.stderr
        line = next(ln for ln in done.stdout.splitlines() if ln.startswith("lamp"))
        assert "in use by another process" in line, line
        assert line.count(pty_path) == 1, line
        # and a second opener in this process is refused the same way
        with pytest.raises(DriverDisconnected, match="in use by another process"):
            second = SerialPort(pty_path, SimClock(), PortSettings())
            second.acquire(PortClient(second))
    finally:
        held.release(client)
    # released: it opens again
    again = serial.serial_for_url(pty_path, exclusive=True)
    again.close()


def test_a_missing_serial_device_names_its_path_once(tmp_path: Path) -> None:
    url = str(tmp_path / "ttyUSB-not-there")
    done = uvc("drivers", "check", str(_numato_lamp(tmp_path, url)), timeout_s=60)
    assert done.returncode == ExitCode.DRIVER
    line = next(ln for ln in done.stdout.splitlines() if ln.startswith("lamp"))
    assert line.count(url) == 1, line
    assert re.search(r"cannot open: No such file or directory\)$", line), line
