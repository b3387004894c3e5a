"""RunLock: one run per run directory, across real processes; a SIGKILLed holder never blocks."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from mission.errors import CliError
from mission.exitcodes import ExitCode
from mission.runlock import BUSY_EXIT, LOCK_NAME, LockHolder, RunBusy, RunLock, RunLockError, read_holder

from .conftest import REPO

#: A process that takes the lock, says so, and holds it until its stdin closes.
HOLDER = """
import subprocess, sys
sys.path.insert(0, sys.argv[2])
from mission.runlock import RunLock
lock = RunLock(sys.argv[1], command=["uvc", "run", "holder-test.toml", "--headless"])
lock.acquire()
if len(sys.argv) > 3:  # also start a long-lived grandchild, to check it does not inherit the lock
    child = subprocess.Popen(["sleep", "30"], close_fds=False)  # only O_CLOEXEC protects the lock
    print(child.pid, flush=True)
print("locked", flush=True)
sys.stdin.readline()
lock.release()
print("released", flush=True)
"""

#: Takes the flock by hand and writes its details only after a delay (or never).
SLOW_WRITER = """
import fcntl, json, os, socket, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.ftruncate(fd, 0)
print("locked", flush=True)
delay = float(sys.argv[2])
if delay >= 0:
    time.sleep(delay)
    os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                              "started": "now", "command": "slow"}).encode(), 0)
