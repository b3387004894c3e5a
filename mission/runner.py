"""Running a mission: config -> room and plan -> drivers -> tree -> loop -> journal, report.

:class:`Mission` does the work in the calling thread (headless runs, cron);
:class:`ThreadedMission` runs the same loop in a thread and publishes
:class:`~mission.snapshot.MissionSnapshot` s for the console.

Order of start-up (each step can refuse with a one-line reason and an exit code):

1. the run directory's lock (another run of this mission: ``BUSY``);
2. the time window (``REFUSED``);
3. the previous run: after an unclean end, a new start is refused unless ``resume``
   (continue it) or ``ack_unclean`` (start afresh); a resumed run keeps the lamp off
   until an operator confirms, or the unattended resume policy allows it. Under that
   explicit policy (``safety.unattended = true``, ``safety.unattended_resume =
   "resume"``) a plain headless start (the cron line, which has no ``--resume``)
   resumes the interrupted run by itself, journalled as such (``run_started.resume``),
   the lamp armed again as for any resume. A previous run that finished but was stopped
   before its journal was closed owes nothing: it is archived (its report rebuilt from
   the journal when it was not written) and a plain start runs afresh. A previous
   run that ended before any dose was credited (a failed start: a driver that would
   not open, a bad driver table, an unreadable lamp-hours file...) owes nothing a
   resume would keep, so a plain start archives it and starts afresh. A damaged
   journal line or state file is set aside (:func:`mission.journal.set_aside`) and the
   run directory recovered from what precedes it. Every refusal names the command
   that gets past it;
4. room and plan (a saved plan is used only when its hash matches the inputs);
5. drivers (sim in a dry run), the tree, the watchdog, signal handlers.

Every way out of :meth:`Mission.run` (outcome, exception, SIGINT / SIGTERM) goes
through :meth:`Mission.shutdown`: the tree is interrupted (lamp off in the
behaviours' ``terminate``), the drivers forced safe, the journal closed.
"""

from __future__ import annotations

import atexit
import datetime as _dt
import gc
import json
import logging
import math
import os
import re
import shlex
import signal
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
import shapely
from shapely.ops import nearest_points

from drivers.base import Battery, Beacon, DriveBase, Lamp, LampState, Navigator, SafetyInputs
from drivers.clock import Clock, MonotonicClock, SimClock
from drivers.registry import DriverContext, create, resolve
from drivers.scenario import load_scenario
from mission.config import MissionConfig
from mission.errors import ConfigError, RunRefused
from mission.exitcodes import ExitCode
from mission.journal import Journal, Recovered, recover, set_aside
from mission.report import dwell_points, write_report
from mission.snapshot import DriverHealthView, MissionSnapshot, MissionStatic, StopView
from planning import interrupt
from planning.dose.compensate import CompensationPlan, plan_compensation
from planning.dose.grids import GridTooLarge
from planning.dose.lamp import LampModel
from planning.dose.planner import PlanSettings
from planning.errors import InputError
from planning.pipeline import PlanRequest, RoomSpec, load_room, make_plan, plan_hash
from planning.planfile import check_plan_room, read_plan, write_plan
from planning.route.geodesic import GeodesicGraph
from planning.route.planner import MotionLimits
from trees.build import create_root
from trees.context import Drivers, MissionContext, MissionPlan, Operator, SafetyPolicy
from trees.progress import MissionProgress, Outcome, StopProgress, StopStatus
from trees.runtime import LoopStats, MissionTicker, run_until_done
from trees.watchdog import LampWatchdog

log = logging.getLogger(__name__)

#: A dry run's lamp watchdog trips only on stalls of at least this much wall time (see
#: :class:`trees.watchdog.LampWatchdog`); a robot's trips at ``safety.watchdog_periods``.
DRY_RUN_WATCHDOG_MIN_S = 1.0

#: In a dry run the sim robot's footprint is this much smaller than the planning
#: radius: planned legs graze the reachable region's edge.
SIM_FOOTPRINT_MARGIN_M = 0.05
#: Dry-run step while driving with the sim navigator (mission seconds).
DRY_RUN_DRIVE_STEP_S = 0.5
#: A pose this close outside the reachable region is joined to it by a straight step.
SNAP_TO_REGION_M = 0.15
#: Default cap of the compensation pass's extra dwell (``planner.compensation_max_s``):
#: this fraction of the plan's dwell.
COMPENSATION_PLAN_FRACTION = 0.25
#: Share of the battery's reach (above the reserve, after the rest of the plan) the
#: compensation pass may plan as dwell: the rest is for driving to its stops, warm-ups
#: after interruptions and the way home.
COMPENSATION_BATTERY_SHARE = 0.8


#: The steps of :meth:`Mission.prepare`, in order (what its ``on_stage`` is told).
PREPARE_STAGES: tuple[str, ...] = ("lock", "plan", "previous run", "drivers")


@dataclass
class RunOptions:
    dry_run: bool = False
    headless: bool = False
    resume: bool = False
    ack_unclean: bool = False
    run_dir: Path | None = None
    speed: float | None = None
    scenario: Path | None = None
    #: Local time for the time-window check (tests); None = now.
    now: _dt.datetime | None = None
    #: Stop a dry run after this much mission time (guards against a loop that never ends).
    max_sim_s: float = 30 * 24 * 3600.0


@dataclass
class RunResult:
    outcome: str
    code: ExitCode
    run_dir: Path
    report: dict[str, Any] | None = None
    stats: LoopStats | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def kind(self) -> Outcome | None:
        """The kind of :attr:`outcome` (None for a text of no known kind)."""
        return Outcome.of(self.outcome)


def signal_cause(signum: int) -> str:
    """The cause journalled for a run stopped by a signal."""
    return f"stopped by {interrupt.signal_name(signum)} (lamp off, motors stopped)"


#: The exit code of each kind of outcome (the README's table).
OUTCOME_EXIT_CODES: dict[Outcome, ExitCode] = {
    Outcome.COMPLETE: ExitCode.OK,
    Outcome.COMPLETE_EXCEPT_NOT_DOSEABLE: ExitCode.OK,
    Outcome.PARTIAL: ExitCode.PARTIAL,
    Outcome.ABORTED: ExitCode.ABORTED,
    Outcome.INTERRUPTED: ExitCode.INTERRUPTED,
}


def exit_code_for(outcome: str | None) -> ExitCode:
    """The exit code of an outcome text: no outcome yet is an interrupted run; a text of
    no known kind counts as aborted."""
    if outcome is None:
        return ExitCode.INTERRUPTED
    kind = Outcome.of(outcome)
    return ExitCode.ABORTED if kind is None else OUTCOME_EXIT_CODES[kind]


# ---------------------------------------------------------------------------- plan
def lamp_model(cfg: MissionConfig) -> LampModel:
    lamp = cfg.lamp
    return LampModel(
        power_w=lamp.power_w,
        height_m=lamp.height_m,
        dose_j_m2=lamp.dose_j_m2,
        shadow_radius_m=lamp.shadow_radius_m,
        robot_radius_m=cfg.robot.radius_m,
    )


