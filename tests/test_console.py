"""Pilot tests of the operator console (mission/console.py) on the scripted controller.

What an operator relies on: arming only after a "yes" to the room-clear question,
pause / resume / skip / abort reaching the loop, a door opening shown within a second
with the lamp indicator going off, quit refused while the lamp is on (and allowed after
an abort once the lamp reads off), and the lamp never left on when the UI goes away:
quit, an exception in the UI, or the terminal closing (SIGHUP, in a real pty).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import io
import logging
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from rich.console import Console
from textual.pilot import Pilot
from textual.widgets import Button, ProgressBar, Static

from drivers.errors import DriverError
from mission import cli, cmd_console
from mission.console import ArmConfirmScreen, ConfirmScreen, ConsoleApp
from mission.console_map import draw_map
from mission.console_panes import (
    LampIndicator,
    StopTable,
    big_text,
    big_text_width,
    fmt_s,
    lamp_look,
    tree_lines,
    window,
)
from mission.errors import CliError
from mission.exitcodes import ExitCode
from mission.preparation import Preparation
from mission.runlock import RunBusy, RunLock
from mission.snapshot import MissionController, MissionSnapshot
from planning import interrupt
from planning.errors import InputError, PlanningError
from tests.conftest import REPO
from tests.console_controller import COUNTDOWN_S, WARMUP_S, HeldPreparation, ManualClock, ScriptedController

if TYPE_CHECKING:
    from mission.threaded import ThreadedMission

#: Steps (1 s each) from "arm" to the first dwell: countdown, warm-up, drive to stop 1.
TO_FIRST_DWELL = int(COUNTDOWN_S + WARMUP_S) + 4


def screen_text(app: ConsoleApp) -> str:
    """The characters on the terminal right now, modal dialogs over their background
    (what ``App.export_screenshot`` renders, as text: Textual has no public text export)."""
    width, height = app.size
    console = Console(width=width, height=height, file=io.StringIO(), record=True,
                      force_terminal=True, legacy_windows=False)
    console.print(app.screen._compositor.render_update(full=True, screen_stack=app._background_screens))
    return console.export_text()


async def settle(pilot: Pilot[Any], timeout_s: float = 10.0, until: Callable[[], object] | None = None) -> None:
    """Let the 10 Hz refresh pick up the latest snapshot (or wait for ``until()``)."""
    if until is None:
        await pilot.pause(0.25)
        return
    deadline = time.monotonic() + timeout_s
    while not until():
        assert time.monotonic() < deadline, "the console did not catch up in time"
        await pilot.pause(0.02)


async def shows(pilot: Pilot[None], text: str, *, present: bool = True, timeout_s: float = 10.0) -> None:
    """Wait until ``text`` is on (or off) the terminal: a repaint follows a change on
    the next idle moment, later on a loaded machine."""
    app = pilot.app
    assert isinstance(app, ConsoleApp)
    await settle(pilot, timeout_s=timeout_s, until=lambda: (text in screen_text(app)) == present)


def lamp_word(app: ConsoleApp) -> str:
    return app.query_one(LampIndicator).look.word


def snapshot_of(c: MissionController) -> MissionSnapshot:
    """The controller's latest snapshot, which the test knows there is by now."""
    snap = c.latest()
    assert snap is not None, "no snapshot yet"
    return snap


async def arm_and_light(pilot: Pilot[None], c: ScriptedController) -> None:
    """Arm through the modal and step the scripted loop into the first dwell."""
    await pilot.press("a")
    assert isinstance(pilot.app.screen, ArmConfirmScreen)
    await pilot.press("y")
    assert c.commands == ["arm"]
    c.steps(TO_FIRST_DWELL)
    await settle(pilot)
    assert snapshot_of(c).lamp_on
    assert isinstance(pilot.app, ConsoleApp)
    assert lamp_word(pilot.app) == "LAMP ON"


# ============================================================================ arming
@pytest.mark.asyncio
async def test_arm_answered_no_sends_nothing() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await settle(pilot)
        await shows(pilot, "press a to arm")
        await pilot.press("a")
        await settle(pilot, until=lambda: isinstance(app.screen, ArmConfirmScreen))
        await shows(pilot, "Arm the UVC lamp?")
        await shows(pilot, "Yes, room clear")
        assert app.screen.focused is app.screen.query_one("#no", Button)  # the safe default
        await pilot.press("n")
        assert not isinstance(app.screen, ConfirmScreen)
        assert c.commands == []
        await shows(pilot, "Arming cancelled")
        # escape and the focused "No" button answer no as well
        await pilot.press("a", "escape")
        await pilot.press("a", "enter")
        assert c.commands == []
        c.steps(30)
        await settle(pilot)
        assert lamp_word(app) == "LAMP OFF"
        assert snapshot_of(c).phase == "Confirm"


@pytest.mark.asyncio
async def test_arm_answered_yes_sends_arm_and_the_lamp_shows_on() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await settle(pilot)
        assert lamp_word(app) == "LAMP OFF"
        await pilot.press("a")
        await pilot.click("#yes")
        assert c.commands == ["arm"]
        assert not isinstance(app.screen, ConfirmScreen)
        c.steps(int(COUNTDOWN_S) - 1)
        await settle(pilot)
        assert lamp_word(app) == "LAMP OFF"  # still counting down
        c.steps(TO_FIRST_DWELL)
        await settle(pilot)
        assert lamp_word(app) == "LAMP ON"
        assert app.query_one(LampIndicator).has_class("-on")
        await shows(pilot, "█")  # drawn large


@pytest.mark.asyncio
async def test_arm_is_refused_when_the_loop_is_not_waiting_for_it() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await arm_and_light(pilot, c)
        await pilot.press("a")
        assert not isinstance(app.screen, ConfirmScreen)
        assert c.commands == ["arm"]
        await shows(pilot, "Not waiting for arming (phase Dwell)")


