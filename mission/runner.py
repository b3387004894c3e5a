"""Running a mission: config -> room and plan -> drivers -> tree -> loop -> journal, report.

:class:`Mission` does the work in the calling thread (headless runs, cron);
:class:`mission.threaded.ThreadedMission` runs the same loop in a thread and publishes
:class:`~mission.snapshot.MissionSnapshot` s for the console. The plan comes from
:mod:`mission.plan`, the drivers from :mod:`mission.hardware`, the compensation pass
from :mod:`mission.compensation`.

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
import os
import shlex
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.base import LampState
from drivers.clock import Clock, MonotonicClock, SimClock
from mission.compensation import make_compensator
from mission.config import MissionConfig
from mission.errors import RunRefused
from mission.exitcodes import ExitCode
from mission.hardware import (
    build_drivers,
    lamp_hours_path,
    make_navigator,
    restore_lamp_hours,
    safety_policy,
    save_lamp_hours,
)
from mission.heldlog import emit_held, held
from mission.journal import Journal
from mission.plan import PreparedPlan, lamp_model, prepare_plan
from mission.previous import PreviousRun, StartFlags
from mission.report import write_report
from planning import interrupt
from planning.route.paths import make_path_to
from trees.build import create_root
from trees.context import MissionContext, MissionPlan, Operator
from trees.progress import MissionProgress, Outcome
from trees.runtime import LoopStats, MissionTicker, run_until_done
from trees.watchdog import LampWatchdog

log = logging.getLogger(__name__)

#: A dry run's lamp watchdog trips only on stalls of at least this much wall time (see
#: :class:`trees.watchdog.LampWatchdog`); a robot's trips at ``safety.watchdog_periods``.
DRY_RUN_WATCHDOG_MIN_S = 1.0

#: Dry-run step while driving with the sim navigator (mission seconds).
DRY_RUN_DRIVE_STEP_S = 0.5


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


# ------------------------------------------------------------------------ mission
class Mission:
    """One run of a mission config (see the module docstring)."""

    def __init__(self, cfg: MissionConfig, options: RunOptions, *, operator: Operator | None = None) -> None:
        self.cfg = cfg
        self.options = options
        self.run_dir = Path(options.run_dir) if options.run_dir is not None else cfg.run_dir
        unattended = cfg.safety.unattended if options.headless else False
        self.operator = operator or Operator(unattended=unattended)
        #: ``DriverContext.shared`` of the run: the ROS 2 runtime its ros2 parts share
        self.shared: dict[str, Any] = {}
        self.ros2: Any = None  #: mission.ros2.Ros2Parts of a run on ROS 2 (not in a dry run)
        self.clock: Clock
        if options.dry_run:
            self.clock = SimClock()
        elif cfg.ros2.use_sim_time:
            from mission.ros2 import make_clock

            self.clock = make_clock(cfg, self.shared)
        else:
            self.clock = MonotonicClock()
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
        #: the previous run of the run directory and what it means for this one
        self.previous = PreviousRun(
            self.run_dir,
            StartFlags(resume=options.resume, ack_unclean=options.ack_unclean, headless=options.headless,
                       resumes_unattended=self.resumes_unattended),
            config_path=cfg.path, command=self.command, note=self.note, warn=self._warn,
            rebuild_report=self._rebuild_report)
        #: The signal (SIGINT / SIGTERM) that stopped the loop, if one did.
        self._signal: int | None = None
        #: log records of the signal handler's work, written once it has returned
        self._held_records: list[tuple[logging.Handler, logging.LogRecord]] = []
        #: Why :meth:`request_stop` stopped the loop, when it was given a cause.
        self._stop_cause: str | None = None

    # -- start-up ---------------------------------------------------------------
    def note(self, text: str) -> None:
        self.notes.append(text)
        if self.ctx is not None:
            self.ctx.note(text)
        else:
            log.info(text)

    def _warn(self, text: str) -> None:
        """A note that reaches a cron log too (warnings go to stderr)."""
        self.notes.append(text)
        log.warning(text)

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

    def _rebuild_report(self, progress: MissionProgress, plan: MissionPlan) -> None:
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
                audit_edge_levels=self.cfg.planner.audit_edge_levels,
                position_error_m=self.cfg.position_error_m,
                extra={"sim_time_s": None, "wall_time_s": None, "dry_run": self.options.dry_run,
                       "rebuilt": "the run was stopped before it wrote this report; rebuilt from its journal"
                                  " by the next run"},
            )
        except Exception as err:  # noqa: BLE001 - the new run goes on; the archived journal holds the run
            log.warning("could not rebuild the report of the finished run %s: %s", progress.run_id, err)
        else:
            self.note(f"rebuilt the missing report of run {progress.run_id}: {path}")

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
            wait_ready = getattr(self.clock, "wait_ready", None)  # ROS time: /clock must be there
            if wait_ready is not None:
                wait_ready()
            stage("plan")
            self.prepared = prepare_plan(self.cfg, self.run_dir, log_note=self.note, progress=plan_progress)
            plan = self.prepared.mission_plan
            stage("previous run")
            progress = self.previous.progress_for(plan)
            # a resumed run's journal continues the interrupted one's, seq included
            self.journal = Journal(self.run_dir, seq=self.previous.resume_seq)
            self.journal.attach(progress)
            resumed = self.previous.resumed
            resume: dict[str, Any] = {} if resumed is None else {"resume": resumed}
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
        if not self.options.dry_run and cfg.uses_ros2:
            from mission.ros2 import ros2_parts

            self.ros2 = ros2_parts(cfg, self.clock, self.shared, room=plan.room)
        drivers, world = build_drivers(cfg, self.clock, self.run_dir, dry_run=self.options.dry_run,
                                       room=plan.room, scenario=self.options.scenario, shared=self.shared)
        self.world = world
        restore_lamp_hours(self.lamp_hours_path, drivers.lamp)
        safety = cfg.safety
        policy = safety_policy(cfg, unattended=self.operator.unattended)
        navigator, pose_source = make_navigator(cfg, drivers, self.clock, world, plan, ros2=self.ros2)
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
            compensate=make_compensator(cfg, reach_s=lambda: ctx.battery_reach_s),
            dock_xy=None if dock is None else (dock[0], dock[1]),
            start_xy=(start[0], start[1]),
            arrival_tolerance_m=cfg.robot.arrival_tolerance_m,
            position_error_m=cfg.position_error_m,
            nav_retries=cfg.robot.nav_retries,
            tick_period_s=tick_period,
            pose_source=pose_source,
            credit_gate=None if self.ros2 is None else self.ros2.credit_gate,
        )
        self.ctx = ctx
        root = create_root(ctx, max_hold_s=safety.max_hold_s)
        self.watchdog = LampWatchdog(drivers, tick_period, periods=safety.watchdog_periods,
                                     min_limit_s=DRY_RUN_WATCHDOG_MIN_S if self.options.dry_run else 0.0,
                                     on_trip=self._on_watchdog)
        self.ticker = MissionTicker(root, ctx, watchdog=self.watchdog)

    @property
    def lamp_hours_path(self) -> Path:
        """The lamp-hours counter of this mission's lamp (see :func:`mission.hardware.lamp_hours_path`)."""
        return lamp_hours_path(self.run_dir, dry_run=self.options.dry_run)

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
                # at once, before the loop notices; what the drivers log meanwhile is held
                # and written after the loop (the signal may have come mid-write of a log
                # line: writing from here would re-enter that stream)
                with held(self._held_records):
                    ctx.drivers.safe_state()
            interrupt.request_stop(signum)  # a compensation solve on its worker thread ends too
            self._stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            old.append((sig, signal.signal(sig, handler)))
        return old

    def _journal_signal(self, signum: int) -> None:
        """The signal in the journal with its real cause; a dwell or hold it cut short is
        an interruption with that cause (ended with the run, at shutdown)."""
        self._journal_interruption("signal", signal_cause(signum), signal=interrupt.signal_name(signum))

    def _journal_interruption(self, event: str, why: str, **fields: Any) -> None:
        """``event`` (with ``fields``, the phase and the stop) in the journal; a dwell or hold
        it cut short is an interruption caused by ``why``. Never raises (logged instead)."""
        ctx = self.ctx
        if ctx is None:
            return
        now = self.clock.now()
        progress = ctx.progress
        try:
            progress.event(event, t_s=now, **fields, phase=progress.phase, stop=ctx.at_stop)
            if progress.outcome is None and progress.phase not in ("start", "finished"):
                progress.interrupt(why, now, ctx.at_stop)
        except Exception:
            log.exception("could not journal the %s", event)

    def request_stop(self, cause: str | None = None) -> None:
        """Ask the loop to end (lamp off first); safe from any thread. With ``cause`` (why
        nobody supervises the run any more, e.g. its server process is gone) the stop is
        journalled as an interruption with that cause, as a signal's is, and the outcome
        says it."""
        ctx = self.ctx
        if cause is not None and self._stop_cause is None:
            self._stop_cause = cause
            if ctx is not None and ctx.lamp_lost is None:
                ctx.lamp_lost = cause  # before the lamp goes off: not taken for a watchdog trip
        if ctx is not None:
            ctx.drivers.safe_state()
        self._stop.set()

    def _journal_stop_cause(self, cause: str) -> None:
        """A stop with a cause (:meth:`request_stop`) in the journal; a dwell or hold it
        cut short is an interruption with that cause."""
        self._journal_interruption("stop_requested", cause, cause=cause)

    def _next_event_s(self) -> float | None:
        """When the sim world next needs a step (a dry run lands a tick there)."""
        world = self.world
        if world is None:
            return None
        ctx = self.ctx
        if ctx is None:
            raise RuntimeError("the mission is not prepared (call prepare() first)")
        pos = ctx.progress.next_stop()
        if pos is not None and ctx.at_stop == pos:
            stop = ctx.progress.stops[pos]
            return world.next_wakeup(poll_period_s=ctx.tick_period_s, stop_index=pos,
                                     dwell_planned_s=stop.planned_s, dwell_delivered_s=stop.delivered_s)
        return world.next_wakeup(poll_period_s=ctx.tick_period_s)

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
        if self.ros2 is not None:
            try:  # a status, not a safety action: it must not stop the mission
                self.ros2.publish_status(ctx, _bb_hazards())
            except Exception:
                log.exception("ROS 2: could not publish the status")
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
            if self.ros2 is not None:
                self.ros2.open()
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
                emit_held(self._held_records)
                if self._signal is not None:
                    self._journal_signal(self._signal)
                elif self._stop_cause is not None:
                    self._journal_stop_cause(self._stop_cause)
                self.shutdown(error=error)
            finally:
                # restored after the shutdown: a second signal meanwhile must not unwind it
                for sig, prev in old_signals:
                    signal.signal(sig, prev)
                emit_held(self._held_records)  # what a signal during the shutdown held
                if self._signal is not None:
                    interrupt.clear()  # the solves of whatever this process does next may run
        outcome = ctx.progress.outcome or (
            Outcome.INTERRUPTED.text(f"by {interrupt.signal_name(self._signal)}", sep=" ")
            if self._signal is not None
            else Outcome.INTERRUPTED.text() if self._stop_cause is None
            else Outcome.INTERRUPTED.text(self._stop_cause))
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
                save_lamp_hours(self.lamp_hours_path, lamp_hours)
                if self.ros2 is not None:
                    self.ros2.close()  # the nav2 goal cancelled, localisation and status closed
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
                audit_edge_levels=self.cfg.planner.audit_edge_levels,
                position_error_m=self.cfg.position_error_m,
                not_doseable=plan.not_doseable,
                extra={"dry_run": self.options.dry_run, "plan_source": self.prepared.source,
                       "ticks": None if self.ticker is None else self.ticker.ticks,
                       "journal_recovery": self.previous.journal_recovery, "resume": self.previous.resumed,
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
        close_clock = getattr(self.clock, "close", None)  # ROS time: its /clock subscription
        if close_clock is not None:
            try:
                close_clock()
            except Exception:
                log.warning("could not close the clock", exc_info=True)
        if self.robot_lock is not None:
            self.robot_lock.release()
            self.robot_lock = None
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    # -- for user interfaces ------------------------------------------------------
    def elapsed_s(self) -> tuple[float, float]:
        """Mission time and wall time since the loop started (s)."""
        return self.clock.now() - self._sim0, time.monotonic() - self._wall0

    @property
    def lamp_at_close(self) -> tuple[LampState, LampState] | None:
        """The lamp's commanded and read state just before the drivers closed (None while
        they are open): what snapshots report after the run (a closed driver reads unknown)."""
        return self._lamp_at_close


def _bb_hazards() -> list[str]:
    """The hazards the sensors behaviour found in the last tick (blackboard)."""
    import py_trees

    try:
        return list(py_trees.blackboard.Blackboard.get("/hazards") or [])
    except KeyError:
        return []
