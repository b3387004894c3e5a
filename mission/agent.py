"""The robots ``uvc serve`` answers for: one :class:`RobotAgent` per robot of the site.

A :class:`Fleet` owns the agents of a site (one server process, several agents); the
fleet-manager routes (:mod:`mission.fleet_api`) and ours (:mod:`mission.uvc_api`) call
them by robot name. An agent runs a room's mission as a headless run does
(:class:`mission.runner.Mission` with ``headless=True``: the robot's lock, the time
window, the unattended policy, arming with preflight, clear time and countdown, the
previous run's resume rules), in a child process of its own
(:class:`mission.robot_process.ProcessMission`), and reads position, battery and
progress from the last snapshot the child sent.

Several robots disinfect at once: each mission is its own process, so its py_trees
blackboard, its logging (``RUN_DIR/run.log`` holds exactly its run's lines; WARNING+
reach the server's log prefixed with the robot's name), its signal handlers and a
crash are the robot's alone. The server keeps the API and, per robot, the proxy of
its running mission. When the server stops, every child ends its mission (lamp off,
motors stopped); when the server dies, every child notices within
:data:`mission.robot_process.PARENT_POLL_S` and stops its mission the same way; when a
child dies, the robot's mission ends here with an error outcome and the robot can
start again (its locks were the dead process's, released by the kernel; the journal's
resume rules apply, as after any crash).

What the fleet API can ask of a robot, and nothing more: drive to a pose (a dry run's
robot only, between missions), stop, start the ``disinfect`` activity of a room, toggle
teleop (recorded; it changes nothing here), and our own pause, resume and abort of the
running mission. None of these switches the lamp on: only the mission tree does, after
its own arming (``trees/lamp.py``); a pause or an abort switch it off at the next tick.

Plans: the server process holds the robot's plan lock of the room (:meth:`Fleet.preplan`
takes the same one) for as long as the child prepares the mission, and copies the
room's shared plan in and out around it (:func:`seed_plan`, :func:`share_plan`).
"""

from __future__ import annotations

import logging
import math
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mission.site import SiteConfig

if TYPE_CHECKING:
    from mission.robot_process import ProcessMission
    from mission.snapshot import MissionSnapshot

log = logging.getLogger(__name__)

#: The one activity this fleet performs (Open-RMF's ``perform_action`` category).
DISINFECT = "disinfect"
#: Operator commands our API may send to a running mission (no "arm": a headless run
#: confirms by the mission's unattended policy, never by a request; "skip" leaves the
#: current stop to the compensation pass).
COMMANDS = ("pause", "resume", "abort", "skip")

#: How long a start_activity sent again waits for the first one's preparation (s).
PREPARE_WAIT_S = 60.0
_PLAN_LOCKS: dict[tuple[str, str], threading.Lock] = {}
_PLAN_LOCKS_GUARD = threading.Lock()


def _plan_lock(robot: str, room: str) -> threading.Lock:
    with _PLAN_LOCKS_GUARD:
        return _PLAN_LOCKS.setdefault((robot, room), threading.Lock())


def shared_plan_dir(site: SiteConfig, room: str) -> Path:
    """Where a room's plan is kept for every robot of the site: RUNS_DIR/_plans/ROOM."""
    return site.runs_dir / "_plans" / room


def seed_plan(site: SiteConfig, robot: str, room: str) -> bool:
    """Copy the room's shared plan into the robot's run folder when it has none (one
    plan per room, not per robot; the runner checks its hash against the inputs and
    plans again if it does not match). True when it copied."""
    source = shared_plan_dir(site, room) / "plan"
    target = site.run_dir(robot, room) / "plan"
    with _plan_lock("", room):
        if (target / "plan.json").exists() or not (source / "plan.json").exists():
            return False
        shutil.copytree(source, target, dirs_exist_ok=True)
    return True


def share_plan(site: SiteConfig, robot: str, room: str) -> None:
    """The robot's plan of the room becomes the shared one when there is none yet."""
    source = site.run_dir(robot, room) / "plan"
    target = shared_plan_dir(site, room) / "plan"
    with _plan_lock("", room):
        if (source / "plan.json").exists() and not (target / "plan.json").exists():
            shutil.copytree(source, target, dirs_exist_ok=True)


