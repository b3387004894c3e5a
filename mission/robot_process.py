"""A robot's mission in its own process, and the server's proxy of it.

``uvc serve`` answers for several robots at once; each robot's mission runs in a child
process of its own (:mod:`multiprocessing`), so that what is process-wide in a mission
stays the robot's: the py_trees blackboard (one mission's hazards are never another's),
the root logger (the run's ``run.log`` holds exactly its own lines), the signal handlers
:meth:`mission.runner.Mission.run` installs, and a crash. The processes are forked by
``multiprocessing``'s fork server (:data:`START_METHOD`), itself a fresh interpreter that
imported the mission's modules and nothing else: nothing of the server's threads, locks
or sockets is inherited (as a ``fork`` of the server would), and a start costs no import
time (as a ``spawn`` would). The messages are the snapshot dataclasses of
:mod:`mission.snapshot`, pickled over a :func:`multiprocessing.Pipe` as they are.

The child (:func:`child_main`) prepares the mission (:meth:`Mission.prepare`: the
robot's lock, the time window, the unattended policy, the previous run, the plan, the
drivers) and says ``prepared`` with the static view, or ``failed`` with the error's type
and text; it then waits for ``run`` or ``cancel``. Running, it publishes snapshots at
``publish_hz`` (the server keeps the last one: a status request never waits on the
child), forwards its WARNING+ log lines, takes the operator's commands, and reports the
result (outcome, exit code, report) at the end. Its journal and report are written to
the run directory as by any run; the server's event stream reads the journal file.

Lamp safety across the boundary. The child's mission switches the lamp on only through
its tree, as any run. A ``shutdown`` from the server (it stops) ends the loop at once
(:meth:`Mission.request_stop`: lamp off, motors stopped, journalled as an interruption).
If the server process goes away (the pipe reaches end of file, or the parent pid
changes) the child stops its mission the same way within :data:`PARENT_POLL_S`, the
cause ``uvc serve (pid N) is gone``: the run is resumable by the journal's rules. If the
child dies, the server's proxy sees the pipe's end of file and reports an error outcome;
the run lock and robot lock were ``flock`` s of the dead process, released by the kernel.

:class:`ProcessMission` is the server's side, with the interface of
:class:`mission.threaded.ThreadedMission` the agent uses (``static``, ``latest()``,
``send()``, ``start()``, ``finished()``, ``result``, ``error``, ``shutdown()``).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from mission.exitcodes import ExitCode
from mission.runner import RunResult
from mission.snapshot import MissionSnapshot, MissionStatic

__all__ = ["ChildFailed", "MissionSpec", "ProcessMission", "child_main"]

log = logging.getLogger(__name__)

#: How often the child looks whether its server is still there (s).
PARENT_POLL_S = 0.2
#: How long :meth:`ProcessMission.shutdown` waits for the child to end its run, before
#: SIGTERM (the child's mission handler: lamp off) and then SIGKILL (s).
SHUTDOWN_WAIT_S = 15.0
#: How the robots' processes start. ``forkserver``: a fork server process, started once
#: (:func:`warm`) from a fresh interpreter that imported :data:`PRELOAD` and nothing else
#: (it never runs a mission, never opens a socket), forks each robot's process; a start
#: then takes no import time (about 2 s on this machine's 2 cores), which keeps a
#: ``start_activity`` within the adapter's 5 s. The fresh state of ``spawn`` without its
#: cost.
START_METHOD = "forkserver"
#: What the fork server imports before it forks a robot's process.
PRELOAD = ["mission.runner", "mission.threaded", "mission.config", "mission.robot_process"]
#: The format of the child's ``run.log`` lines (as ``uvc run`` writes them).
RUN_LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


@dataclass(frozen=True)
class MissionSpec:
    """What the child needs to build the robot's mission (plain data, pickled to it)."""

    robot: str
    room: str
    cmd_id: int
    mission_file: str
    run_dir: str
    dry_run: bool
    speed: float | None
    scenario: str | None
    parent_pid: int
    #: the server's environment and working directory when the mission starts (a fork
    #: server's children would otherwise have those of the fork server's start)
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ))
    cwd: str = field(default_factory=os.getcwd)
    publish_hz: float = 10.0
    #: send a ``tick`` message (wall time, lamp commanded on) after every tick (benchmarks)
    tick_probe: bool = False