@pytest.mark.asyncio
async def test_door_opening_while_the_arm_dialog_is_up_disables_yes() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await settle(pilot)
        await pilot.press("a")
        assert not app.screen.query_one("#yes", Button).disabled
        c.open_door()
        c.step()
        await settle(pilot, until=lambda: app.screen.query_one("#yes", Button).disabled
                     and "Clear the hazard before arming" in screen_text(app))
        await pilot.press("y")  # refused: the dialog stays, nothing is sent
        assert isinstance(app.screen, ArmConfirmScreen)
        assert c.commands == []
        await pilot.press("n")
        assert c.commands == []


@pytest.mark.asyncio
async def test_a_snapshot_arriving_before_the_arm_dialog_is_composed_is_kept() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot)
        screen = ArmConfirmScreen(c.latest())
        app.push_screen(screen)
        c.open_door()
        screen.show(c.step())  # the refresh timer can fire before the dialog is mounted
        # the later snapshot is applied once the dialog is composed
        await settle(pilot, until=lambda: bool(screen.query("#yes")) and screen.query_one("#yes", Button).disabled)
        assert "OPEN" in str(screen.query_one("#interlocks", Static).render())


# ============================================================================ pause, resume, skip
@pytest.mark.asyncio
async def test_pause_turns_the_lamp_off_and_resume_is_sent() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await arm_and_light(pilot, c)
        await pilot.press("p")
        assert c.commands == ["arm", "pause"]
        snap = c.step()
        assert not snap.lamp_on and snap.paused
        await settle(pilot)
        assert lamp_word(app) == "LAMP OFF"
        await shows(pilot, "PAUSED")
        delivered_s = snap.stops[0].delivered_s
        c.steps(20)  # held: no dwell credited
        assert snapshot_of(c).stops[0].delivered_s == delivered_s
        await pilot.press("r")
        assert c.commands == ["arm", "pause", "resume"]
        c.step()
        await settle(pilot)
        await shows(pilot, "PAUSED", present=False)
        await shows(pilot, "press a to arm")  # resuming needs a new confirmation


@pytest.mark.asyncio
async def test_skip_marks_the_current_stop_skipped_in_the_table() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await arm_and_light(pilot, c)
        await pilot.press("s")
        assert c.commands[-1] == "skip"
        c.step()
        await settle(pilot)
        table = app.query_one(StopTable)
        assert table.current == 1  # the highlight follows the current stop
        rows = table.render().plain.splitlines()
        assert rows[0].split() == ["#", "planned", "delivered", "left", "status"]
        first = rows[1].split()
        assert first[:2] == ["0", "2:00"] and first[4] == "skipped"
        assert fmt_s(120 - snapshot_of(c).stops[0].delivered_s) == first[3]
        assert rows[2].split()[0] == "1"
        await shows(pilot, "skipped")


# ============================================================================ live updates
@pytest.mark.asyncio
async def test_door_opening_shows_within_one_second_and_the_lamp_goes_off() -> None:
    c = ScriptedController(autorun=True, dt_s=1.0, period_s=0.02)
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, until=lambda: (snap := c.latest()) is not None and snap.awaiting_confirmation)
        await pilot.press("a", "y")
        await settle(pilot, timeout_s=5.0, until=lambda: lamp_word(app) == "LAMP ON")
        await shows(pilot, "OPEN", present=False)
        t0 = time.monotonic()
        c.open_door()
        await settle(pilot, timeout_s=1.0,
                     until=lambda: lamp_word(app) == "LAMP OFF" and " OPEN " in screen_text(app))
        latency_s = time.monotonic() - t0
        assert latency_s < 1.0
        assert app.query_one(LampIndicator).has_class("-off")
        await shows(pilot, "door open")  # the hazard line
        snap = c.latest()
        assert snap is not None and not snap.lamp_on and snap.phase == "SafetyHold"


@pytest.mark.asyncio
async def test_redraws_only_when_seq_changes(monkeypatch: pytest.MonkeyPatch) -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    shown: list[int] = []
    async with app.run_test(size=(80, 24)) as pilot:
        real_show = app.show

        def counting_show(snap: MissionSnapshot) -> None:
            shown.append(snap.seq)
            real_show(snap)

        monkeypatch.setattr(app, "show", counting_show)
        c.step()
        await pilot.pause(0.6)  # about six refresh ticks, one new snapshot
        assert shown == [snapshot_of(c).seq]
        c.step()
        c.step()
        await pilot.pause(0.3)
        assert shown == [shown[0], shown[0] + 2]  # only the latest one is drawn


# ============================================================================ quit
@pytest.mark.asyncio
async def test_quit_is_refused_while_the_lamp_is_on() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await arm_and_light(pilot, c)
        await pilot.press("q")
        await pilot.press("ctrl+q")
        await settle(pilot)
        assert app.is_running
        assert c.shutdown_calls == 0
        await shows(pilot, "Quit refused: the lamp is on")
        assert snapshot_of(c).lamp_on


@pytest.mark.asyncio
async def test_quit_after_abort_waits_for_the_lamp_to_read_off() -> None:
    c = ScriptedController(lamp_lag_steps=3)
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("a", "y")
        c.steps(TO_FIRST_DWELL + 3)
        await settle(pilot)
        assert lamp_word(app) == "LAMP ON"
        await pilot.press("x")
        assert isinstance(app.screen, ConfirmScreen)
        await shows(pilot, "Abort the mission?")
        await pilot.press("y")
        assert c.commands == ["arm", "abort"]
        await pilot.press("q")
        await settle(pilot)
        assert app.is_running  # the lamp still reads on
        await shows(pilot, "Quitting as soon as the lamp reads off")
        snap = c.step()
        assert snap.lamp_commanded == "off" and snap.lamp_state == "on"
        await settle(pilot)
        assert app.is_running and c.shutdown_calls == 0
        c.steps(3)
        assert snapshot_of(c).lamp_state == "off"
        await settle(pilot, until=lambda: not app.is_running)
    assert c.shutdown_calls == 1


