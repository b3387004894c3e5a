"""A scripted mission controller for the console's tests (no tree, no drivers).

:class:`ScriptedController` implements :class:`mission.snapshot.MissionController` with a
tiny state machine over a fixed L-shaped room with five stops. It publishes plausible
:class:`MissionSnapshot` s (lamp, interlocks, battery, driver health, pose, stops, a
py_trees-style tree rendering, events) and records every command the UI sends.

Two ways to drive it:

* deterministic: ``ScriptedController(autorun=False)``; the test calls :meth:`step`
  (each step advances the mission clock by ``dt_s`` and publishes one snapshot), so
  snapshot tests are byte-stable;
* live: ``autorun=True``; :meth:`start` runs the loop in its own thread every
  ``period_s`` of wall time, like the real runner.

Like the real loop, commands are queued by :meth:`send` and applied at the next step;
a door opening (:meth:`open_door`) or ``pause`` switches the lamp off in that same step.
``lamp_lag_steps`` delays the lamp read-back behind the command, as a real relay with
a light sensor does.

Run ``python -m tests.console_controller`` for a live console on it (``--shutdown-file
PATH`` writes a line there when :meth:`shutdown` runs; the console tests use it to check
that a closed terminal switches the lamp off).
"""

from __future__ import annotations

import argparse
import logging
import math
import queue
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mission.snapshot import DriverHealthView, MissionSnapshot, MissionStatic, StopView

if TYPE_CHECKING:
    from mission.runlock import RunLock

log = logging.getLogger(__name__)

COMMANDS = ("arm", "pause", "resume", "abort", "skip")

#: An L-shaped 8 m x 6 m room with a 1 m x 1 m table in it (exterior first, then the hole).
ROOM_RINGS: tuple[tuple[tuple[float, float], ...], ...] = (
    ((0.0, 0.0), (8.0, 0.0), (8.0, 3.5), (5.0, 3.5), (5.0, 6.0), (0.0, 6.0), (0.0, 0.0)),
    ((2.0, 2.0), (3.0, 2.0), (3.0, 3.0), (2.0, 3.0), (2.0, 2.0)),
)
DOCK_XY = (0.6, 0.6)
#: (x_m, y_m, planned_s) in visiting order.
STOPS: tuple[tuple[float, float, float], ...] = (
    (1.2, 1.4, 120.0),
    (4.0, 1.2, 90.0),
    (7.0, 1.8, 150.0),
    (3.8, 4.6, 60.0),
    (1.2, 4.8, 100.0),
)
#: Route polylines: dock -> stop 1, stop 1 -> stop 2, ..., last stop -> dock.
LEGS: tuple[tuple[tuple[float, float], ...], ...] = (
    (DOCK_XY, (1.2, 1.4)),
    ((1.2, 1.4), (2.5, 1.4), (4.0, 1.2)),
    ((4.0, 1.2), (7.0, 1.8)),
    ((7.0, 1.8), (4.5, 3.2), (3.8, 4.6)),
    ((3.8, 4.6), (1.2, 4.8)),
    ((1.2, 4.8), (1.0, 3.0), DOCK_XY),
)
DRIVERS = (("lamp", "lcus"), ("safety", "numato"), ("drive", "odrive"), ("battery", "sim"))

COUNTDOWN_S = 10.0
WARMUP_S = 5.0
SPEED_MPS = 0.4
RETURN_LEG = len(LEGS) - 1


@dataclass
class _State:
    t_s: float = 0.0
    phase: str = "Confirm"
    outcome: str | None = None
    lamp_commanded: str = "off"
    awaiting_confirmation: bool = True
    paused: bool = False
    aborting: bool = False
    door_closed: bool = True
    motion: bool = False
    estop_pressed: bool = False
    battery_fraction: float = 0.92
    leg: int = 0  # the leg being driven (leg i ends at stop i; the last one at the dock)
    leg_s_m: float = 0.0  # distance along the leg
    at_stop: bool = False
    resume_phase: str = "WarmUp"  # where the countdown goes when it ends
    phase_t0_s: float = 0.0


def _leg_length_m(leg: tuple[tuple[float, float], ...]) -> float:
    return sum(math.dist(a, b) for a, b in pairwise(leg))