def plan_request(cfg: MissionConfig) -> PlanRequest:
    room = cfg.room
    robot = cfg.robot
    planner = cfg.planner
    spec = RoomSpec(
        source=Path(room.source),
        seed_xy=None if room.seed is None else (room.seed[0], room.seed[1]),
        zone_path=None if room.zone is None else Path(room.zone),
        closing_radius_m=room.closing_m,
        tolerance_m=room.tolerance_m,
        simplify=room.simplify,
        min_area_m2=room.min_area_m2,
        avoid_unknown=room.avoid_unknown,
        robot_radius_m=robot.radius_m,
    )
    try:
        settings = PlanSettings(
            method=planner.method,
            eps_m=planner.eps_m,
            room_eps_m=planner.room_eps_m,
            lamp=lamp_model(cfg),
            walls=planner.walls,
            position_error_m=cfg.position_error_m,
            max_cell_dwell_s=planner.max_cell_dwell_s,
            max_grid_mib=planner.max_grid_mib,
        )
    except InputError as err:  # the config's name for the field, on one line
        raise ConfigError(err.reason, file=cfg.path, field=f"planner.{err.field}" if err.field else "[planner]",
                          **({"value": err.value} if err.has_value else {})) from err
    start = cfg.start.pose
    limits = MotionLimits(
        max_speed_mps=robot.max_speed_mps,
        max_accel_mps2=robot.max_accel_mps2,
        max_turn_rate_radps=robot.max_turn_rate_radps,
    )
    return PlanRequest(
        room=spec, settings=settings, start_xy=(start[0], start[1]), limits=limits,
        audit_spacing_m=planner.audit_spacing_m,
    )


@dataclass
class PreparedPlan:
    mission_plan: MissionPlan
    planned_coverage_pct: float | None
    region: shapely.Geometry
    source: str  # "saved", "cache" or "planned"


def prepare_plan(cfg: MissionConfig, run_dir: Path, *, log_note: Callable[[str], None] = log.info,
                 progress: Callable[[str, float], None] | None = None) -> PreparedPlan:
    """The mission's plan: the saved one (``planner.plan``), the run directory's cached
    one when its hash matches the inputs, or a new one (``progress`` gets the planner's
    stages, as for :func:`planning.pipeline.make_plan`)."""
    request = plan_request(cfg)
    loaded = load_room(request.room)
    start = request.start_xy
    if start is None:  # plan_request always sets it from start.pose
        raise RuntimeError("the plan request has no start position")
    digest = plan_hash(request, loaded.polygon, start)
    saved_path = cfg.planner.plan
    cache = run_dir / "plan" / "plan.json"
    source = "planned"
    saved = None
    if saved_path is not None:
        saved = read_plan(Path(saved_path))
        if saved.plan_hash != digest:
            raise ConfigError(
                f"was made for other inputs (plan hash {saved.plan_hash}, these inputs give {digest});"
                " re-plan with `uvc plan` or remove planner.plan",
                file=cfg.path, field="planner.plan", value=saved_path,
            )
        check_plan_room(saved, loaded.polygon)
        source = "saved"
    elif cache.exists():
        try:
            candidate = read_plan(cache)
        except InputError as err:
            log.warning("ignoring an unreadable cached plan: %s", err)
        else:
            try:
                check_plan_room(candidate, loaded.polygon)
            except InputError as err:
                log.warning("ignoring a cached plan made for another room: %s", err)
            else:
                if candidate.plan_hash == digest:
                    saved, source = candidate, "cache"
    if saved is None:
        log_note(f"planning {Path(request.room.source).name} ({request.settings.method}, "
                 f"eps {request.settings.eps_m} m, room cells {request.settings.room_eps_m} m)")
        try:
            result = make_plan(request, loaded=loaded, progress=progress)
        except GridTooLarge as err:  # told with the config's names
            raise err.renamed({k: f"planner.{k}" for k in ("eps_m", "room_eps_m")} | {"search_eps_m": "planner.eps_m"},
                              "planner.max_grid_mib", file=str(cfg.path)) from None
        except InputError as err:
            if err.file is None and err.field in ("start", "start_xy"):  # the config's start pose
                raise ConfigError(err.reason, file=cfg.path, field="start.pose", value=cfg.start.pose) from err
            raise
        write_plan(cache.parent, result)
        saved = read_plan(cache)
    order = saved.order
    stops = saved.stops_xy[order] if len(order) else saved.stops_xy
    dwell = saved.dwell_s[order] if len(order) else saved.dwell_s
    plan = MissionPlan(
        plan_hash=saved.plan_hash,
        stops_xy=stops,
        dwell_s=dwell,
        legs=saved.legs,
        room=saved.room,
        reachable=saved.reachable,
        extra={"travel_s": float(saved.summary.get("travel_s") or 0.0), "summary": saved.summary},
        not_doseable=saved.not_doseable,
    )
    coverage = saved.summary.get("audited_coverage_pct")
    claimed = saved.summary.get("coverage_pct")
    planned = min(v for v in (coverage, claimed) if v is not None) if (coverage or claimed) is not None else None
    return PreparedPlan(plan, planned, saved.reachable, source)


# ------------------------------------------------------------------------ drivers
def build_drivers(cfg: MissionConfig, clock: Clock, run_dir: Path, *, dry_run: bool,
                  room: shapely.Polygon, scenario: Path | None) -> tuple[Drivers, Any]:
    """The drivers (not opened) and, in a dry run, the sim world."""
    if dry_run:
        from drivers.sim import SimWorld, sim_drivers

        check_driver_tables(cfg, clock, run_dir)

        if not isinstance(clock, SimClock):
            raise TypeError(f"a dry run needs the sim clock, not {type(clock).__name__}")
        settings = dict(cfg.sim)
        pose = cfg.start.pose
        settings.setdefault("start_x_m", pose[0])
        settings.setdefault("start_y_m", pose[1])
        settings.setdefault("start_yaw_rad", pose[2])
        settings.setdefault("robot_radius_m", max(0.05, cfg.robot.radius_m - SIM_FOOTPRINT_MARGIN_M))
        settings.setdefault("battery_capacity_wh", cfg.safety.battery_wh)
        settings.setdefault("arrival_error_m", cfg.robot.arrival_tolerance_m)
        scen = load_scenario(scenario) if scenario is not None else None
        world = SimWorld.from_settings(clock, room, settings, file=str(cfg.path), scenario=scen)
        d = sim_drivers(world)
        drivers = Drivers(
            drive=d["drive"], lamp=d["lamp"], safety=d["safety"], battery=d["battery"], beacon=d["beacon"]
        )
        return drivers, world
    context = DriverContext(clock=clock, config_file=str(cfg.path), state_dir=run_dir)
    built: dict[str, Any] = {}
    for role in ("drive", "lamp", "safety"):
        if role not in cfg.drivers:
            raise ConfigError("missing driver table (or run with --dry-run)", file=cfg.path, field=f"[drivers.{role}]")
    for role, table in cfg.drivers.items():
        built[role] = create(role, table, context)
    kinds = {"drive": DriveBase, "lamp": Lamp, "safety": SafetyInputs, "battery": Battery, "beacon": Beacon}
    for role, driver in built.items():
        if not isinstance(driver, kinds[role]):
            raise ConfigError(f"{type(driver).__name__} is not a {kinds[role].__name__}", file=cfg.path,
                              field=f"drivers.{role}.kind", value=cfg.drivers[role].get("kind"))
    drivers = Drivers(drive=built["drive"], lamp=built["lamp"], safety=built["safety"],
                      battery=built.get("battery"), beacon=built.get("beacon"))
    return drivers, None


