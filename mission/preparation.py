"""Preparing a mission on a worker thread while the console is already on screen.

Preparing a mission (lock, plan, previous run, drivers: :meth:`mission.runner.Mission.prepare`)
can take a minute when the plan must be made. :class:`Preparation` runs the ``prepare``
callable on a thread of its own and keeps what the UI shows of it (:meth:`Preparation.view`:
the steps, the one running, the planner's stage and its fraction done); the UI polls it,
as it polls the mission's snapshots, and never waits on it.

Stopping (the operator quits, SIGTERM, the terminal closes): :meth:`Preparation.stop`
asks the ``prepare`` callable to end. It sees the request at its next step or planner
progress report (:meth:`Preparation.stage` and :meth:`Preparation.progress` raise
:class:`planning.interrupt.Interrupted`), and a HiGHS solve running meanwhile is cancelled
through the preparation's own :class:`planning.interrupt.StopToken` (the worker runs in its
:func:`~planning.interrupt.scope`): the solves of any other thread, and of whatever this
process plans after it, go on whether or not this worker has unwound yet. What the
callable took on the way is its to release (the runner releases its locks when a start-up
step raises); a controller it returns after the stop, nobody will run: it is shut down
here (locks released, drivers closed). The lamp is never switched on before the console
starts the controller.

The thread is a daemon thread, not a Textual thread worker: those run on asyncio's default
executor, which ``asyncio.run`` joins at the end of ``App.run``, so a solve that cannot be
cancelled would hold the terminal after the operator quit.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from mission.snapshot import MissionController
from planning import interrupt

log = logging.getLogger(__name__)

#: The steps shown before the runner reports any (``Mission.prepare``'s, in its order).
DEFAULT_STAGES: tuple[str, ...] = ("lock", "plan", "previous run", "drivers")


@dataclass(frozen=True)
class StageView:
    name: str
    status: str  # "pending", "active", "done"
    seconds: float | None  # time spent in it so far (None: not started)


@dataclass(frozen=True)
class PreparationView:
    """What the console shows of a preparation (immutable: safe across threads)."""

    seq: int  # increases with every change (the UI redraws only when it did)
    stages: tuple[StageView, ...]
    current: str | None  # the running step
    detail: str  # the planner's stage, e.g. "doseable" ("" when none reported)
    fraction: float | None  # of the planner's stage; None: unknown
    elapsed_s: float
    stopping: bool
    finished: bool


class Preparation:
    """``prepare(self)`` on a daemon thread (see the module docstring).

    ``prepare`` reports its steps with :meth:`stage` and the planner's progress with
    :meth:`progress` (both raise :class:`~planning.interrupt.Interrupted` once a stop was
    asked for) and returns the controller. ``clock`` measures the times shown (tests fix it).
    """

    def __init__(self, prepare: Callable[[Preparation], MissionController], *, name: str = "", dry_run: bool = False,
                 stages: Sequence[str] = DEFAULT_STAGES, clock: Callable[[], float] = time.monotonic) -> None:
        self._prepare = prepare
        #: the mission's name and whether it is a dry run (for the status bar)
        self.name = name
        self.dry_run = dry_run
        self._clock = clock
        self._lock = threading.Lock()
        self._names: list[str] = list(stages)
        self._started_at: dict[str, float] = {}
        self._ended_at: dict[str, float] = {}
        self._current: str | None = None
        self._detail = ""
        self._fraction: float | None = None
        self._seq = 0
        self._t0: float | None = None
        self._t_end: float | None = None
        self._thread: threading.Thread | None = None
        self._done = threading.Event()
        self._stop = threading.Event()
        self._stop_signal: int | None = None
        #: stops the worker's solves (and only its own)
        self._token = interrupt.StopToken()
        self._result: MissionController | None = None
        self._taken = False
        #: what ``prepare`` raised (its own failure, or ``Interrupted`` after a stop)
        self.error: BaseException | None = None

    # ------------------------------------------------------------ the UI's side
    def start(self) -> None:
        """Start the worker thread (once)."""
        with self._lock:
            if self._thread is not None or self._done.is_set():  # running, or stopped before it started
                return
            self._t0 = self._clock()
            self._seq += 1
            self._thread = threading.Thread(target=self._body, name="mission-prepare", daemon=True)
            self._thread.start()

    @property
    def started(self) -> bool:
        return self._thread is not None

    def done(self) -> bool:
        """The worker has ended (with a result, an error, or stopped)."""
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for the worker to end; True if it did."""
        return self._done.wait(timeout_s)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def stop(self, signum: int | None = None) -> None:
        """Ask ``prepare`` to end (safe from any thread, idempotent). A controller it
        returned and nobody took is shut down."""
        discard: MissionController | None = None
        with self._lock:
            if not self._stop.is_set():
                self._stop_signal = signum
                self._stop.set()
                self._seq += 1
            if self._thread is None and not self._done.is_set():  # never started: it never will
                self.error = interrupt.Interrupted(signum)
                self._finish_locked()
            elif self._thread is not None and not self._done.is_set():
                if not self._token.requested:
                    log.info("preparation: stop requested%s",
                             f" ({interrupt.signal_name(signum)})" if signum is not None else "")
                    self._token.request(signum)  # a HiGHS solve on the worker ends too
            elif self._result is not None and not self._taken:
                discard, self._result = self._result, None
        if discard is not None:
            self._discard(discard)

    def take(self) -> MissionController | None:
        """The controller, once ``prepare`` returned it (None before, after a failure, or
        after a stop); whoever takes it runs and shuts it down."""
        with self._lock:
            if self._stop.is_set() or self._result is None:
                return None
            result, self._result = self._result, None
            self._taken = True
            return result

    def view(self) -> PreparationView:
        with self._lock:
            now = self._t_end if self._t_end is not None else self._clock()
            stages = []
            for name in self._names:
                start = self._started_at.get(name)
                end = self._ended_at.get(name)
                status = "pending" if start is None else "done" if end is not None else "active"
                stages.append(StageView(name, status, None if start is None else (end if end is not None else now)
                                        - start))
            return PreparationView(
                seq=self._seq,
                stages=tuple(stages),
                current=self._current,
                detail=self._detail,
                fraction=self._fraction,
                elapsed_s=0.0 if self._t0 is None else now - self._t0,
                stopping=self._stop.is_set(),
                finished=self._done.is_set(),
            )

    # ------------------------------------------------------------ the worker's side
    def check(self) -> None:
        """Raise :class:`~planning.interrupt.Interrupted` if a stop was asked for."""
        if self._stop.is_set():
            raise interrupt.Interrupted(self._stop_signal)

    def stage(self, name: str) -> None:
        """A step starts (the previous one is done)."""
        self.check()
        with self._lock:
            now = self._clock()
            self._end_current_locked(now)
            if name not in self._names:
                self._names.append(name)
            self._current = name
            self._started_at[name] = now
            self._ended_at.pop(name, None)
            self._detail, self._fraction = "", None
            self._seq += 1
        log.debug("preparation: %s", name)

    def progress(self, stage: str, fraction: float) -> None:
        """The planner's progress (the ``progress`` callback of ``make_plan``)."""
        self.check()
        with self._lock:
            fraction = 0.0 if math.isnan(fraction) else min(max(float(fraction), 0.0), 1.0)
            if (stage, fraction) != (self._detail, self._fraction):
                self._detail, self._fraction = stage, fraction
                self._seq += 1

    def _end_current_locked(self, now: float) -> None:
        if self._current is not None and self._current not in self._ended_at:
            self._ended_at[self._current] = now

    def _finish_locked(self) -> None:
        now = self._clock()
        if self.error is None:
            self._end_current_locked(now)
        self._t_end = now
        self._seq += 1
        self._done.set()

    def _body(self) -> None:
        result: MissionController | None = None
        error: BaseException | None = None
        try:
            with interrupt.scope(self._token):
                result = self._prepare(self)
        except BaseException as err:  # handed to the UI, which ends and reports it
            error = err
            if isinstance(err, KeyboardInterrupt):
                log.info("preparation stopped: %s", err)
            else:
                log.debug("preparation failed", exc_info=True)
        discard: MissionController | None = None
        with self._lock:
            self.error = error
            if result is not None:
                if self._stop.is_set():
                    discard = result  # nobody will run it
                else:
                    self._result = result
            self._finish_locked()
        if discard is not None:
            self._discard(discard)

    @staticmethod
    def _discard(controller: MissionController) -> None:
        log.info("preparation: stopped after the controller was built; shutting it down")
        try:
            controller.shutdown()
        except Exception:
            log.exception("could not shut down the prepared controller")