def _along(leg: tuple[tuple[float, float], ...], s_m: float) -> tuple[float, float, float]:
    """Position and heading at distance ``s_m`` along a polyline."""
    for a, b in pairwise(leg):
        seg_m = math.dist(a, b)
        yaw = math.atan2(b[1] - a[1], b[0] - a[0])
        if s_m <= seg_m or (a, b) == (leg[-2], leg[-1]):
            f = min(1.0, s_m / seg_m) if seg_m > 0 else 1.0
            return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), yaw)
        s_m -= seg_m
    return (leg[-1][0], leg[-1][1], 0.0)


class ScriptedController:
    """A deterministic stand-in for the mission runner (see the module docstring)."""

    def __init__(self, *, autorun: bool = False, dt_s: float = 1.0, period_s: float = 0.02,
                 lamp_lag_steps: int = 0, name: str = "demo-room", dry_run: bool = True,
                 shutdown_file: Path | None = None) -> None:
        self.static = MissionStatic(name=name, room_rings=ROOM_RINGS, legs=LEGS, dry_run=dry_run,
                                    run_dir="runs/demo-room")
        self.autorun = autorun
        self.dt_s = dt_s
        self.period_s = period_s
        self.lamp_lag_steps = lamp_lag_steps
        self.shutdown_file = shutdown_file
        self.commands: list[str] = []  # every command sent, in order
        self.shutdown_calls = 0
        self.started = False
        self._queue: queue.Queue[str] = queue.Queue()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._s = _State()
        self._planned = [p for _, _, p in STOPS]
        self._delivered = [0.0] * len(STOPS)
        self._status = ["pending"] * len(STOPS)
        self._lamp_history: list[str] = []  # commanded lamp per step, for the read-back lag
        self._events: list[str] = []
        self._driver_state = {name: ("ok", "") for name, _ in DRIVERS}
        self._seq = 0
        self._pending_door: bool | None = None  # a scripted door change, read at the next step
        self._home_leg: tuple[tuple[float, float], ...] | None = None  # set by an abort
        self._latest: MissionSnapshot | None = None
        self._event("mission loaded: 5 stops, 520 s of dwell")
        self._event("waiting for the operator to confirm the room is clear")
        self._publish()

    # ------------------------------------------------------------ the protocol
    def start(self) -> None:
        self.started = True
        if self.autorun and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="scripted-mission", daemon=True)
            self._thread.start()

    def latest(self) -> MissionSnapshot | None:
        return self._latest  # replaced atomically; snapshots are immutable

    def send(self, command: str) -> None:
        if command not in COMMANDS:
            raise ValueError(f"unknown operator command {command!r}")
        self.commands.append(command)
        self._queue.put(command)

    def shutdown(self) -> None:
        self.shutdown_calls += 1
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            if self._s.lamp_commanded == "on":
                self._event("shutdown: lamp off, motors stopped")
            self._s.lamp_commanded = "off"
            self._lamp_history = ["off"] * (self.lamp_lag_steps + 1)
            if self._s.outcome is None:
                self._s.outcome = "interrupted"
            self._publish()
        if self.shutdown_file is not None and self.shutdown_calls == 1:
            lamp = self._latest.lamp_state if self._latest is not None else "unknown"
            self.shutdown_file.write_text(f"shutdown lamp={lamp}\n")

    def finished(self) -> bool:
        return self._s.outcome is not None

    # ------------------------------------------------------------ scripting
    def open_door(self) -> None:
        """The door opens (takes effect at the next step, like a sensor read)."""
        with self._lock:
            self._pending_door = False

    def close_door(self) -> None:
        with self._lock:
            self._pending_door = True

    def set_driver(self, name: str, state: str, reason: str = "") -> None:
        with self._lock:
            self._driver_state[name] = (state, reason)

    def steps(self, n: int) -> MissionSnapshot:
        for _ in range(n):
            self.step()
        assert self._latest is not None
        return self._latest

    def step(self) -> MissionSnapshot:
        """Apply queued commands and scripted inputs, advance ``dt_s``, publish."""
        with self._lock:
            self._step_locked()
            self._publish()
        assert self._latest is not None
        return self._latest

    # ------------------------------------------------------------ internals
    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self._s.outcome is not None:
                continue
            self.step()

    def _event(self, text: str) -> None:
        self._events.append(f"{self._s.t_s:7.1f}s {text}")
        del self._events[:-50]

    def _set_phase(self, phase: str) -> None:
        self._s.phase = phase
        self._s.phase_t0_s = self._s.t_s

    def _lamp(self, on: bool, why: str) -> None:
        new = "on" if on else "off"
        if self._s.lamp_commanded != new:
            self._s.lamp_commanded = new
            self._event(f"lamp {new}: {why}")

    def _hazards(self) -> tuple[str, ...]:
        s = self._s
        out = []
        if not s.door_closed:
            out.append("door open")
        if s.motion:
            out.append("motion")
        if s.estop_pressed:
            out.append("e-stop")
        return tuple(out)

    def _step_locked(self) -> None:
        s = self._s
        if s.outcome is not None:
            return
        if self._pending_door is not None:
            if s.door_closed != self._pending_door:
                s.door_closed = self._pending_door
                self._event("door closed" if s.door_closed else "door OPEN")
            self._pending_door = None
        while True:
            try:
                self._apply(self._queue.get_nowait())
            except queue.Empty:
                break
        # The safety guard: a hazard switches the lamp off in this same step.
        if self._hazards() and s.phase != "SafetyHold" and not s.aborting:
            self._lamp(False, "; ".join(self._hazards()))
            s.awaiting_confirmation = False
            if s.phase in ("Countdown", "WarmUp", "Navigate", "Dwell", "Hold"):
                s.resume_phase = "WarmUp"
            self._set_phase("SafetyHold")
        s.t_s += self.dt_s
        s.battery_fraction = max(0.0, s.battery_fraction - 0.00002 * self.dt_s)
        self._advance()

    def _apply(self, command: str) -> None:
        s = self._s
        if command == "arm":
            if s.awaiting_confirmation and not self._hazards():
                s.awaiting_confirmation = False
                self._event("confirmed by the operator")
                self._set_phase("Countdown")
            else:
                self._event("arm ignored: not waiting for confirmation")
        elif command == "pause":
            if s.phase in ("Countdown", "WarmUp", "Navigate", "Dwell"):
                self._lamp(False, "operator pause")
                s.paused = True
                self._set_phase("Hold")
                self._event("paused by the operator")
        elif command == "resume":
            if s.paused:
                s.paused = False
                s.awaiting_confirmation = True
                self._set_phase("Confirm")
                self._event("resume: waiting for the operator to confirm the room is clear")
        elif command == "abort":
            if not s.aborting:
                s.aborting = True
                s.paused = False
                s.awaiting_confirmation = False
                self._lamp(False, "operator abort")
                for i, st in enumerate(self._status):
                    if st == "active":
                        self._status[i] = "pending"
                self._go_home()
                self._event("aborted by the operator: returning to the dock")
        elif command == "skip":
            i = s.leg
            if i < len(STOPS) and self._status[i] in ("pending", "active"):
                self._status[i] = "skipped"
                self._event(f"stop {i} skipped by the operator")
                if s.phase in ("Navigate", "Dwell"):
                    self._next_leg()
                else:
                    s.leg += 1
                    s.leg_s_m = 0.0

    def _go_home(self) -> None:
        s = self._s
        x, y, _ = self._pose()
        s.leg = RETURN_LEG
        s.leg_s_m = 0.0
        self._home_leg = ((x, y), DOCK_XY)
        self._set_phase("Return")

    def _current_leg(self) -> tuple[tuple[float, float], ...]:
        s = self._s
        if s.leg == RETURN_LEG and self._home_leg is not None:
            return self._home_leg
        return LEGS[min(s.leg, RETURN_LEG)]

    def _pose(self) -> tuple[float, float, float]:
        s = self._s
        if s.phase == "Confirm" and s.leg == 0 and s.leg_s_m == 0.0:
            return (DOCK_XY[0], DOCK_XY[1], 0.0)
        return _along(self._current_leg(), s.leg_s_m)

    def _next_leg(self) -> None:
        s = self._s
        s.leg += 1
        s.leg_s_m = 0.0
        s.at_stop = False
        if s.leg >= RETURN_LEG:
            self._lamp(False, "tour complete")
            self._go_home()
        else:
            self._set_phase("Navigate")

    def _advance(self) -> None:
        s = self._s
        elapsed_s = s.t_s - s.phase_t0_s
        if s.phase == "SafetyHold":
            if not self._hazards():
                s.awaiting_confirmation = True
                self._set_phase("Confirm")
                self._event("hazard clear: waiting for the operator to confirm the room is clear")
        elif s.phase == "Countdown":
            if elapsed_s >= COUNTDOWN_S:
                self._lamp(True, "armed")
                self._set_phase("WarmUp")
        elif s.phase == "WarmUp":
            if elapsed_s >= WARMUP_S:
                self._set_phase("Dwell" if s.at_stop else "Navigate")
        elif s.phase == "Navigate":
            length_m = _leg_length_m(self._current_leg())
            s.leg_s_m = min(length_m, s.leg_s_m + SPEED_MPS * self.dt_s)
            if s.leg_s_m >= length_m:
                s.at_stop = True
                self._status[s.leg] = "active"
                self._event(f"at stop {s.leg}: dwell {self._planned[s.leg]:.0f} s")
                self._set_phase("Dwell")
        elif s.phase == "Dwell":
            i = s.leg
            self._status[i] = "active"
            self._delivered[i] = min(self._planned[i], self._delivered[i] + self.dt_s)
            if self._delivered[i] >= self._planned[i]:
                self._status[i] = "done"
                self._event(f"stop {i} done")
                self._next_leg()
        elif s.phase == "Return":
            length_m = _leg_length_m(self._current_leg())
            s.leg_s_m = min(length_m, s.leg_s_m + SPEED_MPS * self.dt_s)
            if s.leg_s_m >= length_m:
                s.outcome = "aborted" if s.aborting else (
                    "complete" if all(st == "done" for st in self._status) else "partial")
                self._set_phase("Done")
                self._event(f"docked: mission {s.outcome}")

    def _tree_text(self) -> str:
        s = self._s
        def mark(done: bool, running: bool) -> str:
            return "[*]" if running else "[✓]" if done else "[-]"
        order = ["Confirm", "Countdown", "WarmUp", "Tour", "Return"]
        ph = {"Navigate": "Tour", "Dwell": "Tour", "Hold": "Tour", "SafetyHold": "Tour", "Done": "Return"}
        cur = ph.get(s.phase, s.phase)
        idx = order.index(cur) if cur in order else 0
        lines = ["/_/ Root [*]", "    --> Sensors [✓] -- success", "    [o] Behaviours [*]"]
        hazard = bool(self._hazards())
        lines.append(f"        {{-}} Safety guard {'[*]' if hazard else '[✕]'}"
                     + (f" -- hold: {', '.join(self._hazards())}" if hazard else ""))
        lines.append(f"        {{-}} Mission {'[-]' if hazard else '[*]'}")
        for k, name in enumerate(order):
            running = (k == idx) and not hazard
            lines.append(f"            --> {name} {mark(k < idx, running)}"
                         + (f" -- {s.phase.lower()}" if running else ""))
            if name == "Tour":
                for i in range(len(STOPS)):
                    st = self._status[i]
                    m = "[*]" if st == "active" else "[✓]" if st == "done" else "[✕]" if st == "skipped" else "[-]"
                    fb = f" -- {self._delivered[i]:.0f}/{self._planned[i]:.0f} s" if st in ("active", "done") else ""
                    lines.append(f"                --> Stop {i} {m}{fb}")
        lines.append("        --> Idle [-]")
        return "\n".join(lines) + "\n"

    def _publish(self) -> None:
        s = self._s
        self._lamp_history.append(s.lamp_commanded)
        del self._lamp_history[: -(self.lamp_lag_steps + 1)]
        lamp_state = self._lamp_history[0]
        self._seq += 1
        stops = tuple(StopView(x, y, self._planned[i], self._delivered[i], self._status[i])
                      for i, (x, y, _) in enumerate(STOPS))
        drivers = tuple(DriverHealthView(name, kind, *self._driver_state[name]) for name, kind in DRIVERS)
        current = s.leg if s.leg < len(STOPS) and s.outcome is None else None
        self._latest = MissionSnapshot(
            t_s=s.t_s, wall_s=s.t_s / 60.0, seq=self._seq, phase=s.phase, outcome=s.outcome,
            lamp_commanded=s.lamp_commanded, lamp_state=lamp_state, hazards=self._hazards(),
            door_closed=s.door_closed, motion=s.motion, estop_pressed=s.estop_pressed,
            battery_fraction=round(s.battery_fraction, 4),
            battery_volts=round(22.0 + 3.2 * s.battery_fraction, 2),
            drivers=drivers, pose_xy_yaw=self._pose(), stops=stops, current_stop=current,
            awaiting_confirmation=s.awaiting_confirmation, paused=s.paused,
            tree_text=self._tree_text(), events=tuple(self._events[-20:]),
        )