def check_driver_tables(cfg: MissionConfig, clock: Clock, run_dir: Path) -> None:
    """A dry run drives the sim in place of the configured drivers; their tables are
    still checked, as a run on the robot would (role, kind, every setting; nothing is
    opened), so a typo does not wait for the first night on the robot."""
    context = DriverContext(clock=clock, config_file=str(cfg.path), state_dir=run_dir)
    for role, table in cfg.drivers.items():
        if table.get("kind") == "sim":
            resolve(role, "sim", config_file=str(cfg.path))  # the role must exist
            continue
        create(role, table, context)


#: A region the robot drives in (what GeodesicGraph takes).
Polygonal = shapely.Polygon | shapely.MultiPolygon


def make_path_to(
    region: Polygonal, avoid: Callable[[], list[tuple[float, float, float]]] | None = None
) -> Callable[[tuple[float, float], tuple[float, float]], np.ndarray | None]:
    """Geodesic paths in ``region``; ``avoid()`` lists discs met blocked on the way
    (the graph is rebuilt, once per new set, on the region without them)."""
    graphs: dict[tuple[tuple[float, float, float], ...], tuple[GeodesicGraph, Polygonal]] = {}

    def graph_for(a: tuple[float, float]) -> tuple[GeodesicGraph, Polygonal]:
        # a disc holding the robot itself cannot be avoided: leave it out
        discs = tuple(
            d for d in (avoid() if avoid is not None else ()) if math.hypot(a[0] - d[0], a[1] - d[1]) > d[2]
        )
        if discs not in graphs:
            area = region
            if discs:
                holes = shapely.union_all([shapely.Point(x, y).buffer(r, quad_segs=4) for x, y, r in discs])
                # a polygonal region less polygons is polygonal (or empty: then the region)
                cut = region.difference(holes)
                if isinstance(cut, (shapely.Polygon, shapely.MultiPolygon)) and not cut.is_empty:
                    area = cut
            graphs[discs] = (GeodesicGraph(area), area)
        return graphs[discs]

    def snap(p: tuple[float, float], prepared: Polygonal) -> tuple[tuple[float, float], bool]:
        point = shapely.Point(p)
        if prepared.buffer(1e-6).covers(point):
            return p, False
        if prepared.distance(point) > SNAP_TO_REGION_M:
            return p, False
        q = nearest_points(prepared, point)[0]
        # step a hair inside
        return (float(q.x), float(q.y)), True

    def path_to(a: tuple[float, float], b: tuple[float, float]) -> np.ndarray | None:
        graph, prepared = graph_for(a)
        a2, snapped = snap(a, prepared)
        b2, _ = snap(b, prepared)
        dist = graph.distances(np.array([a2, b2], dtype=np.float64))
        if not math.isfinite(float(dist[0, 1])):
            return None
        path = graph.path(0, 1)
        if snapped:
            path = np.vstack([np.asarray(a, dtype=np.float64)[None], path])
        return path

    return path_to