@pytest.mark.asyncio
async def test_abort_answered_no_sends_nothing() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await arm_and_light(pilot, c)
        await pilot.press("x", "n")
        assert c.commands == ["arm"]
        await pilot.press("q")
        await settle(pilot)
        assert app.is_running  # no abort: quit still refused


@pytest.mark.asyncio
async def test_quit_with_the_lamp_off_exits_and_shuts_the_mission_down() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot)
        assert c.started
        await pilot.press("q")
        await settle(pilot, until=lambda: not app.is_running)
    assert c.shutdown_calls == 1
    assert snapshot_of(c).outcome == "interrupted"


# ============================================================================ crash
class CrashingController(ScriptedController):
    """``latest()`` raises once ``crash`` is set: the UI's refresh timer blows up."""

    crash = False

    def latest(self) -> MissionSnapshot | None:
        if self.crash:
            raise RuntimeError("telemetry decode bug")
        return super().latest()


@pytest.mark.asyncio
async def test_an_exception_in_the_ui_shuts_the_mission_down_lamp_off() -> None:
    c = CrashingController()
    app = ConsoleApp(c)
    with pytest.raises(RuntimeError, match="telemetry decode bug"):
        async with app.run_test(size=(80, 24)) as pilot:
            await arm_and_light(pilot, c)
            c.crash = True
            await pilot.pause(0.5)
    assert c.shutdown_calls == 1
    c.crash = False
    snap = c.latest()
    assert snap is not None and snap.lamp_commanded == "off" and not snap.lamp_on


# ============================================================================ preparation
def held_console(run_dir: Path, *, fail: BaseException | None = None,
                 clock: ManualClock | None = None) -> tuple[ConsoleApp, Preparation, HeldPreparation]:
    """The console over a preparation the test holds in its planning (see HeldPreparation)."""
    held = HeldPreparation(run_dir, fail=fail, clock=clock)
    prep = Preparation(held, name="demo-room", dry_run=True, clock=clock if clock is not None else time.monotonic)
    return ConsoleApp(preparation=prep), prep, held


def lock_is_free(run_dir: Path) -> bool:
    lock = RunLock(run_dir)
    try:
        lock.acquire()
    except RunBusy:
        return False
    lock.release()
    return True


@pytest.fixture
def no_stop_left_behind() -> Iterator[None]:
    """A preparation's stop is its own (a :class:`planning.interrupt.StopToken`): it must
    never leave the process-wide stop request set, or the next plan made here would be
    cancelled."""
    yield
    assert not interrupt.stop_requested()
    interrupt.clear()


@pytest.mark.asyncio
async def test_the_preparation_shows_at_once_and_the_panes_take_over_when_it_is_done(
        tmp_path: Path, no_stop_left_behind: None) -> None:
    run_dir = tmp_path / "run"
    app, prep, held = held_console(run_dir)
    async with app.run_test(size=(100, 30)) as pilot:
        await shows(pilot, "Preparing the mission")
        assert app.query_one(ProgressBar) is not None
        await settle(pilot, until=held.solving.is_set)  # the plan is being made...
        await shows(pilot, "planner: doseable")  # ...and the console shows which stage, how far
        await shows(pilot, "45%")
        assert app.query_one(ProgressBar).progress == pytest.approx(0.45)
        assert "✓ lock" in screen_text(app)
        assert app.preparing and not held.returned.is_set() and not held.controller.started
        assert not lock_is_free(run_dir)  # the preparation holds it
        # only quitting works meanwhile: the mission's keys are not offered, and do nothing
        assert " a Arm " not in screen_text(app) and "q Quit" in screen_text(app)
        await pilot.press("a", "p", "x", "s")
        await pilot.pause(0.2)
        assert not isinstance(app.screen, ConfirmScreen) and held.controller.commands == []
        assert app.is_running
        held.release.set()  # the plan is made
        await shows(pilot, "press a to arm")
        assert app.controller is held.controller and held.controller.started and not app.preparing
        assert prep.view().finished and prep.take() is None  # the console took it
        await shows(pilot, "Preparing the mission", present=False)
        await shows(pilot, " a Arm ")
        assert held.controller.shutdown_calls == 0
        # the console as before: arm dialog, quit
        await pilot.press("a")
        await settle(pilot, until=lambda: isinstance(app.screen, ArmConfirmScreen))
        await pilot.press("n")
        await pilot.press("q")
        await settle(pilot, until=lambda: not app.is_running)
    assert held.controller.shutdown_calls == 1
    assert not app.quit_while_preparing and app.preparation_error is None
    assert lock_is_free(run_dir)


@pytest.mark.asyncio
@pytest.mark.parametrize("key", ["q", "ctrl+c", "ctrl+q"])
async def test_quitting_while_preparing_stops_it_and_releases_the_lock(
        tmp_path: Path, key: str, no_stop_left_behind: None) -> None:
    run_dir = tmp_path / "run"
    app, prep, held = held_console(run_dir)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, until=held.solving.is_set)
        assert not lock_is_free(run_dir)
        await pilot.press(key)
        await settle(pilot, until=lambda: not app.is_running)
    assert app.quit_while_preparing
    assert prep.wait(5.0), "the preparation did not stop"
    assert held.cancelled.is_set()  # the solve was cancelled (as HiGHS is), not waited for
    assert isinstance(prep.error, interrupt.Interrupted) and prep.error.signum is None
    assert app.preparation_error is None and app.controller is None
    assert not held.returned.is_set() and not held.controller.started
    assert lock_is_free(run_dir)  # released by the step that saw the stop