# ------------------------------------------------------------------ a preparation held by the test
class ManualClock:
    """A clock the test (or :class:`HeldPreparation`) moves: the times shown stay fixed."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class LockedController(ScriptedController):
    """A scripted controller holding the run directory's lock until it is shut down (as
    the runner's does)."""

    lock: RunLock | None = None

    def shutdown(self) -> None:
        super().shutdown()
        lock, self.lock = self.lock, None
        if lock is not None:
            lock.release()


class HeldPreparation:
    """A ``prepare`` callable for :class:`mission.preparation.Preparation` standing in for
    the runner's, held where the test wants it.

    It takes ``RUN_DIR``'s lock (:class:`mission.runlock.RunLock`), reports the steps and
    some planner stages (moving ``clock`` by fixed amounts, when given), then "solves": a
    blocking call run as HiGHS is, through :func:`planning.interrupt.run_interruptible`,
    until the test sets :attr:`release` or a stop cancels it (:attr:`cancelled`). Then it
    raises ``fail``, or finishes the steps and returns a :class:`LockedController`. Like
    the runner, it releases the lock when a step raises.
    """

    def __init__(self, run_dir: Path, *, fail: BaseException | None = None,
                 clock: ManualClock | None = None) -> None:
        self.run_dir = run_dir
        self.fail = fail
        self.clock = clock
        self.controller = LockedController()
        self.solving = threading.Event()  #: the solve started (the preparation pane shows the planner's stage)
        self.release = threading.Event()  #: set by the test: the solve ends
        self.cancelled = threading.Event()  #: a stop cancelled the solve
        self.returned = threading.Event()  #: the controller was returned
        self.lock: object | None = None

    def _advance(self, seconds: float) -> None:
        if self.clock is not None:
            self.clock.t += seconds

    def _cancel(self) -> None:
        self.cancelled.set()
        self.release.set()

    def __call__(self, prep: Any) -> ScriptedController:
        """As the ``prepare`` of a :class:`mission.preparation.Preparation`."""
        return self.run(prep.stage, prep.progress)

    def run(self, on_stage: Callable[[str], None], plan_progress: Callable[[str, float], None]) -> ScriptedController:
        """As ``build_controller`` is told the steps and the planner's stages."""
        from mission.runlock import RunLock
        from planning import interrupt

        on_stage("lock")
        lock = RunLock(self.run_dir)
        lock.acquire()
        self.lock = lock
        try:
            self._advance(0.2)
            on_stage("plan")
            for stage, seconds in (("room", 0.4), ("grids", 1.1), ("views", 3.5)):
                self._advance(seconds)
                plan_progress(stage, 1.0)
            self._advance(7.3)
            plan_progress("doseable", 0.45)
            self.solving.set()
            interrupt.run_interruptible(lambda: self.release.wait(60.0), self._cancel, name="held-solve")
            if self.fail is not None:
                raise self.fail
            plan_progress("route", 1.0)
            on_stage("previous run")
            on_stage("drivers")
        except BaseException:
            lock.release()
            raise
        self.controller.lock = lock
        self.returned.set()
        return self.controller


def main() -> None:  # pragma: no cover - exercised through a pty by the console tests
    from mission.console import create_app

    parser = argparse.ArgumentParser(description="The operator console on a scripted mission.")
    parser.add_argument("--shutdown-file", type=Path, default=None)
    parser.add_argument("--dt", type=float, default=1.0, help="mission seconds per loop step")
    parser.add_argument("--period", type=float, default=0.05, help="wall seconds between steps")
    parser.add_argument("--arm-after", type=int, default=0,
                        help="arm and run this many steps before the UI starts (lamp on at start)")
    args = parser.parse_args()
    controller = ScriptedController(autorun=True, dt_s=args.dt, period_s=args.period,
                                    shutdown_file=args.shutdown_file)
    if args.arm_after:
        controller.send("arm")
        controller.steps(args.arm_after)
    app = create_app(controller)
    try:
        app.run()
    finally:
        controller.shutdown()
    sys.exit(app.return_code or 0)


if __name__ == "__main__":  # pragma: no cover
    main()