@dataclass
class Navigation:
    """A dry-run drive between missions: straight to the goal at ``nav_speed_mps``."""

    cmd_id: int
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    t0_wall: float
    duration_wall_s: float
    duration_s: float

    def pose_at(self, now: float) -> tuple[float, float, float]:
        f = 1.0 if self.duration_wall_s <= 0 else min(1.0, (now - self.t0_wall) / self.duration_wall_s)
        x = self.start[0] + f * (self.goal[0] - self.start[0])
        y = self.start[1] + f * (self.goal[1] - self.start[1])
        return (x, y, self.goal[2] if f >= 1.0 else self.start[2])

    def remaining_s(self, now: float) -> float:
        if self.duration_wall_s <= 0:
            return 0.0
        return max(0.0, self.duration_s * (1.0 - (now - self.t0_wall) / self.duration_wall_s))


@dataclass
class Activity:
    """A room's mission started by ``start_activity``."""

    cmd_id: int
    room: str
    run_dir: Path
    controller: ProcessMission
    path: dict[str, Any]
    stop_cmd_id: int | None = None


@dataclass
class LastRun:
    room: str
    cmd_id: int
    outcome: str
    code: int
    run_dir: Path
    report: dict[str, Any] | None
    path: dict[str, Any] | None = None
    static: Any = None  #: the run's MissionStatic
    snapshot: Any = None  #: its last MissionSnapshot


class Refused(Exception):
    """A fleet request the robot does not take (the reply's ``success: false``, ``msg``)."""


def route_path(legs: Any, map_name: str, start: tuple[float, float, float]) -> dict[str, Any]:
    """The route the mission drives, as Open-RMF's ``data.path``: ``{map_name, path:
    [[x, y, yaw], ...]}``, the legs' points in order, each heading to the next."""
    points: list[tuple[float, float]] = [(start[0], start[1])]
    for leg in legs:
        for x, y in leg:
            p = (float(x), float(y))
            if math.dist(p, points[-1]) > 1e-9:
                points.append(p)
    path: list[list[float]] = []
    yaw = start[2]
    for i, (x, y) in enumerate(points):
        if i + 1 < len(points):
            nx, ny = points[i + 1]
            yaw = math.atan2(ny - y, nx - x)
        path.append([x, y, yaw])
    return {"map_name": map_name, "path": path}