# ------------------------------------------------------------------------ mission
class Mission:
    """One run of a mission config (see the module docstring)."""

    def __init__(self, cfg: MissionConfig, options: RunOptions, *, operator: Operator | None = None) -> None:
        self.cfg = cfg
        self.options = options
        self.run_dir = Path(options.run_dir) if options.run_dir is not None else cfg.run_dir
        unattended = cfg.safety.unattended if options.headless else False
        self.operator = operator or Operator(unattended=unattended)
        self.clock: Clock = SimClock() if options.dry_run else MonotonicClock()
        self.notes: list[str] = []
        self.lock: Any = None
        self.robot_lock: Any = None  #: the robot's lock (mission.runlock), held with ``lock``
        self.journal: Journal | None = None
        self.ticker: MissionTicker | None = None
        self.watchdog: LampWatchdog | None = None
        self.ctx: MissionContext | None = None
        self.world: Any = None
        self.prepared: PreparedPlan | None = None
        self._stop = threading.Event()
        self._shutdown_done = False
        self._lamp_at_close: tuple[LampState, LampState] | None = None
        self._stats: LoopStats | None = None
        self._wall0 = time.monotonic()
        self._sim0 = 0.0
        #: when the journal was last synced (mission time, wall time); run() starts both
        self._last_sync = self._sim0
        self._last_sync_wall = self._wall0
        self.report: dict[str, Any] | None = None
        self.on_tick: Callable[[], None] | None = None
        self._fired_journalled = 0
        #: the journal's last seq when resuming (the resumed run continues it)
        self._resume_seq = 0
        #: how this run resumed an interrupted one (journalled in ``run_started``); None: a fresh run
        self._resumed: dict[str, Any] | None = None
        #: damage found in this run directory's journal or state and set aside
        #: (``journal_repaired`` lines, see :func:`mission.journal.set_aside`); in the report
        self.journal_recovery: list[dict[str, Any]] = []
        self._damage_note = ""
        #: The signal (SIGINT / SIGTERM) that stopped the loop, if one did.
        self._signal: int | None = None

    # -- start-up ---------------------------------------------------------------
    def note(self, text: str) -> None:
        self.notes.append(text)
        if self.ctx is not None:
            self.ctx.note(text)
        else:
            log.info(text)

    def _take_lock(self) -> None:
        """The run directory's lock, then the robot's (one run per robot, whatever the
        run directory: two runs must never drive one robot and one lamp)."""
        from mission.runlock import LOCK_DIR_ENV, RunBusy, RunLock, RunLockError, robot_lock_dir, robot_lock_name

        self.run_dir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(self.run_dir)
        try:
            lock.acquire()
        except RunBusy as err:
            raise RunRefused(str(err), ExitCode.BUSY) from err
        self.lock = lock
        robot_id = self.cfg.robot_id
        robot = RunLock(robot_lock_dir(self.cfg.robot.lock_dir), name=robot_lock_name(robot_id),
                        what=f"lock of robot {robot_id}")
        try:
            robot.acquire()
        except RunBusy as err:
            self._release()
            raise RunRefused(
                f"robot {robot_id} is busy: another run holds its lock ({err.path}): {err.holder.describe()};"
                " wait for it to end (a robot runs one mission at a time)", ExitCode.BUSY) from err
        except RunLockError as err:
            self._release()
            raise RunLockError(f"{err}; set robot.lock_dir or {LOCK_DIR_ENV} to a writable local folder") from err
        except BaseException:
            self._release()
            raise
        self.robot_lock = robot

    def _check_window(self) -> None:
        from mission.window import TimeWindow

        window = TimeWindow.from_config(self.cfg.schedule)
        now = self.options.now or _dt.datetime.now()
        if not window.allows(now):
            raise RunRefused(f"{window.explain(now)}; run `{self.command()}` then, or change schedule.not_before /"
                             f" schedule.not_after in {self.cfg.path}", ExitCode.REFUSED)

    def command(self, *flags: str, headless: bool | None = None) -> str:
        """The ``uvc run`` command line of this mission and run directory with ``flags``
        added: the remedy a refusal names. ``headless`` (default: as this run) says
        whether it has ``--headless``."""
        headless = self.options.headless if headless is None else headless
        parts = ["uvc", "run", str(self.cfg.path)]
        parts += [f for f, on in (("--dry-run", self.options.dry_run), ("--headless", headless)) if on]
        return shlex.join([*parts, "-o", str(self.run_dir), *flags])

    @property
    def resumes_unattended(self) -> bool:
        """The explicit unattended resume policy: a headless run may resume an interrupted
        run by itself (``safety.unattended = true`` and ``safety.unattended_resume = "resume"``)."""
        safety = self.cfg.safety
        return bool(self.options.headless and safety.unattended and safety.unattended_resume == "resume")

    def _recover(self) -> Recovered | None:
        """The previous run of this run directory; damaged files are set aside first
        (renamed, never deleted) and the directory recovered from what precedes the
        damage (see :mod:`mission.journal`)."""
        rec = recover(self.run_dir)
        if rec is not None and rec.damage:
            found = [d for d in rec.damage if not d.torn]
            rec = set_aside(self.run_dir, rec)  # logs a warning per damaged file
            if found:
                self._damage_note = "; ".join(d.describe() for d in found) + " (set aside, see journal_repaired)"
        if rec is not None:
            self.journal_recovery = [dict(r) for r in rec.repairs]
        return rec

    def _progress(self, plan: MissionPlan) -> MissionProgress:
        rec = self._recover()
        if rec is not None and rec.progress is None:
            # the state file is damaged and the journal holds no base to rebuild it from
            if not self.options.ack_unclean:
                raise RunRefused(
                    f"{self.run_dir}: the previous run's state file is damaged and its journal cannot rebuild it"
                    " (kept aside: see the journal_repaired lines of journal.jsonl); nothing can be resumed;"
                    " start afresh with"
                    f" `{self.command('--ack-unclean')}`", ExitCode.REFUSED)
            self._archive(f"unknown-{_dt.datetime.now():%Y%m%dT%H%M%S}")
            return self._fresh_progress(plan)
        progress_was = None if rec is None else rec.progress
        unclean = rec is not None and not rec.clean
        # a run that credited no dose (a failed start, or stopped before its first dwell)
        # owes nothing a resume would keep: a fresh start delivers the same plan
        nothing_delivered = progress_was is not None and progress_was.outcome is None and not any(
            s.delivered_s > 0 or s.status in (StopStatus.DONE, StopStatus.SKIPPED) for s in progress_was.stops)
        # a run that finished (its outcome is journalled) but was stopped before its
        # journal was closed (killed while it wrote its report): nothing left to resume
        finished_unclosed = unclean and progress_was is not None and progress_was.outcome is not None
        # under the explicit unattended policy a plain headless start (the cron line)
        # resumes an interrupted run that delivered dose, as --resume would
        auto = (unclean and not self.options.resume and not self.options.ack_unclean and not nothing_delivered
                and not finished_unclosed and self.resumes_unattended)
        if self.options.resume or auto:
            if rec is None or progress_was is None or rec.clean or progress_was.outcome is not None:
                raise RunRefused(f"{self.run_dir}: nothing to resume (no interrupted run); start a new run with"
                                 f" `{self.command()}`", ExitCode.REFUSED)
            if progress_was.plan_hash != plan.plan_hash:
                what = "" if not auto else (
                    f" (the interrupted run {progress_was.run_id} cannot be resumed under"
                    " safety.unattended_resume: its plan is not the one the inputs give now)")
                raise RunRefused(
                    f"{self.run_dir}: the interrupted run used plan {progress_was.plan_hash}, the inputs now give"
                    f" {plan.plan_hash}{what}; start afresh with `{self.command('--ack-unclean')}`", ExitCode.REFUSED)
            if self.options.headless and not self.resumes_unattended:
                raise RunRefused(
                    "resuming an interrupted run unattended needs safety.unattended = true and"
                    f" safety.unattended_resume = \"resume\" in {self.cfg.path}; or resume it attended, from a"
                    f" terminal: `{self.command('--resume', headless=False)}`", ExitCode.REFUSED)
            progress = progress_was
            progress.resumed += 1
            for stop in progress.stops:
                if stop.status is StopStatus.ACTIVE:
                    stop.status = StopStatus.PENDING
            owed = sum(s.remaining_s for s in progress.stops if s.status is StopStatus.PENDING)
            self._resume_seq = rec.seq
            self._resumed = {
                "by": "unattended policy" if auto else "--resume",
                "owed_s": owed,
                "delivered_s": progress.delivered_total_s,
                "previous_error": rec.last_error,
            }
            if auto:
                # said in the cron log too (warnings reach stderr): the night after a fault
                why = f" ({rec.last_error})" if rec.last_error else ""
                text = (f"the previous run {progress.run_id} ended uncleanly{why} with"
                        f" {progress.delivered_total_s:.0f} s of {progress.planned_total_s:.0f} s delivered:"
                        f" resuming it automatically (safety.unattended_resume = \"resume\"): {owed:.0f} s of"
                        " dwell still owed; lamp off until armed again (preflight, clear time, countdown)")
                self.notes.append(text)
                log.warning(text)
            else:
                self.note(f"resuming run {progress.run_id}: {owed:.0f} s of dwell still owed;"
                          " lamp off until confirmed")
            return progress
        if finished_unclosed and not self.options.ack_unclean:
            if progress_was is None:  # finished_unclosed says there is one
                raise RuntimeError(f"{self.run_dir}: a finished previous run without its progress")
            text = (f"the previous run {progress_was.run_id} finished ({progress_was.outcome}) but was stopped"
                    " before its journal was closed: nothing to resume, starting afresh (its files are archived)")
            self.notes.append(text)
            log.warning(text)
        elif unclean and nothing_delivered and not self.options.ack_unclean:
            if progress_was is None or rec is None:  # nothing_delivered says there is one
                raise RuntimeError(f"{self.run_dir}: an unclean previous run without its progress")
            why = f" ({rec.last_error})" if rec.last_error else ""
            self.note(f"the previous run {progress_was.run_id} ended before any dose was delivered{why}:"
                      " nothing to resume, starting afresh (its files are archived)")
        elif unclean and not self.options.ack_unclean:
            if rec is None or progress_was is None:  # unclean says there is one (with progress: see above)
                raise RuntimeError(f"{self.run_dir}: an unclean previous run without its progress")
            why = f", {rec.last_error}" if rec.last_error else ""
            if self._damage_note:
                why += f"; damaged: {self._damage_note}"
            if self.options.headless:
                # without the unattended resume policy a headless run cannot resume it
                how = (f" continue it attended, from a terminal, with `{self.command('--resume', headless=False)}`"
                       f" (or let the headless run resume it by itself: safety.unattended_resume = \"resume\" in"
                       f" {self.cfg.path}) or start afresh with `{self.command('--ack-unclean')}`")
            else:
                how = (f" continue it with `{self.command('--resume')}` or start afresh with"
                       f" `{self.command('--ack-unclean')}`")
            raise RunRefused(
                f"{self.run_dir}: the previous run {progress_was.run_id} ended uncleanly"
                f" ({progress_was.delivered_total_s:.0f} s of {progress_was.planned_total_s:.0f} s delivered{why});"
                + how, ExitCode.REFUSED)
        if rec is not None and progress_was is not None:
            self._archive(progress_was.run_id)
            if finished_unclosed:
                self._report_archived(progress_was, plan)
        return self._fresh_progress(plan)

    def _report_archived(self, progress: MissionProgress, plan: MissionPlan) -> None:
        """The report of a run that finished but was stopped before its report was
        written (``history/RUN_ID/report.json``), rebuilt from its journal."""
        dest = self.run_dir / "history" / progress.run_id
        path = dest / "report.json"
        try:
            if path.exists() and json.loads(path.read_text(encoding="utf-8")).get("run_id") == progress.run_id:
                return
        except (OSError, ValueError):
            pass  # a torn report: written again below
        if plan.room is None or self.prepared is None:
            raise RuntimeError("the finished run's report needs the room and the prepared plan")
        try:
            write_report(
                dest, progress, room=plan.room, lamp=lamp_model(self.cfg),
                planned_coverage_pct=self.prepared.planned_coverage_pct, sim_time_s=0.0, wall_time_s=0.0,
                audit_spacing_m=self.cfg.planner.audit_spacing_m,
                position_error_m=self.cfg.position_error_m,
                extra={"sim_time_s": None, "wall_time_s": None, "dry_run": self.options.dry_run,
                       "rebuilt": "the run was stopped before it wrote this report; rebuilt from its journal"
                                  " by the next run"},
            )
        except Exception as err:  # noqa: BLE001 - the new run goes on; the archived journal holds the run
            log.warning("could not rebuild the report of the finished run %s: %s", progress.run_id, err)
        else:
            self.note(f"rebuilt the missing report of run {progress.run_id}: {path}")

    def _fresh_progress(self, plan: MissionPlan) -> MissionProgress:
        run_id = _dt.datetime.now().strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
        stops = [
            StopProgress(index=k, x_m=float(x), y_m=float(y), planned_s=float(t))
            for k, ((x, y), t) in enumerate(zip(plan.stops_xy, plan.dwell_s, strict=True))
        ]
        return MissionProgress(run_id=run_id, plan_hash=plan.plan_hash, stops=stops)

    def _archive(self, run_id: str) -> None:
        """Move the previous run's files to history/RUN_ID/ (nothing is deleted)."""
        dest = self.run_dir / "history" / run_id
        dest.mkdir(parents=True, exist_ok=True)
        for name in ("journal.jsonl", "state.json", "report.json", "dose.png"):
            src = self.run_dir / name
            if src.exists():
                os.replace(src, dest / name)

    def prepare(self, *, on_stage: Callable[[str], None] | None = None,
                plan_progress: Callable[[str, float], None] | None = None) -> None:
        """Everything before the first tick (lock, window, recovery, plan, drivers, tree).

        ``on_stage`` is told each step as it starts (:data:`PREPARE_STAGES`; it may raise
        to stop the start-up, e.g. :class:`planning.interrupt.Interrupted`: what was taken
        is released); ``plan_progress`` gets the planner's stages when a plan is made."""
        def stage(name: str) -> None:
            if on_stage is not None:
                on_stage(name)

        stage("lock")
        self._take_lock()
        try:
            if self.options.headless:
                self._check_window()
            if self.options.headless and not self.cfg.safety.unattended:
                raise RunRefused(
                    "a headless run needs safety.unattended = true (nobody is there to confirm the room is clear):"
                    f" set it in {self.cfg.path}, or run attended from a terminal:"
                    f" `uvc run {shlex.quote(str(self.cfg.path))} -o {shlex.quote(str(self.run_dir))}`",
                    ExitCode.REFUSED)
            stage("plan")
            self.prepared = prepare_plan(self.cfg, self.run_dir, log_note=self.note, progress=plan_progress)
            plan = self.prepared.mission_plan
            stage("previous run")
            progress = self._progress(plan)
            # a resumed run's journal continues the interrupted one's, seq included
            self.journal = Journal(self.run_dir, seq=self._resume_seq)
            self.journal.attach(progress)
            resume: dict[str, Any] = {} if self._resumed is None else {"resume": self._resumed}
            progress.event("run_started", t_s=self.clock.now(), dry_run=self.options.dry_run,
                           resumed=progress.resumed, plan_source=self.prepared.source, pid=os.getpid(), **resume)
            stage("drivers")
            self._build(plan, progress)
        except BaseException as err:
            self._start_failed(err)
            raise

    def _start_failed(self, error: BaseException) -> None:
        """A start-up step failed after the run was journalled: record why and close the
        journal (the lamp was never on; a run that credited nothing leaves the run
        directory startable), then release the lock."""
        try:
            if self.journal is not None and self.journal.progress is not None:
                self.journal.progress.event("start_failed", t_s=self.clock.now(),
                                            error=f"{type(error).__name__}: {error}")
                self.journal.close(clean=False)
        except Exception:  # the original error is the one to report
            log.exception("could not journal the failed start")
        finally:
            self._release()

    def _build(self, plan: MissionPlan, progress: MissionProgress) -> None:
        cfg = self.cfg
        if plan.room is None:
            raise RuntimeError("the mission plan has no room")
        drivers, world = build_drivers(cfg, self.clock, self.run_dir, dry_run=self.options.dry_run,
                                       room=plan.room, scenario=self.options.scenario)
        self.world = world
        self._restore_lamp_hours(drivers.lamp)
        safety = cfg.safety
        lamp = cfg.lamp
        policy = SafetyPolicy(
            clear_time_s=safety.clear_time_s,
            countdown_s=safety.countdown_s,
            warmup_s=lamp.warmup_s,
            max_continuous_on_s=lamp.max_continuous_on_s,
            cooldown_s=lamp.cooldown_s,
            unattended=self.operator.unattended,
            credit_unconfirmed=lamp.credit_unconfirmed,
            battery_low_fraction=safety.battery_low_fraction,
            battery_reserve_fraction=safety.battery_reserve_fraction,
            battery_wh=safety.battery_wh,
            robot_draw_w=safety.robot_draw_w,
            hours_limit=lamp.hours_limit,
        )
        navigator: Navigator
        pose_source: Callable[[], Any] | None = None  # the sim's odometry is its map pose
        if world is not None:
            from drivers.navigator import SimNavigator

            navigator = SimNavigator(world, speed_mps=cfg.robot.max_speed_mps,
                                     turn_rate_radps=cfg.robot.max_turn_rate_radps)
            world.set_stops(plan.stops_xy)
        else:
            from drivers.navigator import DiffDriveNavigator

            navigator = DiffDriveNavigator(drivers.drive, self.clock, cfg.navigator)
            pose_source = navigator.pose
        start = cfg.start.pose
        dock = cfg.dock.pose
        tick_period = 1.0 / cfg.mission.tick_hz
        ctx = MissionContext(
            clock=self.clock,
            drivers=drivers,
            policy=policy,
            progress=progress,
            operator=self.operator,
            plan=plan,
            navigator=navigator,
            path_to=make_path_to(plan.reachable, avoid=lambda: ctx.avoid_discs),
            compensate=_compensator(cfg, reach_s=lambda: ctx.battery_reach_s),
            dock_xy=None if dock is None else (dock[0], dock[1]),
            start_xy=(start[0], start[1]),
            arrival_tolerance_m=cfg.robot.arrival_tolerance_m,
            position_error_m=cfg.position_error_m,
            nav_retries=cfg.robot.nav_retries,
            tick_period_s=tick_period,
            pose_source=pose_source,
        )
        self.ctx = ctx
        root = create_root(ctx, max_hold_s=safety.max_hold_s)
        self.watchdog = LampWatchdog(drivers, tick_period, periods=safety.watchdog_periods,
                                     min_limit_s=DRY_RUN_WATCHDOG_MIN_S if self.options.dry_run else 0.0,
                                     on_trip=self._on_watchdog)
        self.ticker = MissionTicker(root, ctx, watchdog=self.watchdog)

    # -- lamp hours ---------------------------------------------------------------
    @property
    def lamp_hours_path(self) -> Path:
        """The lamp-hours counter of this mission's lamp (a dry run's sim lamp keeps its own)."""
        return self.run_dir / ("lamp_hours.sim.json" if self.options.dry_run else "lamp_hours.json")

    def _restore_lamp_hours(self, lamp: Lamp) -> None:
        path = self.lamp_hours_path
        if not path.exists():
            return
        try:
            hours = float(json.loads(path.read_text(encoding="utf-8"))["lamp_hours"])
            lamp.restore_hours(hours)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ConfigError(f"unreadable lamp-hours counter: {err}", file=path, field="lamp_hours") from err

    def _save_lamp_hours(self, hours: float) -> None:
        from planning.atomicfile import write_json_atomic

        try:
            write_json_atomic(self.lamp_hours_path, {"lamp_hours": hours, "updated": _dt.datetime.now().isoformat()})
        except OSError:
            log.exception("could not save the lamp-hours counter")

    # -- the loop ---------------------------------------------------------------
    def _on_watchdog(self, stalled_s: float) -> None:
        if self.ctx is not None:
            self.ctx.progress.event("watchdog", t_s=self.clock.now(), stalled_s=stalled_s)

    def _install_signals(self) -> list[tuple[int, Any]]:
        if threading.current_thread() is not threading.main_thread():
            return []
        old: list[tuple[int, Any]] = []

        def handler(signum: int, frame: Any) -> None:
            self._signal = signum
            ctx = self.ctx
            if ctx is not None:
                # The cause first: a tick that sees the lamp off after this (the handler may
                # run mid-tick) must not take it for a watchdog trip or a device reset.
                if ctx.lamp_lost is None:
                    ctx.lamp_lost = signal_cause(signum)
                ctx.drivers.safe_state()  # at once, before the loop notices
            interrupt.request_stop(signum)  # a compensation solve on its worker thread ends too
            self._stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    def _journal_signal(self, signum: int) -> None:
        """The signal in the journal with its real cause; a dwell or hold it cut short is
        an interruption with that cause (ended with the run, at shutdown)."""
        ctx = self.ctx
        if ctx is None:
            return
        now = self.clock.now()
        progress = ctx.progress
        try:
            progress.event("signal", t_s=now, signal=interrupt.signal_name(signum), phase=progress.phase,
                           stop=ctx.at_stop)
            if progress.outcome is None and progress.phase not in ("start", "finished"):
                progress.interrupt(signal_cause(signum), now, ctx.at_stop)
        except Exception:
            log.exception("could not journal the signal")

    def request_stop(self) -> None:
        """Ask the loop to end (lamp off first); safe from any thread."""
        if self.ctx is not None:
            self.ctx.drivers.safe_state()
        self._stop.set()

    def _next_event_s(self) -> float | None:
        world = self.world
        if world is None:
            return None
        times = []
        t = world.next_event_s()
        if t is not None:
            times.append(t)
        ctx = self.ctx
        if ctx is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        from drivers.sim import LinkState

        if any(world.link(role) is not LinkState.OK for role in ("drive", "lamp", "safety", "battery", "beacon")):
            # a device is silent or gone: step at the control period, as a robot would
            # poll, so its fault shows after the same 3 periods
            times.append(ctx.clock.now() + ctx.tick_period_s)
        pos = ctx.progress.next_stop()
        if pos is not None and ctx.at_stop == pos:
            stop = ctx.progress.stops[pos]
            for due_s in world.dwell_triggers_s(pos, stop.planned_s):
                if due_s > stop.delivered_s:
                    times.append(ctx.clock.now() + due_s - stop.delivered_s)
        return min(times) if times else None

    def _after_tick(self) -> None:
        ctx = self.ctx
        if ctx is None or self.ticker is None or self.journal is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        if self.world is not None:
            pos = ctx.progress.next_stop()
            phase = ctx.progress.phase
            fired = len(self.world.fired)
            self.world.notify(
                stop_index=pos,
                dwell_elapsed_s=None if pos is None else ctx.progress.stops[pos].delivered_s,
                dwell_planned_s=None if pos is None else ctx.progress.stops[pos].planned_s,
                phase=phase,
            )
            if len(self.world.fired) != fired:
                ctx.wakeups.at(ctx.clock.now() + 1e-6)  # tick at once: the hazard is seen now
            # every scripted world event in the journal (those fired while the world
            # stepped, before this tick, too), so a run shows what its scenario did
            for ev in self.world.fired[self._fired_journalled:]:
                ctx.progress.event("sim_event", durable=False, t_s=ev.t_s, kind=ev.kind, detail=ev.detail,
                                   source=ev.source)
            self._fired_journalled = len(self.world.fired)
        # Credits are made durable every checkpoint_s of mission time (and at every
        # durable event); a dry run, hours per second, syncs at most 4 times a wall second.
        now = ctx.clock.now()
        wall = time.monotonic()
        if now - self._last_sync >= self.cfg.mission.checkpoint_s and wall - self._last_sync_wall >= 0.25:
            self.journal.sync()
            self._last_sync = now
            self._last_sync_wall = wall
        if self.on_tick is not None:
            self.on_tick()

    def run(self) -> RunResult:
        """Prepare (if not yet), run to the end, shut down, report. Blocking."""
        if self.ticker is None:
            self.prepare()
        if self.ticker is None or self.ctx is None:  # prepare() sets both or raises
            raise RuntimeError("the mission is not prepared (prepare() did not finish)")
        old_signals = self._install_signals()
        atexit.register(self.shutdown)
        ctx = self.ctx
        self._sim0 = self.clock.now()
        self._wall0 = time.monotonic()
        self._last_sync = self._sim0
        self._last_sync_wall = self._wall0
        error: BaseException | None = None
        try:
            for d in ctx.drivers.all():
                d.open()
            ctx.drivers.safe_state()
            # Planning leaves a large heap behind. Collect it now and keep what survives out
            # of the collector's way (gc.freeze), so that a full collection in the tick loop
            # cannot stall it past the watchdog's limit (which would switch the lamp off).
            # Undone when the loop ends (_shutdown).
            gc.collect()
            gc.freeze()
            self.watchdog.start() if self.watchdog is not None else None
            advance = self.world.step if self.world is not None else None
            max_step_s = self.cfg.mission.dry_run_max_step_s
            if self.options.speed is not None:
                # paced for a person watching: a command takes effect within 0.1 s of wall time
                max_step_s = min(max_step_s, max(ctx.tick_period_s, 0.1 * self.options.speed))
            self._stats = run_until_done(
                self.ticker, self.clock,
                tick_period_s=ctx.tick_period_s,
                dry_run=self.options.dry_run,
                max_step_s=max_step_s,
                # the sim navigator places the robot along its path (collisions checked
                # every 5 cm whatever the step), so driving needs no 20 Hz control steps
                drive_step_s=DRY_RUN_DRIVE_STEP_S if self.world is not None else None,
                speed=self.options.speed,
                advance=advance,
                next_event_s=self._next_event_s,
                on_tick=self._after_tick,
                should_stop=self._stop.is_set,
                max_sim_s=self.options.max_sim_s,
            )
        except BaseException as err:
            error = err
            raise
        finally:
            try:
                if self._signal is not None:
                    self._journal_signal(self._signal)
                self.shutdown(error=error)
            finally:
                # restored after the shutdown: a second signal meanwhile must not unwind it
                for sig, prev in old_signals:
                    signal.signal(sig, prev)
                if self._signal is not None:
                    interrupt.clear()  # the solves of whatever this process does next may run
        outcome = ctx.progress.outcome or (
            Outcome.INTERRUPTED.text() if self._signal is None
            else Outcome.INTERRUPTED.text(f"by {interrupt.signal_name(self._signal)}", sep=" "))
        code = exit_code_for(ctx.progress.outcome)
        return RunResult(outcome=self.report["outcome"] if self.report else outcome,
                         code=exit_code_for(self.report["outcome"]) if self.report else code,
                         run_dir=self.run_dir, report=self.report, stats=self._stats, notes=self.notes)

    def shutdown(self, error: BaseException | None = None) -> None:
        """Lamp off, motors stopped, tree interrupted, journal closed, report written. Idempotent."""
        if self._shutdown_done:
            return
        self._shutdown_done = True
        ctx = self.ctx
        try:
            if self.ticker is not None:
                self.ticker.shutdown()
            elif ctx is not None:
                ctx.drivers.safe_state()
        finally:
            if self.watchdog is not None:
                self.watchdog.stop()
            gc.unfreeze()
            if ctx is not None:
                # The last reading before the drivers close (a closed driver reads unknown):
                # what later snapshots, and the console's exit line, report.
                self._lamp_at_close = (ctx.drivers.lamp.commanded(), ctx.drivers.lamp.state())
                if self._lamp_at_close[1] is LampState.ON:
                    log.error("the lamp still reads ON after shutdown")
                lamp_hours = ctx.drivers.lamp.lamp_hours
                self._save_lamp_hours(lamp_hours)
                for d in ctx.drivers.all():
                    d.close()
                ctx.progress.event("run_ended", t_s=self.clock.now(), lamp_hours=lamp_hours,
                                   error=None if error is None else f"{type(error).__name__}: {error}")
                if ctx.progress.outcome is not None and error is None:
                    self._write_report()
            if self.journal is not None:
                clean = ctx is not None and ctx.progress.outcome is not None and error is None
                self.journal.close(clean=clean)
            self._release()

    def _write_report(self) -> None:
        ctx = self.ctx
        if ctx is None or self.prepared is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        plan = self.prepared.mission_plan
        try:
            self.report = write_report(
                self.run_dir, ctx.progress, room=plan.room, lamp=lamp_model(self.cfg),
                planned_coverage_pct=self.prepared.planned_coverage_pct,
                sim_time_s=self.clock.now() - self._sim0,
                wall_time_s=time.monotonic() - self._wall0,
                audit_spacing_m=self.cfg.planner.audit_spacing_m,
                position_error_m=self.cfg.position_error_m,
                not_doseable=plan.not_doseable,
                extra={"dry_run": self.options.dry_run, "plan_source": self.prepared.source,
                       "ticks": None if self.ticker is None else self.ticker.ticks,
                       "journal_recovery": self.journal_recovery, "resume": self._resumed,
                       **({"scenario": self._scenario_summary()} if self.world is not None else {})},
            )
        except Exception:
            log.exception("could not write the report")

    def _scenario_summary(self) -> dict[str, Any]:
        """The scenario's events for the report: which fired, and why the others did not
        (a scripted event that never fires tested nothing: the report warns)."""
        world = self.world
        unfired = world.unfired()
        for event, why in unfired:
            log.warning("scenario: %s never took effect: %s", event.describe(), why)
        path = self.options.scenario
        return {
            "file": None if path is None else str(path),
            "fired": [{"t_s": ev.t_s, "kind": ev.kind, "detail": ev.detail} for ev in world.fired],
            "unfired": [{"event": event.label, "what": event.describe(), "why": why} for event, why in unfired],
        }

    def _release(self) -> None:
        if self.robot_lock is not None:
            self.robot_lock.release()
            self.robot_lock = None
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    # -- for user interfaces ------------------------------------------------------
    def static(self) -> MissionStatic:
        if self.prepared is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        plan = self.prepared.mission_plan
        room = plan.room
        rings = tuple(tuple((float(x), float(y)) for x, y in ring.coords) for ring in [room.exterior, *room.interiors])
        legs = tuple(tuple((float(x), float(y)) for x, y in leg) for leg in plan.legs)
        return MissionStatic(name=self.cfg.name, room_rings=rings, legs=legs, dry_run=self.options.dry_run,
                             run_dir=str(self.run_dir))

    def snapshot(self, seq: int) -> MissionSnapshot:
        ctx = self.ctx
        if ctx is None or self.ticker is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        reading = ctx.drivers.safety.read()
        battery = ctx.drivers.battery.read() if ctx.drivers.battery is not None else None
        pose = ctx.drivers.drive.odometry()
        tip = self.ticker.tree.tip()
        return MissionSnapshot(
            t_s=ctx.clock.now() - self._sim0,
            wall_s=time.monotonic() - self._wall0,
            seq=seq,
            phase=tip.name if tip is not None else "",
            outcome=ctx.progress.outcome,
            lamp_commanded=(self._lamp_at_close[0] if self._lamp_at_close else ctx.drivers.lamp.commanded()).value,
            lamp_state=(self._lamp_at_close[1] if self._lamp_at_close else ctx.drivers.lamp.state()).value,
            hazards=tuple(_bb_get("hazards") or ()),
            door_closed=reading.door_closed,
            motion=reading.motion,
            estop_pressed=reading.estop_pressed,
            battery_fraction=None if battery is None else battery.fraction,
            battery_volts=None if battery is None else battery.volts,
            drivers=tuple(DriverHealthView(h.name, h.kind, h.state.value, h.reason)
                          for h in (d.health() for d in ctx.drivers.all())),
            pose_xy_yaw=(pose.x_m, pose.y_m, pose.yaw_rad),
            stops=tuple(StopView(s.x_m, s.y_m, s.planned_s, s.delivered_s, s.status.value) for s in ctx.progress.stops),
            current_stop=ctx.progress.next_stop(),
            awaiting_confirmation=ctx.operator.awaiting_confirmation,
            paused=ctx.operator.paused,
            tree_text=_ANSI.sub("", py_trees.display.unicode_tree(self.ticker.tree.root, show_status=True)),
            events=tuple(ctx.events[-50:]),
        )


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _bb_get(key: str) -> Any:
    try:
        return py_trees.blackboard.Blackboard.get(f"/{key}")
    except KeyError:
        return None