@pytest.mark.asyncio
async def test_a_signal_while_preparing_stops_it_and_ends_the_console_with_130(
        tmp_path: Path, no_stop_left_behind: None) -> None:
    run_dir = tmp_path / "run"
    app, prep, held = held_console(run_dir)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, until=held.solving.is_set)
        app._on_signal(signal.SIGTERM)  # what the loop's handler calls (not installed in a headless test)
        await settle(pilot, until=lambda: not app.is_running)
    assert app.return_code == ExitCode.INTERRUPTED and app.ended_by_signal == "SIGTERM"
    assert prep.wait(5.0) and held.cancelled.is_set()
    assert isinstance(prep.error, interrupt.Interrupted) and prep.error.signum == signal.SIGTERM
    assert not app.quit_while_preparing and app.controller is None and not held.controller.started
    assert lock_is_free(run_dir)


@pytest.mark.asyncio
@pytest.mark.parametrize("error", [
    CliError("refused: robot demo is busy", ExitCode.BUSY),
    PlanningError("nothing reachable from the start pose"),
    DriverError("lamp: /dev/ttyUSB0: cannot open"),
], ids=["busy", "planning", "driver"])
async def test_a_failed_preparation_ends_the_console_with_its_error(
        tmp_path: Path, error: Exception, no_stop_left_behind: None) -> None:
    run_dir = tmp_path / "run"
    app, prep, held = held_console(run_dir, fail=error)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, until=held.solving.is_set)
        held.release.set()
        await settle(pilot, until=lambda: not app.is_running)  # it ends by itself
    assert app.preparation_error is error and prep.error is error
    assert not held.returned.is_set() and not held.controller.started and app.controller is None
    assert lock_is_free(run_dir)


def test_a_controller_finished_after_the_stop_is_shut_down_by_the_preparation(
        no_stop_left_behind: None) -> None:
    """The operator quits just as the last step ends: the controller nobody will run is
    shut down (its locks released), whether it comes after the stop or before it."""
    c = ScriptedController()
    go = threading.Event()

    def prepare(prep: Preparation) -> MissionController:
        prep.stage("drivers")
        go.wait(10.0)  # a step that looks at no stop request
        return c

    prep = Preparation(prepare)
    prep.start()
    prep.stop()
    go.set()
    assert prep.wait(5.0)
    assert prep.take() is None and prep.error is None
    assert c.shutdown_calls == 1
    # built, not yet taken, then stopped
    c2 = ScriptedController()
    prep2 = Preparation(lambda p: c2)
    prep2.start()
    assert prep2.wait(5.0)
    prep2.stop()
    assert prep2.take() is None and c2.shutdown_calls == 1
    # stopped before it started: it never starts
    prep3 = Preparation(lambda p: pytest.fail("started after the stop"))
    prep3.stop()
    prep3.start()
    assert prep3.done() and isinstance(prep3.error, interrupt.Interrupted)


def test_a_stopped_preparation_still_unwinding_stops_no_other_solve(no_stop_left_behind: None) -> None:
    """The operator quit while the preparation is in a step that looks at no stop request
    (it unwinds only when that step ends): a plan made meanwhile on another thread (the
    next preparation, a server's next request) solves to its end, and so does one after
    the stopped preparation has ended."""
    import numpy as np

    from planning.dose.cover_lp import solve_cover_lp

    go = threading.Event()
    in_step = threading.Event()

    def prepare(prep: Preparation) -> MissionController:
        prep.stage("plan")
        in_step.set()
        go.wait(10.0)  # numpy work between two progress reports
        prep.progress("doseable", 0.5)  # sees the stop
        pytest.fail("went on after the stop")

    a = np.eye(30) + np.roll(np.eye(30), 1, axis=1) * 0.5
    prep = Preparation(prepare)
    prep.start()
    assert in_step.wait(5.0)
    prep.stop(signal.SIGTERM)
    assert prep.stopping and not prep.done()
    lp = solve_cover_lp(a)  # this thread: not the preparation's work
    assert lp.objective == pytest.approx(20.0)
    go.set()
    assert prep.wait(5.0)
    assert isinstance(prep.error, interrupt.Interrupted) and prep.error.signum == signal.SIGTERM
    assert solve_cover_lp(a).objective == pytest.approx(20.0)


def test_preparation_view_times_the_steps() -> None:
    clock = ManualClock(10.0)
    seen = []

    def prepare(prep: Preparation) -> MissionController:
        prep.stage("lock")
        clock.t += 0.5
        prep.stage("plan")
        prep.progress("doseable", 0.25)
        clock.t += 2.0
        seen.append(prep.view())
        prep.progress("doseable", float("nan"))
        seen.append(prep.view())
        return ScriptedController()

    prep = Preparation(prepare, clock=clock)
    before = prep.view()
    assert [s.status for s in before.stages] == ["pending"] * 4 and before.current is None
    prep.start()
    assert prep.wait(5.0)
    during = seen[0]
    assert [(s.name, s.status, s.seconds) for s in during.stages] == [
        ("lock", "done", 0.5), ("plan", "active", 2.0), ("previous run", "pending", None), ("drivers", "pending", None)]
    assert (during.current, during.detail, during.fraction, during.elapsed_s) == ("plan", "doseable", 0.25, 2.5)
    assert seen[1].fraction == 0.0
    after = prep.view()
    assert after.finished and after.stages[1].status == "done"
    assert isinstance(prep.take(), ScriptedController)
    assert prep.take() is None  # taken once


def _read_until(fd: int, needle: bytes, timeout_s: float) -> bytes:
    buf = b""
    deadline = time.monotonic() + timeout_s
    while needle not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"{needle!r} not seen; got {buf[-400:]!r}")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            try:
                buf += os.read(fd, 65536)
            except OSError:
                break
    return buf


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM])
def test_closing_the_terminal_switches_the_lamp_off(tmp_path: Path, sig: signal.Signals) -> None:
    """A real console in a pty, lamp on: SIGHUP (terminal closed) or SIGTERM ends it
    through controller.shutdown()."""
    marker = tmp_path / "shutdown.txt"
    argv = [sys.executable, "-m", "tests.console_controller", "--arm-after", str(TO_FIRST_DWELL + 2),
            "--period", "0.5", "--shutdown-file", str(marker)]
    with _in_pty(argv, REPO) as (proc, master):
        _read_until(master, b"commanded on", 20.0)  # the lamp panel's detail line: lamp on
        assert proc.poll() is None
        proc.send_signal(sig)
        _drain_until_exit(proc, master, 10.0)
        assert proc.wait(timeout=5.0) == ExitCode.INTERRUPTED  # the README's 130, whatever the signal
    assert marker.read_text() == "shutdown lamp=off\n"