class ChildFailed(Exception):
    """The child could not prepare the mission: ``kind`` is the error's type name."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(f"{kind}: {text}")
        self.kind = kind
        self.text = text


def _context() -> Any:
    ctx = multiprocessing.get_context(START_METHOD)
    if START_METHOD == "forkserver":
        ctx.set_forkserver_preload(PRELOAD)
    return ctx


def _ready() -> None:
    """The process :func:`warm` forks: it does nothing."""


def warm() -> None:
    """Start the fork server now and wait until it imported :data:`PRELOAD` (a first
    process forked from it ends), so that a ``start_activity`` does not wait for it, and
    a server stopped right after it listens is not held up by its imports (``uvc serve``
    calls it before it listens)."""
    if START_METHOD == "forkserver":
        proc = _context().Process(target=_ready, name="uvc-forkserver-ready")
        proc.start()
        proc.join()


# ------------------------------------------------------------------------- child side
class _Outbox:
    """The child's end of the pipe, written by a thread of its own: the mission loop, the
    log handler and the reader hand it messages and return at once, so the mission never
    waits on the server (a server too busy to read, or stopped, fills the pipe of this
    thread, not the loop's tick). Snapshots: latest wins (one slot, sent before the queued
    messages)."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._cv = threading.Condition()
        self._queue: deque[tuple[Any, ...]] = deque()
        self._snapshot: MissionSnapshot | None = None
        self._busy = False
        self.closed = False
        threading.Thread(target=self._run, daemon=True, name="uvc-server-outbox").start()

    def send(self, *msg: Any) -> None:
        with self._cv:
            self._queue.append(msg)
            self._cv.notify_all()

    def snapshot(self, snap: MissionSnapshot) -> None:
        with self._cv:
            self._snapshot = snap
            self._cv.notify_all()

    def flush(self, timeout_s: float = 10.0) -> None:
        """Until everything handed over was sent (or the server is gone)."""
        with self._cv:
            self._cv.wait_for(lambda: self.closed or not (self._queue or self._snapshot is not None or self._busy),
                              timeout=timeout_s)

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: bool(self._queue) or self._snapshot is not None)
                snap, self._snapshot = self._snapshot, None
                batch = list(self._queue)
                self._queue.clear()
                self._busy = True
            try:
                if snap is not None:
                    self.conn.send(("snapshot", snap))
                for msg in batch:
                    self.conn.send(msg)
            except (OSError, EOFError, ValueError):  # the server is gone: the reader stops the run
                with self._cv:
                    self.closed = True
                    self._busy = False
                    self._cv.notify_all()
                return
            with self._cv:
                self._busy = False
                self._cv.notify_all()