def compensation_budget(cfg: MissionConfig, progress: MissionProgress,
                        reach_s: float | None) -> tuple[float, str]:
    """The compensation pass's cap on extra dwell and what sets it: the smaller of
    ``planner.compensation_max_s`` (default :data:`COMPENSATION_PLAN_FRACTION` of the
    plan's dwell) and :data:`COMPENSATION_BATTERY_SHARE` of the battery's reach."""
    given = cfg.planner.compensation_max_s
    plan_s = sum(s.planned_s for s in progress.stops if not s.compensation)
    if given is None:
        budget, why = COMPENSATION_PLAN_FRACTION * plan_s, (
            f"{COMPENSATION_PLAN_FRACTION:g} x the plan's {plan_s:.0f} s (planner.compensation_max_s)")
    else:
        budget, why = float(given), "planner.compensation_max_s"
    if reach_s is not None and COMPENSATION_BATTERY_SHARE * reach_s < budget:
        budget, why = COMPENSATION_BATTERY_SHARE * reach_s, (
            f"{COMPENSATION_BATTERY_SHARE:g} x the battery's reach of {reach_s:.0f} s")
    return budget, why


def _compensator(cfg: MissionConfig, reach_s: Callable[[], float | None] = lambda: None,
                 ) -> Callable[[MissionProgress, MissionPlan], CompensationPlan]:
    lamp = lamp_model(cfg)
    delta = cfg.position_error_m

    def compensate(progress: MissionProgress, plan: MissionPlan) -> CompensationPlan:
        reached = [s for s in progress.stops if s.status is StopStatus.DONE]
        skipped = [s for s in progress.stops if s.status is StopStatus.SKIPPED]
        outside_pos = [pos for pos in progress.outside_disc(delta) if progress.stops[pos].status is StopStatus.DONE]
        outside = [progress.stops[pos] for pos in outside_pos]
        # the dose delivered so far, at the poses where it was delivered
        points = dwell_points(progress, plan.room)
        faulty_pos = [pos for pos, s in enumerate(progress.stops) if s.status is StopStatus.SKIPPED] + outside_pos
        theirs = np.isin(points.stop, faulty_pos)
        budget_s, budget_from = compensation_budget(cfg, progress, reach_s())
        return plan_compensation(
            plan.room,
            reached_xy=np.array([[s.x_m, s.y_m] for s in reached]).reshape(-1, 2),
            delivered_s=points.dwell_s,
            delivered_xy=points.xy,
            skipped_xy=np.array([[s.x_m, s.y_m] for s in skipped]).reshape(-1, 2),
            outside_xy=np.array([[s.x_m, s.y_m] for s in outside]).reshape(-1, 2),
            lamp=lamp,
            room_eps_m=cfg.planner.room_eps_m,
            position_error_m=delta,
            faulty_planned_s=np.array([s.planned_s for s in skipped + outside]),
            faulty_pose_xy=points.xy[theirs],
            faulty_pose_s=points.dwell_s[theirs],
            max_extra_s=budget_s,
            budget_from=budget_from,
        )

    return compensate