class RobotAgent:
    """One robot: its pose between missions, its current command, its mission."""

    def __init__(self, name: str, site: SiteConfig, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.name = name
        self.site = site
        self.entry = site.robots[name]
        self.map_name = site.map_name(name)
        self._clock = clock
        self._lock = threading.RLock()
        self.pose: tuple[float, float, float] = tuple(self.entry.start or (0.0, 0.0, 0.0))  # type: ignore[assignment]
        self.battery_fraction: float | None = 1.0 if self.entry.dry_run else None
        self.last_completed_request: int | None = None
        self.navigation: Navigation | None = None
        self.activity: Activity | None = None
        #: the room whose mission is being prepared (planned) for a start_activity
        self.preparing: str | None = None
        self._preparing_cmd: int | None = None
        self._prepared = threading.Condition(self._lock)
        #: why a start being prepared must not start (a stop or an abort came meanwhile)
        self._cancel_start: str | None = None
        self.last_run: LastRun | None = None
        self.teleop = False
        self._watcher: threading.Thread | None = None
        #: a dry run's scripted scenario for this robot's missions (robots.NAME.scenario)
        self.scenario: str | None = self.entry.scenario
        #: the child sends every tick's time and lamp (benchmarks/bench_fleet_api.py)
        self.tick_probe = False

    # -- state ----------------------------------------------------------------------
    def _advance(self) -> None:
        """Finish a dry-run drive whose time has come (called under the lock)."""
        nav = self.navigation
        if nav is None:
            return
        now = self._clock()
        self.pose = nav.pose_at(now)
        if nav.duration_wall_s <= 0 or now - nav.t0_wall >= nav.duration_wall_s:
            self.navigation = None
            self.last_completed_request = nav.cmd_id

    def snapshot(self) -> MissionSnapshot | None:
        activity = self.activity
        return None if activity is None else activity.controller.latest()

    def view(self) -> tuple[Any, MissionSnapshot | None]:
        """The running (else the last) mission's static view and latest snapshot, for a
        remote console; ``(None, None)`` before any."""
        activity, last = self.activity, self.last_run
        if activity is not None:
            return activity.controller.static, activity.controller.latest()
        if last is not None:
            return last.static, last.snapshot
        return None, None

    def status(self) -> dict[str, Any]:
        """The fleet manager's per-robot status (Open-RMF's ``RobotUpdateData`` fields)."""
        with self._lock:
            self._advance()
            arrival: dict[str, Any] | None = None
            snap = self.snapshot()
            if snap is not None:
                self.pose = snap.pose_xy_yaw
                if snap.battery_fraction is not None:
                    self.battery_fraction = snap.battery_fraction
            if self.navigation is not None:
                arrival = {"cmd_id": self.navigation.cmd_id,
                           "duration": self.navigation.remaining_s(self._clock())}
            elif self.activity is not None:
                owed = sum(s.remaining_s for s in snap.stops) if snap is not None else 0.0
                arrival = {"cmd_id": self.activity.cmd_id, "duration": owed}
            battery = self.battery_fraction
            return {
                "robot_name": self.name,
                "map_name": self.map_name,
                "position": {"x": self.pose[0], "y": self.pose[1], "yaw": self.pose[2]},
                "battery": 0.0 if battery is None else round(100.0 * battery, 3),
                "last_completed_request": self.last_completed_request,
                "destination_arrival": arrival,
                "replan": False,
            }

    # -- fleet commands ---------------------------------------------------------------
    def navigate(self, cmd_id: int, map_name: str, x: float, y: float, yaw: float) -> None:
        with self._lock:
            self._advance()
            if self.activity is not None:
                raise Refused(f"{self.name} is disinfecting room {self.activity.room} (cmd_id"
                              f" {self.activity.cmd_id}); stop it first")
            if self.preparing is not None:
                raise Refused(f"{self.name} is preparing the disinfection of room {self.preparing}")
            if not self.entry.dry_run:
                raise Refused(f"{self.name} runs on its missions' drivers: uvc serve drives a robot between rooms"
                              " only in a dry run (robots.NAME.dry_run = true)")
            dist = math.hypot(x - self.pose[0], y - self.pose[1])
            duration_s = dist / self.entry.nav_speed_mps
            speed = self.entry.speed
            wall = 0.0 if speed is None else duration_s / speed
            self.map_name = map_name
            self.navigation = Navigation(cmd_id, self.pose, (x, y, yaw), self._clock(), wall, duration_s)
            self._advance()
            log.info("%s: navigate cmd %d to (%.3f, %.3f, %.3f) on %s", self.name, cmd_id, x, y, yaw, map_name)

    def stop(self, stop_cmd_id: int | None) -> str:
        """Stop what the robot does: a drive ends where it is; a disinfection is aborted
        (lamp off at the next tick, then the mission docks and ends). The stop's
        ``cmd_id`` is the last completed request once the robot has stopped."""
        with self._lock:
            self._advance()
            activity = self.activity
            if activity is not None:
                activity.stop_cmd_id = stop_cmd_id
            else:
                self._stop_idle(stop_cmd_id)
                return "stopped"
        # sent outside the lock: a status request never waits on the child's pipe
        activity.controller.send("abort")
        log.warning("%s: stop cmd %d: aborting the disinfection of %s", self.name, stop_cmd_id, activity.room)
        return f"aborting the disinfection of {activity.room}"

    def _stop_idle(self, stop_cmd_id: int | None) -> None:
        """A stop while no mission runs (called under the lock): a start being prepared is
        cancelled, a drive ends where it is."""
        if self.preparing is not None:
            self._cancel_start = f"stop cmd_id {stop_cmd_id}"
        if self.navigation is not None:
            self.pose = self.navigation.pose_at(self._clock())
            self.navigation = None
        if stop_cmd_id is not None:
            self.last_completed_request = stop_cmd_id

    def start_disinfection(self, cmd_id: int, room: str) -> dict[str, Any]:
        """Run ``room``'s mission (headless: arming and the unattended policy as ``uvc run
        --headless``) in a child process; the route it will drive. Blocks while the child
        prepares the mission (lock, plan, drivers); a stop or an abort meanwhile cancels
        the start."""
        import os

        from mission.config import load_config
        from mission.robot_process import ChildFailed, MissionSpec, ProcessMission

        if room not in self.site.rooms:
            raise Refused(f"unknown room label {room!r} (rooms: {', '.join(sorted(self.site.rooms))})")
        with self._lock:  # held briefly: status requests must not wait for a plan
            self._advance()
            retried = self._retry_reply(cmd_id, room)
            if retried is not None:
                return retried
            if self.activity is not None:
                raise Refused(f"{self.name} is already disinfecting room {self.activity.room}")
            if self.preparing is not None:
                raise Refused(f"{self.name} is already preparing the disinfection of room {self.preparing}")
            if self.navigation is not None:
                raise Refused(f"{self.name} is still driving (navigate cmd_id {self.navigation.cmd_id})")
            self.preparing = room
            self._preparing_cmd = cmd_id
            self._cancel_start = None
        controller: ProcessMission | None = None
        try:
            mission_file = self.site.rooms[room].mission
            cfg = load_config(mission_file)  # a bad mission file: the reply's one line, no child
            run_dir = self.site.run_dir(self.name, room)
            run_dir.mkdir(parents=True, exist_ok=True)
            spec = MissionSpec(robot=self.name, room=room, cmd_id=cmd_id, mission_file=mission_file,
                               run_dir=str(run_dir), dry_run=self.entry.dry_run,
                               speed=self.entry.speed if self.entry.dry_run else None,
                               scenario=self.scenario if self.entry.dry_run else None,
                               parent_pid=os.getpid(), tick_probe=self.tick_probe)
            controller = ProcessMission(spec)
            with self.fleet_plan_lock(room):  # not while the same plan is made ahead (Fleet.preplan)
                seed_plan(self.site, self.name, room)
                try:
                    controller.prepare()  # the child: lock, window, policy, previous run, plan, drivers
                except ChildFailed as err:
                    raise Refused(str(err)) from None
                share_plan(self.site, self.name, room)
            if controller.static is None:
                raise RuntimeError("the mission process sent no static view")
            path = route_path(controller.static.legs, self.map_name, tuple(cfg.start.pose))  # type: ignore[arg-type]
            with self._lock:
                cancelled = self._cancel_start
                if cancelled is None:
                    self.activity = Activity(cmd_id, room, run_dir, controller, path)
                    self.preparing = self._preparing_cmd = None
                    self._prepared.notify_all()
                    controller.start()
            if cancelled is not None:  # never started: the lamp was never on (the handler cancels it)
                raise Refused(f"{self.name}: the disinfection of {room} was cancelled while it was prepared"
                              f" ({cancelled})")
        except BaseException:
            # A prepared child that will not run is cancelled (outside the lock: it waits for
            # the child), so it releases the robot's locks and exits.
            if controller is not None and controller.static is not None and (
                    self.activity is None or self.activity.controller is not controller):
                controller.cancel()
            with self._lock:
                self.preparing = self._preparing_cmd = None
                self._prepared.notify_all()
            raise
        self._watcher = threading.Thread(target=self._watch, args=(self.activity,), daemon=True,
                                         name=f"uvc-agent-{self.name}")
        self._watcher.start()
        log.info("%s: disinfect %s (cmd %d) in %s (mission process pid %s)", self.name, room, cmd_id, run_dir,
                 controller.child_pid)
        return path

    def _retry_reply(self, cmd_id: int, room: str) -> dict[str, Any] | None:
        """The reply to a start_activity the client sends again (its reply timed out: the
        adapter retries with the same cmd_id): the same route once the mission runs or ran;
        while it is being prepared, it waits for that (the lock held: called under it)."""
        if self.preparing == room and self._preparing_cmd == cmd_id:
            self._prepared.wait_for(lambda: self._preparing_cmd != cmd_id, timeout=PREPARE_WAIT_S)
        activity, last = self.activity, self.last_run
        if activity is not None and activity.cmd_id == cmd_id and activity.room == room:
            return activity.path
        if activity is None and last is not None and last.cmd_id == cmd_id and last.room == room and last.path:
            return last.path
        return None

    def fleet_plan_lock(self, room: str) -> Any:
        """The lock of this robot's plan of ``room`` (shared with :meth:`Fleet.preplan`)."""
        return _plan_lock(self.name, room)

    def _watch(self, activity: Activity) -> None:
        """When the mission ends, whatever its outcome (the child's death included): the
        last completed request, the last run."""
        controller = activity.controller
        try:
            controller.wait()
            result = controller.result
            snap = controller.latest()
            with self._lock:
                if snap is not None:
                    self.pose = snap.pose_xy_yaw
                    if snap.battery_fraction is not None:
                        self.battery_fraction = snap.battery_fraction
                if result is not None:
                    outcome, code, report = result.outcome, int(result.code), result.report
                else:
                    err = controller.error
                    outcome = f"error: {type(err).__name__}: {err}" if err is not None else "unknown"
                    code, report = 1, None
                self.last_run = LastRun(activity.room, activity.cmd_id, outcome, code, activity.run_dir, report,
                                        activity.path, controller.static, snap)
                self.activity = None
                self.last_completed_request = (activity.stop_cmd_id if activity.stop_cmd_id is not None
                                               else activity.cmd_id)
                log.log(logging.INFO if result is not None else logging.ERROR,
                        "%s: disinfection of %s ended: %s", self.name, activity.room, outcome)
        finally:
            controller.shutdown()

    def command(self, command: str) -> None:
        """Our API's pause / resume / abort of the running mission."""
        if command not in COMMANDS:
            raise Refused(f"unknown command {command!r} (one of {', '.join(COMMANDS)})")
        with self._lock:
            if self.activity is None and self.preparing is not None and command == "abort":
                self._cancel_start = "aborted through the API"
                log.warning("%s: abort through the API: the start being prepared is cancelled", self.name)
                return
            if self.activity is None:
                raise Refused(f"{self.name} runs no mission")
            controller = self.activity.controller
        controller.send(command)  # outside the lock: a status request never waits on the child's pipe
        log.warning("%s: operator %s through the API", self.name, command)

    def wait_idle(self, timeout_s: float) -> bool:
        """Until the running mission (if any) ended; False on timeout."""
        watcher = self._watcher
        if watcher is not None:
            watcher.join(timeout_s)
            return not watcher.is_alive()
        return True

    def request_shutdown(self) -> None:
        """The server stops: the running mission is told to end (lamp off, motors stopped
        in its process, at once); a start being prepared is cancelled. Returns at once."""
        with self._lock:
            if self.preparing is not None:
                self._cancel_start = "the server stops"
            activity = self.activity
        if activity is not None:
            activity.controller.request_shutdown()

    def shutdown(self) -> None:
        """The server stops: the mission (if any) is shut down (lamp off, motors stopped)
        and its process has ended."""
        self.request_shutdown()
        activity = self.activity
        if activity is not None:
            activity.controller.shutdown()
        self.wait_idle(15.0)


class Fleet:
    """The site's robots, by name, and the room routes for ``action_paths``."""

    def __init__(self, site: SiteConfig) -> None:
        self.site = site
        self.agents = {name: RobotAgent(name, site) for name in site.robots}
        self._routes: dict[str, dict[str, Any]] = {}
        #: (robot, room) whose plan :meth:`preplan` made or found
        self.preplanned: set[tuple[str, str]] = set()
        self._route_lock = threading.Lock()

    def agent(self, name: str) -> RobotAgent:
        try:
            return self.agents[name]
        except KeyError:
            raise Refused(f"unknown robot {name!r} (robots: {', '.join(sorted(self.agents))})") from None

    def room_route(self, room: str) -> dict[str, Any]:
        """The route a room's mission drives (planned once, cached in RUNS_DIR/_plans/ROOM)."""
        from mission.config import load_config
        from mission.plan import prepare_plan

        if room not in self.site.rooms:
            raise Refused(f"unknown room label {room!r} (rooms: {', '.join(sorted(self.site.rooms))})")
        with self._route_lock:
            if room not in self._routes:
                cfg = load_config(self.site.rooms[room].mission)
                with _plan_lock("", room):  # the shared plan (see seed_plan)
                    prepared = prepare_plan(cfg, shared_plan_dir(self.site, room))
                self._routes[room] = route_path(prepared.mission_plan.legs, self.site.site.map_name,
                                                tuple(cfg.start.pose))  # type: ignore[arg-type]
            return self._routes[room]

    def preplan(self, stop: threading.Event | None = None) -> None:
        """Make (or check) every robot's plan of every room ahead, in its run folder's
        cache (a room is planned once: the other robots get a copy, :func:`seed_plan`), so
        that a ``start_activity`` answers within the adapter's timeout (5 s) instead of
        planning first. One plan at a time; a robot's start waits for the plan of its room
        if that is being made."""
        from mission.config import load_config
        from mission.plan import prepare_plan

        for room, entry in self.site.rooms.items():
            for name in self.agents:
                if stop is not None and stop.is_set():
                    return
                try:
                    cfg = load_config(entry.mission)
                    with _plan_lock(name, room):
                        t0 = time.monotonic()
                        seed_plan(self.site, name, room)
                        prepared = prepare_plan(cfg, self.site.run_dir(name, room))
                        share_plan(self.site, name, room)
                    log.info("preplan: %s for %s: %s plan (%.1f s)", room, name, prepared.source,
                             time.monotonic() - t0)
                    self.preplanned.add((name, room))
                except Exception as err:  # told now; the start_activity will say it again
                    log.warning("preplan: %s for %s: %s: %s", room, name, type(err).__name__, err)

    def request_shutdown(self) -> None:
        """Every robot's mission told to end (lamp off, motors stopped); returns at once."""
        for agent in self.agents.values():
            agent.request_shutdown()

    def shutdown(self) -> None:
        """Every robot's mission ends (told all at once, then waited for)."""
        self.request_shutdown()
        for agent in self.agents.values():
            agent.shutdown()
