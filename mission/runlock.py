"""One run at a time per run directory: an exclusive ``flock`` on ``RUN_DIR/.lock``.

``uvc run`` (headless or from the console) holds a :class:`RunLock` for the whole run.
A second start while the first one runs gets :class:`RunBusy`, which the command line
turns into one line naming the holder and exit code 75 (``ExitCode.BUSY``, EX_TEMPFAIL:
"try later").

Why ``flock`` and not a pid file: the kernel drops an ``flock`` when the last file
descriptor of the open file description closes, which includes the holder being
SIGKILLed, OOM-killed or losing power. A lock file left behind by a killed run therefore
never blocks the next run; there is no pid to test for staleness and no pid-reuse race.
(Whether the *mission* ended cleanly is the journal's business, not the lock's:
:attr:`RunLock.stale` only reports that the previous holder did not release.)

The file holds the holder's pid, start time, host and command line, written after the
lock is taken (truncate, write, fsync), so a contender can say who is running. Limits:
``flock`` is per host; on NFS it is emulated with POSIX locks or not at all, so keep run
directories on a local file system. The descriptor is opened non-inheritable (Python's
default), so programs the run starts with ``subprocess`` do not keep the lock alive; a
bare ``os.fork()`` child does share it until it exits.

The lock file is never deleted. Deleting it would open this race: run A holds the lock on
inode 1; run B opens ``.lock`` (inode 1) and blocks or retries; A unlinks ``.lock`` and
releases; B now locks inode 1, which no longer has a name, while run C creates a new
``.lock`` (inode 2) and locks that. B and C both believe they hold the lock and both
light the lamp. Keeping one file forever (it is a few bytes) makes every process lock the
same inode. On release the holder empties the file while it still holds the lock, so a
file with content and no lock means the previous holder died without releasing.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import os
import shlex
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import Any

from mission.errors import CliError
from mission.exitcodes import ExitCode

log = logging.getLogger(__name__)

LOCK_NAME = ".lock"
#: Where the robots' locks live unless ``UVC_LOCK_DIR`` or ``robot.lock_dir`` says
#: otherwise: a local, world-writable folder for lock files (Debian's /run/lock is a
#: tmpfs, emptied at boot, which suits files that are never deleted while up).
DEFAULT_LOCK_DIR = Path("/run/lock/uvc")
#: The environment variable that overrides the lock folder (tests use a tmp folder).
LOCK_DIR_ENV = "UVC_LOCK_DIR"
#: Exit code of a start refused because another run holds the lock (EX_TEMPFAIL).
BUSY_EXIT: int = int(ExitCode.BUSY)
#: How long a contender waits for a new holder to finish writing its details.
HOLDER_READ_WAIT_S = 0.5


@dataclass(frozen=True)
class LockHolder:
    """Who holds (or last held) a run lock, as written into the lock file."""

    pid: int | None
    started: str | None  #: ISO 8601 local time with offset
    host: str | None
    command: str | None

    def describe(self) -> str:
        parts = [f"pid {self.pid}" if self.pid is not None else "pid unknown"]
        if self.host:
            parts.append(f"on {self.host}")
        if self.started:
            parts.append(f"since {self.started}")
        if self.command:
            parts.append(f"({self.command})")
        return " ".join(parts)


class RunLockError(CliError):
    """The lock file cannot be created, opened or locked (permissions, no such folder,
    a file system without locks). Exit code 3: the run directory is mission input."""

    def __init__(self, message: str) -> None:
        super().__init__(message, ExitCode.INPUT)


def robot_lock_dir(configured: str | None = None) -> Path:
    """The folder of the robots' locks: ``$UVC_LOCK_DIR``, else ``robot.lock_dir``, else
    :data:`DEFAULT_LOCK_DIR`. Every process that may drive one robot must agree on it
    (the same user, the same host, no diverging overrides)."""
    env = os.environ.get(LOCK_DIR_ENV, "").strip()
    if env:
        return Path(env)
    if configured:
        return Path(configured)
    return DEFAULT_LOCK_DIR


def robot_lock_name(robot_id: str) -> str:
    return f"robot-{robot_id}.lock"


class RunBusy(CliError):
    """Another process holds the run lock of this run directory. ``holder`` has the
    details read from the lock file (fields are ``None`` when it could not be read)."""

    def __init__(self, path: Path, holder: LockHolder) -> None:
        self.path = path
        self.holder = holder
        super().__init__(f"{path}: another run holds the lock: {holder.describe()}", ExitCode.BUSY)


def _parse_holder(text: str) -> LockHolder | None:
    """The holder recorded in the lock file, or ``None`` when empty or not (yet) complete."""
    if not text.strip():
        return None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        return None
    if not isinstance(doc, dict):
        return None
    pid = doc.get("pid")
    started, host, command = doc.get("started"), doc.get("host"), doc.get("command")
    return LockHolder(
        pid=pid if isinstance(pid, int) and not isinstance(pid, bool) else None,
        started=started if isinstance(started, str) else None,
        host=host if isinstance(host, str) else None,
        command=command if isinstance(command, str) else None,
    )


def read_holder(path: Path) -> LockHolder | None:
    """The details in a lock file without locking it (``None`` if missing or empty)."""
    try:
        return _parse_holder(path.read_text(encoding="utf-8", errors="replace"))
    except FileNotFoundError:
        return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, belongs to someone else
        return True
    return True


class RunLock:
    """An exclusive, non-blocking lock on ``RUN_DIR/.lock``; a context manager.

    >>> with RunLock(run_dir):          # raises RunBusy if another run holds it
    ...     run_the_mission()

    ``command`` is recorded in the lock file (default: this process's ``sys.argv``).
    ``stale`` is set after :meth:`acquire` when the file still held a previous holder's
    details, i.e. that run ended without releasing (killed or crashed).
    """

    def __init__(
        self,
        run_dir: str | Path,
        *,
        name: str = LOCK_NAME,
        command: Sequence[str] | None = None,
        what: str = "run lock",
    ) -> None:
        self.what = what
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / name
        self.command = list(sys.argv if command is None else command)
        self.stale: LockHolder | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        """Take the lock or raise :class:`RunBusy` at once (never waits for the holder)."""
        if self._fd is not None:
            raise RuntimeError(f"{self.path}: this RunLock is already held")
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            raise RunLockError(f"{self.path}: cannot open the {self.what}: {err.strerror or err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RunBusy(self.path, self._wait_for_holder()) from None
            raise RunLockError(f"{self.path}: cannot lock: {err.strerror or err}") from err
        try:
            self.stale = _parse_holder(os.pread(fd, 65536, 0).decode("utf-8", errors="replace"))
            self._write_details(fd)
        except OSError as err:
            os.close(fd)  # closing releases the lock
            raise RunLockError(f"{self.path}: cannot write the {self.what}: {err.strerror or err}") from err
        self._fd = fd
        if self.stale is not None:
            log.warning("%s: the previous run (%s) ended without releasing its lock", self.path, self.stale.describe())
        log.info("%s: lock taken by pid %d", self.path, os.getpid())

    def _write_details(self, fd: int) -> None:
        details: dict[str, Any] = {
            "pid": os.getpid(),
            "started": datetime.now().astimezone().isoformat(timespec="seconds"),
            "host": socket.gethostname(),
            "command": shlex.join(self.command),
        }
        data = (json.dumps(details) + "\n").encode("utf-8")
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        os.fsync(fd)

    def _wait_for_holder(self) -> LockHolder:
        """The holder's details. A new holder truncates and rewrites the file just after
        locking, so a contender may see it empty, or still showing a dead run's details;
        retry briefly until the content names a live process (on this host)."""
        deadline = time.monotonic() + HOLDER_READ_WAIT_S
        while True:
            holder = read_holder(self.path)
            if holder is not None and holder.pid is not None:
                if holder.host != socket.gethostname() or _pid_alive(holder.pid):
                    return holder
            if time.monotonic() >= deadline:
                return LockHolder(None, None, None, None)  # the holder has not written its details
            time.sleep(0.02)

    def release(self) -> None:
        """Empty the file (still locked, so no new holder's details are lost), unlock,
        close. Idempotent."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)
        except OSError as err:  # the lock still goes with the close below
            log.warning("%s: cannot empty the %s: %s", self.path, self.what, err)
        finally:
            os.close(fd)
        log.info("%s: lock released", self.path)

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.release()

    def __del__(self) -> None:  # a forgotten lock still goes with the process; close the fd early
        fd = getattr(self, "_fd", None)
        if fd is not None:
            os.close(fd)