# ============================================================================ pieces
def test_big_text_is_block_letters_that_fit() -> None:
    lines = big_text("LAMP OFF")
    assert len(lines) == 3 and len({len(line) for line in lines}) == 1
    assert len(lines[0]) == big_text_width("LAMP OFF") == 32
    assert set("".join(lines)) <= set("█▀▄ ")
    assert len(big_text("LAMP ON", 2)) == 5 and len(big_text("LAMP ON", 2)[0]) == big_text_width("LAMP ON", 2)


def test_lamp_look_covers_on_off_unknown_and_a_lamp_that_stays_lit() -> None:
    c = ScriptedController()
    snap = c.latest()
    assert snap is not None
    assert lamp_look(None).word == "LAMP ?"
    assert lamp_look(snap).word == "LAMP OFF"
    from dataclasses import replace
    assert lamp_look(replace(snap, lamp_commanded="on", lamp_state="on")).css_class == "-on"
    stuck = lamp_look(replace(snap, lamp_commanded="off", lamp_state="on"))
    assert stuck.word == "LAMP ON" and "still reads ON" in stuck.detail
    assert lamp_look(replace(snap, lamp_state="unknown")).css_class == "-unknown"


def test_map_draws_room_stops_and_robot_to_the_pane_size() -> None:
    c = ScriptedController()
    c.send("arm")
    snap = c.steps(TO_FIRST_DWELL + 30)
    text = draw_map(c.static, snap, 40, 12)
    lines = text.plain.split("\n")
    assert len(lines) == 12 and all(len(line) == 40 for line in lines)
    assert "↗" in text.plain  # robot at stop 1, heading up-right from the dock
    assert any("\u2800" < ch <= "\u28ff" for ch in text.plain)
    styles = {str(span.style) for span in text.spans}
    assert any("yellow" in s for s in styles)  # the active stop
    big = draw_map(c.static, snap, 120, 40)
    assert len(big.plain.split("\n")) == 40
    # the drawing keeps the room's aspect ratio: 8 m x 6 m in 2 x 4 dots per cell
    used_cols = [i for i, col in enumerate(zip(*big.plain.split("\n"), strict=True)) if any(ch.strip() for ch in col)]
    used_rows = [i for i, row in enumerate(big.plain.split("\n")) if row.strip()]
    width_dots = 2 * (used_cols[-1] - used_cols[0] + 1)
    height_dots = 4 * (used_rows[-1] - used_rows[0] + 1)
    assert width_dots / height_dots == pytest.approx(8 / 6, rel=0.1)


def test_tree_lines_colour_statuses_and_window_keeps_the_running_node() -> None:
    lines = tree_lines(
        "/_/ Root [*]\n    --> Sensors [✓] -- success\n    {-} Mission [*]\n        --> Dwell [*] -- 3/9 s\n"
    )
    assert [line.plain for line in lines] == [
        "/_/ Root [*]", "  --> Sensors [✓] -- success", "  {-} Mission [*]", "    --> Dwell [*] -- 3/9 s"]
    # as py_trees renders it when stdout is a terminal: with colour codes
    coloured = "\x1b[1m-->\x1b[0m \x1b[1mDwell [\x1b[0m\x1b[1m\x1b[34m*\x1b[0m\x1b[0m\x1b[1m] -- running\x1b[0m\n"
    (line,) = tree_lines(coloured)
    assert line.plain == "--> Dwell [*] -- running"
    assert window(30, 5, 20) == (18, 23)
    assert window(30, 5, 29) == (25, 30)
    assert window(3, 5, 1) == (0, 3)
    assert window(30, 5, None) == (0, 5)


def test_fmt_s() -> None:
    assert fmt_s(0) == "0:00"
    assert fmt_s(90.4) == "1:30"
    assert fmt_s(3725) == "1:02:05"
    assert fmt_s(-3) == "0:00"


# ============================================================================ uvc console
def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="uvc")
    cmd_console.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


class _Tty(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_console_command_line() -> None:
    args = _parse(["console", "m.toml", "--dry-run", "--speed", "60"])
    assert (args.mission, args.dry_run, args.speed, args.func) == ("m.toml", True, 60.0, cmd_console.run_console)
    args = _parse(["console", "m.toml"])
    assert (args.dry_run, args.speed) == (False, None)


@pytest.mark.parametrize("speed", ["0", "-2", "fast", "inf", "nan"])
def test_console_rejects_a_bad_speed(speed: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        _parse(["console", "m.toml", "--dry-run", "--speed", speed])
    assert exc.value.code == 2
    assert "--speed" in capsys.readouterr().err


def test_console_speed_needs_dry_run() -> None:
    with pytest.raises(CliError, match="--speed and --scenario need --dry-run") as exc:
        cmd_console.run_console(_parse(["console", "m.toml", "--speed", "10"]))
    assert exc.value.code == ExitCode.USAGE


def test_console_needs_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "stdin", _Tty(True))
    monkeypatch.setattr(sys, "__stderr__", _Tty(False))  # e.g. 2>file: Textual draws on stderr
    with pytest.raises(CliError, match="needs a terminal.*--headless") as exc:
        cmd_console.run_console(_parse(["console", "m.toml", "--dry-run"]))
    assert exc.value.code == ExitCode.USAGE


def test_console_without_the_runner_is_one_clear_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "mission.runner", None)  # as if mission/runner.py were absent
    monkeypatch.setattr(sys, "stdin", _Tty(True))
    monkeypatch.setattr(sys, "__stderr__", _Tty(True))
    with pytest.raises(CliError, match="mission runner .* not available") as exc:
        cmd_console.run_console(_parse(["console", "m.toml", "--dry-run"]))
    assert exc.value.code == ExitCode.INTERNAL