sys.stdin.readline()
"""


class Procs:
    def __init__(self) -> None:
        self.started: list[subprocess.Popen[str]] = []
        self.pids: list[int] = []

    def spawn(self, code: str, *args: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [sys.executable, "-c", code, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=REPO
        )
        self.started.append(proc)
        return proc


@pytest.fixture
def procs() -> Iterator[Procs]:
    p = Procs()
    yield p
    for proc in p.started:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                stream.close()
    for pid in p.pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _expect(proc: subprocess.Popen[str], line: str) -> None:
    assert proc.stdout is not None
    got = proc.stdout.readline().strip()
    assert got == line, f"child said {got!r} (exit {proc.poll()})"


def test_lock_file_holds_details_and_is_emptied_not_deleted(tmp_path: Path) -> None:
    run_dir = tmp_path / "runs" / "m"
    lock = RunLock(run_dir, command=["uvc", "run", "a b.toml"])
    with lock:
        assert lock.held
        doc = json.loads((run_dir / LOCK_NAME).read_text())
        assert doc["pid"] == os.getpid()
        assert doc["host"] == socket.gethostname()
        assert doc["command"] == "uvc run 'a b.toml'"
        assert "T" in doc["started"]
        inode = (run_dir / LOCK_NAME).stat().st_ino
    assert not lock.held
    assert (run_dir / LOCK_NAME).exists(), "the lock file must never be deleted"
    assert (run_dir / LOCK_NAME).stat().st_ino == inode
    assert (run_dir / LOCK_NAME).read_text() == ""
    assert lock.stale is None
    lock.release()  # idempotent
    with RunLock(run_dir) as again:  # re-lockable, same inode
        assert again.stale is None
        assert (run_dir / LOCK_NAME).stat().st_ino == inode


def test_second_process_gets_run_busy_naming_the_holder(tmp_path: Path, procs: Procs) -> None:
    holder = procs.spawn(HOLDER, str(tmp_path), str(REPO))
    _expect(holder, "locked")
    with pytest.raises(RunBusy) as info:
        RunLock(tmp_path).acquire()
    err = info.value
    assert err.holder.pid == holder.pid
    assert err.holder.host == socket.gethostname()
    assert err.holder.command == "uvc run holder-test.toml --headless"
    assert err.code == ExitCode.BUSY == BUSY_EXIT == 75
    assert isinstance(err, CliError)  # so `uvc` prints one line and exits 75
    text = str(err)
    assert "\n" not in text
    assert f"pid {holder.pid}" in text and str(tmp_path / LOCK_NAME) in text
    # The holder lets go; now we get it.
    assert holder.stdin is not None
    holder.stdin.write("\n")
    holder.stdin.flush()
    _expect(holder, "released")
    with RunLock(tmp_path) as lock:
        assert lock.stale is None  # released cleanly


def test_sigkilled_holder_does_not_block_and_is_reported_stale(tmp_path: Path, procs: Procs) -> None:
    holder = procs.spawn(HOLDER, str(tmp_path), str(REPO))
    _expect(holder, "locked")
    with pytest.raises(RunBusy):
        RunLock(tmp_path).acquire()
    holder.send_signal(signal.SIGKILL)
    assert holder.wait(timeout=10) == -signal.SIGKILL
    left = read_holder(tmp_path / LOCK_NAME)
    assert left is not None
    assert left == LockHolder(holder.pid, left.started, socket.gethostname(), "uvc run holder-test.toml --headless")
    with RunLock(tmp_path) as lock:
        assert lock.stale is not None and lock.stale.pid == holder.pid
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_programs_started_by_the_holder_do_not_keep_the_lock(tmp_path: Path, procs: Procs) -> None:
    holder = procs.spawn(HOLDER, str(tmp_path), str(REPO), "with-grandchild")
    assert holder.stdout is not None
    grandchild = int(holder.stdout.readline())
    procs.pids.append(grandchild)
    _expect(holder, "locked")
    holder.kill()
    holder.wait(timeout=10)
    os.kill(grandchild, 0)  # still running, yet the lock is free
    with RunLock(tmp_path) as lock:
        assert lock.held


def test_same_process_second_lock_is_busy_too(tmp_path: Path) -> None:
    with RunLock(tmp_path):
        with pytest.raises(RunBusy) as info:
            RunLock(tmp_path).acquire()
        assert info.value.holder.pid == os.getpid()


def test_contender_waits_for_a_new_holder_to_write_its_details(tmp_path: Path, procs: Procs) -> None:
    slow = procs.spawn(SLOW_WRITER, str(tmp_path / LOCK_NAME), "0.15")
    _expect(slow, "locked")
    with pytest.raises(RunBusy) as info:
        RunLock(tmp_path).acquire()
    assert info.value.holder.pid == slow.pid


def test_holder_that_never_writes_is_reported_unknown(tmp_path: Path, procs: Procs) -> None:
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 999999999, "host": socket.gethostname()}))
    silent = procs.spawn(SLOW_WRITER, str(tmp_path / LOCK_NAME), "-1")
    _expect(silent, "locked")
    t0 = time.monotonic()
    with pytest.raises(RunBusy) as info:
        RunLock(tmp_path).acquire()
    assert time.monotonic() - t0 < 2.0
    assert info.value.holder == LockHolder(None, None, None, None)
    assert "pid unknown" in str(info.value)


def test_stale_details_of_a_dead_pid_are_not_reported_as_the_holder(tmp_path: Path, procs: Procs) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": dead_pid, "host": socket.gethostname()}))
    # Lock held by a process that kept the old content (a holder that has not rewritten it yet).
    keeper = procs.spawn(
        "import fcntl, os, sys\nfd = os.open(sys.argv[1], os.O_RDWR)\nfcntl.flock(fd, fcntl.LOCK_EX)\n"
        "print('locked', flush=True)\nsys.stdin.readline()\n",
        str(tmp_path / LOCK_NAME),
    )
    _expect(keeper, "locked")
    with pytest.raises(RunBusy) as info:
        RunLock(tmp_path).acquire()
    assert info.value.holder.pid is None, "a dead pid must not be named as the holder"


def test_run_dir_that_cannot_be_created_is_one_line_input_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(RunLockError) as info:
        RunLock(blocker / "run").acquire()
    assert info.value.code == ExitCode.INPUT
    assert str(blocker / "run" / LOCK_NAME) in str(info.value) and "\n" not in str(info.value)


def test_acquiring_a_held_instance_twice_is_a_programming_error(tmp_path: Path) -> None:
    with RunLock(tmp_path) as lock:
        with pytest.raises(RuntimeError):
            lock.acquire()


def test_garbage_in_lock_file_is_overwritten(tmp_path: Path) -> None:
    (tmp_path / LOCK_NAME).write_bytes(b"\xff\xfe not json")
    with RunLock(tmp_path) as lock:
        assert lock.stale is None
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
