"""Ticking a mission tree safely.

:class:`MissionTicker` wraps every tick: any exception raised inside it puts the
robot in its safe state (lamp off, motors stopped) before it propagates, and the
watchdog is kicked after every completed tick. :meth:`MissionTicker.shutdown`
interrupts the tree (every running behaviour's ``terminate`` runs: lamp off, motors
stopped) and forces the safe state again.

:func:`run_until_done` drives a ticker on a clock: in real time on a robot (fixed
tick period), or in a dry run on a :class:`~drivers.clock.SimClock`, skipping ahead to
the next time anything needs a tick (a dwell ending, a countdown, a scripted event),
so hours of mission run in seconds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import py_trees
from py_trees.common import Status

from drivers.clock import Clock, SimClock
from trees.context import MissionContext
from trees.watchdog import LampWatchdog

log = logging.getLogger(__name__)


class MissionTicker:
    def __init__(self, root: py_trees.behaviour.Behaviour, ctx: MissionContext,
                 *, watchdog: LampWatchdog | None = None) -> None:
        self.tree = py_trees.trees.BehaviourTree(root)
        self.ctx = ctx
        self.watchdog = watchdog
        self.ticks = 0

    @property
    def status(self) -> Status:
        return self.tree.root.status

    def tick(self) -> Status:
        try:
            self.tree.tick()
        except BaseException as err:
            self.ctx.drivers.safe_state()
            try:
                self.ctx.progress.event(
                    "tick_exception", t_s=self.ctx.clock.now(), error=f"{type(err).__name__}: {err}"
                )
            except Exception:
                log.exception("could not journal the tick exception")
            raise
        self.ticks += 1
        if self.watchdog is not None:
            self.watchdog.kick()
        return self.tree.root.status

    def shutdown(self) -> None:
        """Force the safe state, then stop every running behaviour (their ``terminate``
        runs: the lamp behaviour journals its lamp-off, the dwell its interruption pose).
        Nothing is credited from here on: the lamp went off with the safe state (or
        earlier, in a signal handler), not when ``terminate`` runs."""
        self.ctx.drivers.safe_state()
        if self.ctx.lamp_lost is None:
            self.ctx.lamp_lost = "mission shut down"
        try:
            self.tree.interrupt()  # py_trees: only ends a tick-tock loop, stops nothing
            self.tree.root.stop(Status.INVALID)
        except Exception:
            log.exception("error while stopping the tree")
        finally:
            self.ctx.drivers.safe_state()
            self.ctx.drivers.faults.flush()  # the counts of faults still repeating
            # an interruption still open (a signal cut a dwell short) ends with the run, so a
            # resumed run starts with none open
            try:
                self.ctx.progress.clear_interruption(self.ctx.clock.now())
            except Exception:
                log.exception("could not journal the end of the interruption")

    def done(self) -> bool:
        return self.status in (Status.SUCCESS, Status.FAILURE) or self.ctx.progress.outcome is not None


@dataclass
class LoopStats:
    ticks: int
    sim_s: float
    wall_s: float


def run_until_done(
    ticker: MissionTicker,
    clock: Clock,
    *,
    tick_period_s: float,
    dry_run: bool,
    max_step_s: float = 5.0,
    drive_step_s: float | None = None,
    speed: float | None = None,
    advance: Callable[[float], object] | None = None,
    next_event_s: Callable[[], float | None] | None = None,
    on_tick: Callable[[], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    max_sim_s: float = float("inf"),
) -> LoopStats:
    """Tick until the mission ends (or ``should_stop``).

    Dry run (``clock`` a SimClock): the clock jumps to the earliest of the next
    wake-up any behaviour asked for, the next scripted event, ``max_step_s`` ahead,
    and - while the robot drives - ``drive_step_s`` (default one tick period; a sim
    navigator that places the robot along its path can take longer steps); ``advance(dt)`` moves the clock
    and the sim world (default ``clock.sleep``).
    ``speed`` (dry run only) paces the loop to that many sim seconds per wall
    second instead of as fast as possible. Real time: one tick per period.
    """
    wall0 = time.monotonic()
    sim0 = clock.now()
    ctx = ticker.ctx
    ticker.tick()
    while not ticker.done():
        if should_stop is not None and should_stop():
            break
        if dry_run and ctx.waiting_on_worker:
            # A planner thread is working: its wall time is not mission time to skip.
            ctx.waiting_on_worker = False
            time.sleep(min(0.01, tick_period_s))
            if ticker.watchdog is not None:
                ticker.watchdog.kick()
        elif dry_run:
            if not isinstance(clock, SimClock):
                raise TypeError(f"a dry run needs a SimClock, got {type(clock).__name__}")
            now = clock.now()
            if now - sim0 > max_sim_s:
                raise RuntimeError(f"dry run exceeded {max_sim_s:.0f} s of mission time")
            horizon = now + max_step_s
            wake = ctx.wakeups.pop_earliest()
            if wake is not None and wake > now:
                horizon = min(horizon, wake)
            if next_event_s is not None:
                ev = next_event_s()
                if ev is not None and ev > now:
                    horizon = min(horizon, ev)
            if ctx.driving:  # the navigator needs its control period
                horizon = min(horizon, now + (drive_step_s or tick_period_s))
            dt = max(horizon - now, 1e-6)
            if advance is not None:
                advance(dt)
            else:
                clock.sleep(dt)
            if speed is not None and speed > 0:
                # Pacing for a person watching is a deliberate wait, not a stall: sleep
                # in slices and keep the watchdog informed that the loop is alive.
                target_wall = wall0 + (clock.now() - sim0) / speed
                while (pause := target_wall - time.monotonic()) > 0:
                    time.sleep(min(pause, tick_period_s / 2))
                    if ticker.watchdog is not None:
                        ticker.watchdog.kick()
        else:
            next_tick = time.monotonic() + tick_period_s
            pause = next_tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        ticker.tick()
        if on_tick is not None:
            on_tick()
    return LoopStats(ticks=ticker.ticks, sim_s=clock.now() - sim0, wall_s=time.monotonic() - wall0)