def test_logging_goes_to_the_run_dir_while_the_console_runs(tmp_path: Path) -> None:
    root = logging.getLogger()
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(logging.INFO)
    try:
        with cmd_console.logging_off_the_terminal(str(tmp_path)):
            logging.getLogger("mission.test").warning("during the console")
        logging.getLogger("mission.test").warning("after the console")
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
    assert "during the console" not in stream.getvalue()
    assert "after the console" in stream.getvalue()
    assert "during the console" in (tmp_path / "console.log").read_text()


# ------------------------------------------------------------ uvc console over its preparation
PilotScript = Callable[[Pilot[object]], Coroutine[Any, Any, None]]


@pytest.fixture
def headless_console(monkeypatch: pytest.MonkeyPatch) -> list[PilotScript]:
    """``uvc console`` in this process: the terminal checks pass, and the app runs headless
    (no terminal to draw on), driven by the pilot script appended to the returned list."""
    monkeypatch.setattr(sys, "stdin", _Tty(True))
    monkeypatch.setattr(sys, "__stderr__", _Tty(True))
    scripts: list[PilotScript] = []
    real_run = ConsoleApp.run

    def run(self: ConsoleApp, **_: object) -> None:
        real_run(self, headless=True, size=(100, 30), auto_pilot=scripts[0] if scripts else None)

    monkeypatch.setattr(ConsoleApp, "run", run)
    return scripts


@pytest.mark.parametrize(("error", "code"), [
    (CliError("refused: robot demo is busy: another run holds its lock", ExitCode.BUSY), ExitCode.BUSY),
    (CliError("refused: the previous run ended uncleanly; use --resume", ExitCode.REFUSED), ExitCode.REFUSED),
    (InputError("no such file", file="room.geojson"), ExitCode.INPUT),
    (PlanningError("nothing reachable from the start pose"), ExitCode.PLANNING),
    (DriverError("lamp: /dev/ttyUSB0: cannot open"), ExitCode.DRIVER),
], ids=["busy", "refused", "input", "planning", "driver"])
def test_uvc_console_reports_a_failed_preparation_as_before(
        small_mission: Path, headless_console: list[PilotScript], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], error: Exception, code: ExitCode, no_stop_left_behind: None) -> None:
    """The preparation fails on its thread while the console shows it: the console ends and
    ``uvc console`` gives the one line and the exit code it gave before the console drew."""
    held = HeldPreparation(small_mission.parent / "run", fail=error)
    held.release.set()

    def build_controller(mission: Path, *, on_stage: Callable[[str], None],
                         plan_progress: Callable[[str, float], None], **_: object) -> MissionController:
        return held.run(on_stage, plan_progress)

    monkeypatch.setattr(cmd_console, "build_controller", build_controller)
    got = cli._dispatch(_parse(["console", str(small_mission), "--dry-run"]))
    err = capsys.readouterr().err
    assert got == code
    assert err.strip().splitlines()[-1] == f"uvc: error: {error}"
    assert "Traceback" not in err
    assert lock_is_free(small_mission.parent / "run")


@pytest.mark.parametrize("how", ["quit", "SIGTERM"])
def test_uvc_console_ended_while_preparing_exits_130_with_one_line(
        small_mission: Path, headless_console: list[PilotScript], monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], how: str, no_stop_left_behind: None) -> None:
    run_dir = small_mission.parent / "run"
    held = HeldPreparation(run_dir)

    def build_controller(mission: Path, *, on_stage: Callable[[str], None],
                         plan_progress: Callable[[str, float], None], **_: object) -> MissionController:
        return held.run(on_stage, plan_progress)

    async def end_it(pilot: Pilot[object]) -> None:
        await settle(pilot, until=held.solving.is_set)
        assert not lock_is_free(run_dir)
        if how == "quit":
            await pilot.press("q")
        else:
            app = pilot.app
            assert isinstance(app, ConsoleApp)
            app._on_signal(signal.SIGTERM)

    headless_console.append(end_it)
    monkeypatch.setattr(cmd_console, "build_controller", build_controller)
    got = cli._dispatch(_parse(["console", str(small_mission), "--dry-run"]))
    err = capsys.readouterr().err
    assert got == ExitCode.INTERRUPTED
    last = err.strip().splitlines()[-1]
    assert last == ("uvc console: small-room: quit while preparing; nothing started, lamp off" if how == "quit"
                    else "uvc: interrupted by SIGTERM")
    assert held.cancelled.is_set() and not held.controller.started
    assert lock_is_free(run_dir)  # released before uvc console returned


# ============================================================================ on the real runner
SMALL_ROOM_GEOJSON = """{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
 "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]]]}}]}
"""
SMALL_MISSION_TOML = """
[mission]
name = "small-room"
run_dir = "run"

[room]
polygon = "room.geojson"

[planner]
method = "pessimistic"
eps_m = 0.5
room_eps_m = 0.1
audit_spacing_m = 0.1

[robot]
radius_m = 0.4
max_speed_mps = 0.3

[lamp]
power_w = 55.0
height_m = 1.2192
dose_j_m2 = 1206.0
shadow_radius_m = 0.4
warmup_s = 5.0

[safety]
clear_time_s = 5.0
countdown_s = 5.0
battery_wh = 2000.0
# The journal's fsyncs run in the tick loop and take up to ~0.7 s on this shared test
# machine; the default 3 tick periods (0.15 s) would trip the lamp watchdog mid-test.
watchdog_periods = 60.0

[start]
pose = [0.5, 0.5, 0.0]

[sim]
battery_capacity_wh = 2000.0

[drivers.drive]
kind = "sim"
[drivers.lamp]
kind = "sim"
[drivers.safety]
kind = "sim"
[drivers.battery]
kind = "sim"
[drivers.beacon]
kind = "sim"
"""
DOOR_SCENARIO_TOML = """
name = "door opens at stop 1"
[[event]]
at_stop = 0
after_dwell_s = 1.0
kind = "door_open"
duration_s = 60.0
"""