class _ForwardHandler(logging.Handler):
    """WARNING+ lines to the server, which logs them prefixed with the robot's name."""

    def __init__(self, outbox: _Outbox) -> None:
        super().__init__(logging.WARNING)
        self.outbox = outbox
        self.setFormatter(logging.Formatter("%(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.outbox.send("log", record.levelno, self.format(record))
        except Exception:  # noqa: BLE001 - logging must never raise into the mission
            self.handleError(record)


def _child_logging(run_dir: Path, outbox: _Outbox) -> None:
    """The child's root logger: ``RUN_DIR/run.log`` at INFO (the whole process is the
    run's), WARNING+ forwarded to the server; nothing on the inherited stderr."""
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    run_dir.mkdir(parents=True, exist_ok=True)
    file = logging.FileHandler(run_dir / "run.log")
    file.setFormatter(logging.Formatter(RUN_LOG_FORMAT))
    file.setLevel(logging.INFO)
    root.addHandler(file)
    root.addHandler(_ForwardHandler(outbox))
    root.setLevel(logging.INFO)


def _server_alive(pid: int) -> bool:
    """The server process is still there (its pipe's end of file says so first)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process now has the pid: ours is gone
        return False
    return True


def _wait_go(conn: Connection, parent_pid: int) -> str:
    """After ``prepared``: ``run`` or ``cancel`` from the server (``cancel`` when it is gone)."""
    while True:
        try:
            if conn.poll(PARENT_POLL_S):
                msg = conn.recv()
                if msg and msg[0] in ("run", "cancel"):
                    return str(msg[0])
                if msg and msg[0] == "shutdown":
                    return "cancel"
            elif not _server_alive(parent_pid):
                return "cancel"
        except (EOFError, OSError):
            return "cancel"


def _reader(conn: Connection, mission: Any, parent_pid: int) -> None:
    """The server's commands to the running mission; its absence stops the mission."""
    gone: str | None = None
    while gone is None:
        try:
            if conn.poll(PARENT_POLL_S):
                msg = conn.recv()
                if msg[0] == "cmd":
                    try:
                        mission.operator.send(str(msg[1]))
                    except Exception as exc:  # a command it cannot take: said, the link kept
                        log.error("operator %s through the API refused: %s", msg[1], exc)
                    else:
                        log.warning("operator %s through the API", msg[1])
                elif msg[0] == "shutdown":
                    log.warning("the server stops: ending the mission (lamp off, motors stopped)")
                    mission.request_stop(f"uvc serve (pid {parent_pid}) stopped")
                    return
            elif not _server_alive(parent_pid):
                gone = f"uvc serve (pid {parent_pid}) is gone"
        except (EOFError, OSError):
            gone = f"uvc serve (pid {parent_pid}) is gone"
        except Exception as exc:  # noqa: BLE001 - a link it cannot read is a link it cannot trust
            gone = f"the link to uvc serve (pid {parent_pid}) failed ({type(exc).__name__}: {exc})"
    log.error("%s: stopping the mission (lamp off, motors stopped)", gone)
    mission.request_stop(gone)


def child_main(conn: Connection, spec: MissionSpec) -> None:
    """The robot's mission in this (child) process: prepare, report, run, report."""
    from mission.config import load_config
    from mission.runner import Mission, RunOptions
    from mission.threaded import mission_snapshot, mission_static

    os.environ.clear()
    os.environ.update(spec.env)
    os.chdir(spec.cwd)
    outbox = _Outbox(conn)
    run_dir = Path(spec.run_dir)
    _child_logging(run_dir, outbox)
    try:
        cfg = load_config(spec.mission_file)
        cfg.robot.id = spec.robot  # the robot's lock is the robot's, whatever the room
        mission = Mission(cfg, RunOptions(dry_run=spec.dry_run, headless=True, run_dir=run_dir,
                                          speed=spec.speed,
                                          scenario=None if spec.scenario is None else Path(spec.scenario)))
        mission.prepare()  # releases what it took on failure
        static = mission_static(mission)
    except BaseException as err:  # noqa: BLE001 - the server's reply says why
        log.info("%s: the disinfection of %s was not prepared: %s: %s", spec.robot, spec.room,
                 type(err).__name__, err)
        outbox.send("failed", type(err).__name__, str(err))
        outbox.flush()
        return
    outbox.send("prepared", static, os.getpid())
    if _wait_go(conn, spec.parent_pid) != "run":
        log.info("%s: the disinfection of %s was cancelled before it started (the lamp was never on)",
                 spec.robot, spec.room)
        mission.shutdown()
        outbox.send("cancelled")
        outbox.flush()
        return
    log.info("%s: disinfect %s (cmd %d) in %s (pid %d)", spec.robot, spec.room, spec.cmd_id, run_dir, os.getpid())
    period = 1.0 / spec.publish_hz
    state = {"seq": 0, "last": -1e18}

    def publish(force: bool = False) -> None:
        now = time.monotonic()
        if spec.tick_probe and mission.ctx is not None:
            outbox.send("tick", now, mission.ctx.drivers.lamp.commanded().value == "on")
        if not force and now - state["last"] < period:
            return
        state["last"] = now
        state["seq"] += 1
        outbox.snapshot(mission_snapshot(mission, int(state["seq"])))

    mission.on_tick = publish
    threading.Thread(target=_reader, args=(conn, mission, spec.parent_pid), daemon=True,
                     name="uvc-server-pipe").start()
    try:
        result = mission.run()  # this process's main thread: its SIGINT / SIGTERM handlers
    except BaseException as err:  # noqa: BLE001 - the lamp is off (Mission.run's shutdown)
        log.exception("%s: the mission loop failed", spec.robot)
        _last_snapshot(publish)
        outbox.send("error", type(err).__name__, str(err))
        outbox.flush()
        return
    _last_snapshot(publish)
    log.info("%s: disinfection of %s ended: %s", spec.robot, spec.room, result.outcome)
    outbox.send("result", result.outcome, int(result.code), result.report)
    outbox.flush()


def _last_snapshot(publish: Any) -> None:
    try:
        publish(force=True)
    except Exception:  # noqa: BLE001 - the drivers are closed; the result matters more
        log.debug("no last snapshot", exc_info=True)


# ------------------------------------------------------------------------ server side
class ProcessMission:
    """The server's proxy of a robot's mission running in a child process.

    :meth:`prepare` starts the child and blocks until it prepared the mission (or raises
    :class:`ChildFailed`, or :class:`RuntimeError` when the child died meanwhile);
    :meth:`start` lets it run. A reader thread keeps the last snapshot, logs the child's
    forwarded lines, and records the result; :meth:`finished` is true once the child
    reported its end or died."""

    def __init__(self, spec: MissionSpec) -> None:
        self.spec = spec
        self.static: MissionStatic | None = None
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        #: (monotonic time, lamp commanded on) of every tick, with ``spec.tick_probe``
        self.ticks: list[tuple[float, bool]] = []
        self._latest: MissionSnapshot | None = None
        self._conn: Connection | None = None
        self._proc: Any = None
        self._send_lock = threading.Lock()
        self._done = threading.Event()
        self._reader: threading.Thread | None = None
        self.child_pid: int | None = None

    # -- start-up -------------------------------------------------------------------
    def prepare(self) -> None:
        ctx = _context()
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=child_main, args=(child, self.spec), daemon=True,
                           name=f"uvc-mission-{self.spec.robot}")
        proc.start()
        child.close()  # only the child holds its end: its death is our end of file
        self._conn, self._proc, self.child_pid = parent, proc, proc.pid
        while True:
            try:
                msg = parent.recv()
            except (EOFError, OSError):
                proc.join(5.0)
                self._close()
                raise RuntimeError(f"the mission process of {self.spec.robot} (pid {proc.pid}) ended while it"
                                   f" prepared the mission (exit code {proc.exitcode})") from None
            if msg[0] == "log":
                self._log(msg[1], msg[2])
            elif msg[0] == "failed":
                proc.join(10.0)
                self._close()
                raise ChildFailed(msg[1], msg[2])
            elif msg[0] == "prepared":
                self.static = msg[1]
                break
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"uvc-mission-pipe-{self.spec.robot}")
        self._reader.start()

    def start(self) -> None:
        self._send("run")

    def cancel(self) -> None:
        """A prepared mission that must not run: the child releases it and exits."""
        self._send("cancel")
        self._done.wait(10.0)
        self._join(5.0)

    # -- the running mission ------------------------------------------------------------
    def latest(self) -> MissionSnapshot | None:
        return self._latest

    def send(self, command: str) -> None:
        self._send("cmd", command)

    def finished(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._done.wait(timeout_s)

    def request_shutdown(self) -> None:
        """Tell the child to end its mission (lamp off, motors stopped); returns at once."""
        proc = self._proc
        if not self._done.is_set() or (proc is not None and proc.is_alive()):
            self._send("shutdown")

    def shutdown(self) -> None:
        """The mission ends: lamp off, motors stopped, journal closed (in the child), and
        the child exits; SIGTERM, then SIGKILL if it does not within
        :data:`SHUTDOWN_WAIT_S`. Idempotent; safe from any thread."""
        proc = self._proc
        if proc is None:
            return
        if not self._done.is_set() or proc.is_alive():  # alive: told, whatever the reader saw
            self._send("shutdown")
            self._done.wait(SHUTDOWN_WAIT_S)
        self._join(SHUTDOWN_WAIT_S)

    # -- internals ------------------------------------------------------------------
    def _send(self, *msg: Any) -> None:
        with self._send_lock:
            conn = self._conn
            if conn is None or conn.closed:
                return
            try:
                conn.send(msg)
            except (OSError, EOFError, ValueError):
                pass  # the child is gone: the reader reports it

    def _log(self, level: int, text: str) -> None:
        log.log(level, "robot %s: %s", self.spec.robot, text)

    def _read(self) -> None:
        conn = self._conn
        if conn is None:
            return
        try:
            while True:
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    break
                except Exception as exc:  # noqa: BLE001 - a stream it cannot read: end the mission
                    log.error("robot %s: unreadable message from the mission process (%s: %s): ending it",
                              self.spec.robot, type(exc).__name__, exc)
                    self._send("shutdown")
                    break
                try:
                    self._take(msg)
                except Exception as exc:  # noqa: BLE001 - one bad message: said, the stream kept
                    log.error("robot %s: a message the server cannot use (%s: %s)", self.spec.robot,
                              type(exc).__name__, exc)
            proc = self._proc
            if proc is not None:
                proc.join(5.0)
            if self.result is None and self.error is None:
                code = None if proc is None else proc.exitcode
                self.error = ChildDied(self.spec.robot, self.child_pid, code)
                log.error("robot %s: %s", self.spec.robot, self.error)
        finally:
            self._done.set()

    def _take(self, msg: Any) -> None:
        """One message of the running child."""
        kind = msg[0]
        if kind == "snapshot":
            self._latest = msg[1]
        elif kind == "tick":
            self.ticks.append((msg[1], msg[2]))
        elif kind == "log":
            self._log(msg[1], msg[2])
        elif kind == "result":
            self.result = RunResult(outcome=msg[1], code=ExitCode(msg[2]), run_dir=Path(self.spec.run_dir),
                                    report=msg[3])
        elif kind == "error":
            self.error = RuntimeError(f"{msg[1]}: {msg[2]}")
        elif kind == "cancelled":
            pass

    def _join(self, timeout_s: float) -> None:
        proc = self._proc
        if proc is None:
            return
        proc.join(timeout_s)
        if proc.is_alive():
            log.error("robot %s: the mission process (pid %d) did not end: SIGTERM", self.spec.robot, proc.pid)
            proc.terminate()  # its mission's handler: lamp off, motors stopped
            proc.join(5.0)
        if proc.is_alive():
            log.error("robot %s: the mission process (pid %d) did not end: SIGKILL", self.spec.robot, proc.pid)
            proc.kill()
            proc.join(5.0)
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(5.0)
        self._close()

    def _close(self) -> None:
        with self._send_lock:
            conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()
        proc = self._proc
        if proc is not None and not proc.is_alive():
            self._done.set()


class ChildDied(RuntimeError):
    """The robot's mission process ended without reporting a result (killed, crashed)."""

    def __init__(self, robot: str, pid: int | None, exitcode: int | None) -> None:
        how = f"killed by {signal.Signals(-exitcode).name}" if exitcode is not None and exitcode < 0 \
            else f"exit code {exitcode}"
        super().__init__(f"the mission process of {robot} (pid {pid}) died ({how}) before its run ended;"
                         " the journal's resume rules apply to the next start")
        self.exitcode = exitcode