# ------------------------------------------------------------------ the console's
class ThreadedMission:
    """A :class:`Mission` run in its own thread, publishing snapshots (for the console).

    Implements :class:`mission.snapshot.MissionController`.
    """

    def __init__(self, mission: Mission, *, publish_hz: float = 10.0) -> None:
        self.mission = mission
        if mission.ticker is None:
            mission.prepare()
        self.static = mission.static()
        self._latest: MissionSnapshot | None = None
        self._seq = 0
        self._period = 1.0 / publish_hz
        self._last_pub = -math.inf
        self._thread: threading.Thread | None = None
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        mission.on_tick = self._publish

    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_pub < self._period:
            return
        self._last_pub = now
        self._seq += 1
        self._latest = self.mission.snapshot(self._seq)

    def start(self) -> None:
        if self._thread is not None:
            return

        def body() -> None:
            try:
                self.result = self.mission.run()
            except BaseException as err:  # the UI shows it; the lamp is already off
                self.error = err
                log.exception("mission loop failed")
            finally:
                try:
                    self._publish(force=True)
                except Exception:
                    pass

        self._thread = threading.Thread(target=body, name="mission-loop", daemon=True)
        self._thread.start()

    def latest(self) -> MissionSnapshot | None:
        return self._latest

    def send(self, command: str) -> None:
        self.mission.operator.send(command)

    def shutdown(self) -> None:
        self.mission.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        self.mission.shutdown()

    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()