@pytest.fixture
def small_mission(tmp_path: Path) -> Path:
    (tmp_path / "room.geojson").write_text(SMALL_ROOM_GEOJSON)
    path = tmp_path / "small.toml"
    path.write_text(SMALL_MISSION_TOML)
    return path


def real_controller(mission: Path, *, speed: float, scenario: Path | None = None) -> ThreadedMission:
    controller = cmd_console.build_controller(mission, dry_run=True, speed=speed, scenario=scenario)
    from mission.threaded import ThreadedMission

    assert isinstance(controller, ThreadedMission)
    return controller


@pytest.mark.slow
@pytest.mark.asyncio
async def test_real_runner_arm_pause_abort_and_quit(small_mission: Path) -> None:
    c = real_controller(small_mission, speed=10.0)
    app = ConsoleApp(c)
    async with app.run_test(size=(100, 30)) as pilot:
        await settle(pilot, timeout_s=10.0, until=lambda: app.snap is not None and app.snap.awaiting_confirmation)
        await shows(pilot, "press a to arm")
        await pilot.press("a", "n")  # no: the mission keeps waiting, the lamp stays off
        await pilot.pause(1.0)
        snap = c.latest()
        assert snap is not None and snap.awaiting_confirmation and not snap.lamp_on
        await pilot.press("a")
        await settle(pilot, until=lambda: isinstance(app.screen, ArmConfirmScreen))
        await pilot.press("y")
        await settle(pilot, timeout_s=10.0, until=lambda: lamp_word(app) == "LAMP ON")
        await pilot.press("q")  # refused while the lamp is on
        await pilot.pause(0.3)
        await shows(pilot, "Quit refused")
        assert app.is_running
        await pilot.press("p")
        await settle(pilot, timeout_s=1.0, until=lambda: lamp_word(app) == "LAMP OFF" and "PAUSED" in screen_text(app))
        await pilot.press("x", "y", "q")
        await settle(pilot, timeout_s=10.0, until=lambda: not app.is_running)
    snap = c.latest()
    assert snap is not None and not snap.lamp_on
    assert c.finished()
    # the last snapshot (taken after the drivers closed) reports the last reading, not "unknown"
    assert (snap.lamp_commanded, snap.lamp_state) == ("off", "off")
    assert (small_mission.parent / "run" / "journal.jsonl").exists()


@pytest.mark.slow
@pytest.mark.asyncio
async def test_real_runner_door_opening_shows_within_one_second(small_mission: Path) -> None:
    scenario = small_mission.parent / "door.toml"
    scenario.write_text(DOOR_SCENARIO_TOML)
    c = real_controller(small_mission, speed=5.0, scenario=scenario)
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, timeout_s=10.0, until=lambda: app.snap is not None and app.snap.awaiting_confirmation)
        await pilot.press("a", "y")
        await settle(pilot, timeout_s=20.0, until=lambda: lamp_word(app) == "LAMP ON")
        # the loop publishes the open door; from then on the screen has one second
        await settle(pilot, timeout_s=30.0, until=lambda: snapshot_of(c).door_closed is False)
        t0 = time.monotonic()
        await settle(pilot, timeout_s=1.0,
                     until=lambda: lamp_word(app) == "LAMP OFF" and " OPEN " in screen_text(app))
        assert time.monotonic() - t0 < 1.0
        assert not snapshot_of(c).lamp_on
        await pilot.press("q")  # the lamp is off: quitting is allowed
        await settle(pilot, timeout_s=10.0, until=lambda: not app.is_running)
    assert c.finished()


@pytest.mark.slow
@pytest.mark.asyncio
async def test_real_runner_prepared_under_the_console(small_mission: Path, no_stop_left_behind: None) -> None:
    """The runner's preparation on the console's worker: its steps and the planner's
    stages are shown, then the panes over the real mission; quitting releases the lock."""
    steps: list[str] = []
    stages: list[str] = []

    def prepare(prep: Preparation) -> MissionController:
        def on_stage(name: str) -> None:
            steps.append(name)
            prep.stage(name)

        def plan_progress(stage: str, fraction: float) -> None:
            if not stages or stages[-1] != stage:
                stages.append(stage)
            prep.progress(stage, fraction)

        return cmd_console.build_controller(small_mission, dry_run=True, speed=10.0, on_stage=on_stage,
                                            plan_progress=plan_progress)

    prep = Preparation(prepare, name="small-room", dry_run=True)
    app = ConsoleApp(preparation=prep)
    async with app.run_test(size=(100, 30)) as pilot:
        await shows(pilot, "Preparing the mission")
        await settle(pilot, timeout_s=60.0, until=lambda: not app.preparing or not app.is_running)
        assert app.is_running, f"the preparation failed: {prep.error!r}"
        await settle(pilot, timeout_s=10.0, until=lambda: app.snap is not None and app.snap.awaiting_confirmation)
        await shows(pilot, "press a to arm")
        await shows(pilot, "small-room")
        await pilot.press("q")
        await settle(pilot, timeout_s=10.0, until=lambda: not app.is_running)
    assert steps == ["lock", "plan", "previous run", "drivers"]
    assert stages[0] == "grids" and "audit" in stages, stages  # the planner's, as `uvc plan` prints them
    assert app.controller is not None and app.controller.finished()
    assert lock_is_free(small_mission.parent / "run")


def test_uvc_console_ended_by_sigterm_exits_130_with_one_line(tmp_path: Path) -> None:
    """The real ``uvc console`` dry run in a pty: SIGTERM (or the terminal closing) ends
    it with the README's 130 and the line naming the signal (it exited 143: 128 + 15,
    a code the README does not list), the controller shut down, the lamp never on."""
    from .nights_rig import journal, write_mission

    mission = write_mission(tmp_path / "m.toml")
    run_dir = tmp_path / "run"
    seen = b""
    with _console_in_pty(mission, run_dir, tmp_path) as (proc, master):
        seen = _read_until(master, b"\x1b[?1049h", 120.0)  # Textual took the screen: the app runs
        seen += _read_until(master, b"beacon", 120.0)  # prepared: the safety panel drawn
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        seen += _drain_until_exit(proc, master, 10.0)
        code = proc.wait(timeout=5.0)
    text = seen.decode("utf-8", errors="replace")
    assert code == ExitCode.INTERRUPTED, text[-600:]
    assert "uvc: interrupted by SIGTERM" in text, text[-600:]
    assert "Traceback" not in text
    names = [e["event"] for e in journal(run_dir)] if (run_dir / "journal.jsonl").exists() else []
    assert "lamp_on" not in names, names


@contextlib.contextmanager
def _in_pty(argv: list[str], cwd: Path) -> Iterator[tuple[subprocess.Popen[bytes], int]]:
    """``argv`` on a 100x30 pty in its own session; yields the process and the pty's master
    end (non-blocking). On the way out the process is killed if it still runs and the pty
    is closed."""
    master, slave = pty.openpty()
    os.set_blocking(master, False)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(REPO), "TERM": "xterm-256color"}
    try:
        proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=cwd, env=env,
                                start_new_session=True)
    except BaseException:
        os.close(master)
        raise
    finally:
        os.close(slave)
    try:
        yield proc, master
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)


def _console_in_pty(mission: Path, run_dir: Path, cwd: Path) -> contextlib.AbstractContextManager[
        tuple[subprocess.Popen[bytes], int]]:
    """The real ``uvc console MISSION --dry-run`` in :func:`_in_pty`."""
    return _in_pty([sys.executable, "-m", "mission", "console", str(mission), "--dry-run", "-o", str(run_dir)], cwd)


def _drain_until_exit(proc: subprocess.Popen[bytes], master: int, timeout_s: float) -> bytes:
    """Read the pty until the process ends (a full pty would block its last writes)."""
    seen = b""
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        if select.select([master], [], [], 0.05)[0]:
            try:
                seen += os.read(master, 65536)
            except OSError:
                break
    try:
        while select.select([master], [], [], 0.2)[0]:
            seen += os.read(master, 65536)
    except OSError:
        pass
    return seen


#: The console's first screen, from the start of the process (issue 14: within 2 s).
FIRST_SCREEN_WITHIN_S = 2.0


def test_uvc_console_draws_at_once_while_it_plans_and_sigterm_then_exits_130(tmp_path: Path) -> None:
    """The real ``uvc console`` dry run of a mission that must plan (the test room at the
    default grids: tens of seconds) is on the screen within 2 s of its start, showing the
    preparation while the plan is made (it used to print a line and draw nothing until
    the plan was done). SIGTERM meanwhile: 130 within 2 s with the one line, the planning
    stopped, the lock released, nothing started."""
    from .nights_rig import write_mission

    mission = write_mission(tmp_path / "m.toml", {"planner": {"eps_m": None, "room_eps_m": None}})
    run_dir = tmp_path / "run"
    t0 = time.monotonic()
    seen = b""
    with _console_in_pty(mission, run_dir, tmp_path) as (proc, master):
        seen = _read_until(master, b"Preparing the mission", 30.0)  # the preparation pane's title
        first_screen_s = time.monotonic() - t0
        print(f"uvc console: first screen {first_screen_s:.2f} s after the start")
        seen += _read_until(master, b"planner:", 60.0)  # the planner's stage: it is planning
        assert proc.poll() is None
        assert not (run_dir / "plan" / "plan.json").exists(), "planned too fast for this test"
        t1 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        seen += _drain_until_exit(proc, master, 10.0)
        code = proc.wait(timeout=5.0)
        stop_s = time.monotonic() - t1
    text = seen.decode("utf-8", errors="replace")
    assert code == ExitCode.INTERRUPTED, text[-600:]
    assert first_screen_s < FIRST_SCREEN_WITHIN_S, f"the first screen came {first_screen_s:.2f} s after the start"
    assert stop_s < 2.0, f"stopped {stop_s:.2f} s after SIGTERM"
    assert text.rstrip().endswith("uvc: interrupted by SIGTERM"), text[-600:]  # after the screen is restored
    assert text.rindex("uvc: interrupted by SIGTERM") > text.rindex("\x1b[?1049l")
    assert "Traceback" not in text
    assert not (run_dir / "plan" / "plan.json").exists()
    assert not (run_dir / "journal.jsonl").exists()  # nothing started: the next run is not refused
    assert (run_dir / ".lock").read_text() == ""  # released


def test_uvc_console_busy_exits_75_with_one_line_after_the_screen(tmp_path: Path) -> None:
    """Another run holds the run directory: the console (already on the screen) ends, and
    ``uvc console`` exits 75 with the line it gave before it drew anything."""
    from .nights_rig import write_mission

    mission = write_mission(tmp_path / "m.toml")
    run_dir = tmp_path / "run"
    with RunLock(run_dir, command=["uvc", "run", "other"]):
        with _console_in_pty(mission, run_dir, tmp_path) as (proc, master):
            seen = _drain_until_exit(proc, master, 60.0)
            code = proc.wait(timeout=5.0)
    text = seen.decode("utf-8", errors="replace")
    assert code == ExitCode.BUSY, text[-600:]
    assert "\x1b[?1049h" in text  # the console was on the screen
    tail = text[text.rindex("\x1b[?1049l"):]  # what follows the screen's restoration
    lines = [line for line in re.sub(r"\x1b\[[0-9;?<>]*[a-zA-Z]", "", tail).splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("uvc: error: refused: ") and "uvc run other" in lines[0], lines
    assert "Traceback" not in text
