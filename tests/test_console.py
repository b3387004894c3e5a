"""Pilot tests of the operator console (mission/console.py) on the scripted controller.

What an operator relies on: arming only after a "yes" to the room-clear question,
pause / resume / skip / abort reaching the loop, a door opening shown within a second
with the lamp indicator going off, quit refused while the lamp is on (and allowed after
an abort once the lamp reads off), and the lamp never left on when the UI goes away:
quit, an exception in the UI, or the terminal closing (SIGHUP, in a real pty).
"""

from __future__ import annotations

import argparse
import fcntl
import io
import logging
import os
import pty
import select
import signal
import subprocess
import struct
import sys
import termios
import time
from pathlib import Path

import pytest
from rich.console import Console
from textual.pilot import Pilot
from textual.widgets import Button, Static

from mission import cmd_console
from mission.errors import CliError
from mission.console import (
    ArmConfirmScreen,
    ConfirmScreen,
    ConsoleApp,
    LampIndicator,
    StopTable,
    big_text,
    big_text_width,
    draw_map,
    fmt_s,
    lamp_look,
    tree_lines,
    window,
)
from mission.exitcodes import ExitCode
from mission.snapshot import MissionSnapshot
from tests.conftest import REPO
from tests.console_controller import COUNTDOWN_S, WARMUP_S, ScriptedController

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


async def settle(pilot: Pilot[None], timeout_s: float = 10.0, until: object = None) -> None:
    """Let the 10 Hz refresh pick up the latest snapshot (or wait for ``until()``)."""
    if until is None:
        await pilot.pause(0.25)
        return
    deadline = time.monotonic() + timeout_s
    while not until():  # type: ignore[operator]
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


async def arm_and_light(pilot: Pilot[None], c: ScriptedController) -> None:
    """Arm through the modal and step the scripted loop into the first dwell."""
    await pilot.press("a")
    assert isinstance(pilot.app.screen, ArmConfirmScreen)
    await pilot.press("y")
    assert c.commands == ["arm"]
    c.steps(TO_FIRST_DWELL)
    await settle(pilot)
    assert c.latest().lamp_on  # type: ignore[union-attr]
    assert lamp_word(pilot.app) == "LAMP ON"  # type: ignore[arg-type]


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
        assert c.latest().phase == "Confirm"  # type: ignore[union-attr]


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
        assert c.latest().stops[0].delivered_s == delivered_s  # type: ignore[union-attr]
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
        assert fmt_s(120 - c.latest().stops[0].delivered_s) == first[3]  # type: ignore[union-attr]
        assert rows[2].split()[0] == "1"
        await shows(pilot, "skipped")


# ============================================================================ live updates
@pytest.mark.asyncio
async def test_door_opening_shows_within_one_second_and_the_lamp_goes_off() -> None:
    c = ScriptedController(autorun=True, dt_s=1.0, period_s=0.02)
    app = ConsoleApp(c)
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, until=lambda: c.latest() is not None and c.latest().awaiting_confirmation)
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
async def test_redraws_only_when_seq_changes() -> None:
    c = ScriptedController()
    app = ConsoleApp(c)
    shown: list[int] = []
    async with app.run_test(size=(80, 24)) as pilot:
        real_show = app.show

        def counting_show(snap: MissionSnapshot) -> None:
            shown.append(snap.seq)
            real_show(snap)

        app.show = counting_show  # type: ignore[method-assign]
        c.step()
        await pilot.pause(0.6)  # about six refresh ticks, one new snapshot
        assert shown == [c.latest().seq]  # type: ignore[union-attr]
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
        assert c.latest().lamp_on  # type: ignore[union-attr]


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
        assert c.latest().lamp_state == "off"  # type: ignore[union-attr]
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
    assert c.latest().outcome == "interrupted"  # type: ignore[union-attr]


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
    master, slave = pty.openpty()
    os.set_blocking(master, False)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(REPO), "TERM": "xterm-256color"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.console_controller", "--arm-after", str(TO_FIRST_DWELL + 2),
         "--period", "0.5", "--shutdown-file", str(marker)],
        stdin=slave, stdout=slave, stderr=slave, cwd=REPO, env=env, start_new_session=True,
    )
    os.close(slave)
    try:
        _read_until(master, b"commanded on", 20.0)  # the lamp panel's detail line: lamp on
        assert proc.poll() is None
        proc.send_signal(sig)
        deadline = time.monotonic() + 10.0
        while proc.poll() is None and time.monotonic() < deadline:  # keep the pty drained
            if select.select([master], [], [], 0.05)[0]:
                try:
                    os.read(master, 65536)
                except OSError:
                    break
        assert proc.wait(timeout=5.0) == ExitCode.INTERRUPTED  # the README's 130, whatever the signal
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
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
    used_cols = [i for i, col in enumerate(zip(*big.plain.split("\n"))) if any(ch.strip() for ch in col)]
    used_rows = [i for i, row in enumerate(big.plain.split("\n")) if row.strip()]
    width_dots = 2 * (used_cols[-1] - used_cols[0] + 1)
    height_dots = 4 * (used_rows[-1] - used_rows[0] + 1)
    assert width_dots / height_dots == pytest.approx(8 / 6, rel=0.1)


def test_tree_lines_colour_statuses_and_window_keeps_the_running_node() -> None:
    lines = tree_lines("/_/ Root [*]\n    --> Sensors [✓] -- success\n    {-} Mission [*]\n        --> Dwell [*] -- 3/9 s\n")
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


def real_controller(mission: Path, *, speed: float, scenario: Path | None = None) -> object:
    controller = cmd_console.build_controller(mission, dry_run=True, speed=speed, scenario=scenario)
    from mission.runner import ThreadedMission

    assert isinstance(controller, ThreadedMission)
    return controller


@pytest.mark.slow
@pytest.mark.asyncio
async def test_real_runner_arm_pause_abort_and_quit(small_mission: Path) -> None:
    c = real_controller(small_mission, speed=10.0)
    app = ConsoleApp(c)  # type: ignore[arg-type]
    async with app.run_test(size=(100, 30)) as pilot:
        await settle(pilot, timeout_s=10.0, until=lambda: app.snap is not None and app.snap.awaiting_confirmation)
        await shows(pilot, "press a to arm")
        await pilot.press("a", "n")  # no: the mission keeps waiting, the lamp stays off
        await pilot.pause(1.0)
        snap = c.latest()  # type: ignore[attr-defined]
        assert snap.awaiting_confirmation and not snap.lamp_on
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
    snap = c.latest()  # type: ignore[attr-defined]
    assert snap is not None and not snap.lamp_on
    assert c.finished()  # type: ignore[attr-defined]
    # the last snapshot (taken after the drivers closed) reports the last reading, not "unknown"
    assert (snap.lamp_commanded, snap.lamp_state) == ("off", "off")
    assert (small_mission.parent / "run" / "journal.jsonl").exists()


@pytest.mark.slow
@pytest.mark.asyncio
async def test_real_runner_door_opening_shows_within_one_second(small_mission: Path) -> None:
    scenario = small_mission.parent / "door.toml"
    scenario.write_text(DOOR_SCENARIO_TOML)
    c = real_controller(small_mission, speed=5.0, scenario=scenario)
    app = ConsoleApp(c)  # type: ignore[arg-type]
    async with app.run_test(size=(80, 24)) as pilot:
        await settle(pilot, timeout_s=10.0, until=lambda: app.snap is not None and app.snap.awaiting_confirmation)
        await pilot.press("a", "y")
        await settle(pilot, timeout_s=20.0, until=lambda: lamp_word(app) == "LAMP ON")
        # the loop publishes the open door; from then on the screen has one second
        await settle(pilot, timeout_s=30.0, until=lambda: c.latest().door_closed is False)  # type: ignore[attr-defined]
        t0 = time.monotonic()
        await settle(pilot, timeout_s=1.0,
                     until=lambda: lamp_word(app) == "LAMP OFF" and " OPEN " in screen_text(app))
        assert time.monotonic() - t0 < 1.0
        assert not c.latest().lamp_on  # type: ignore[attr-defined]
        await pilot.press("q")  # the lamp is off: quitting is allowed
        await settle(pilot, timeout_s=10.0, until=lambda: not app.is_running)
    assert c.finished()  # type: ignore[attr-defined]


def test_uvc_console_ended_by_sigterm_exits_130_with_one_line(tmp_path: Path) -> None:
    """The real ``uvc console`` dry run in a pty: SIGTERM (or the terminal closing) ends
    it with the README's 130 and the line naming the signal (it exited 143: 128 + 15,
    a code the README does not list), the controller shut down, the lamp never on."""
    from .nights_rig import journal, write_mission

    mission = write_mission(tmp_path / "m.toml")
    run_dir = tmp_path / "run"
    master, slave = pty.openpty()
    os.set_blocking(master, False)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 100, 0, 0))
    env = {**os.environ, "PYTHONPATH": str(REPO), "TERM": "xterm-256color"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", "console", str(mission), "--dry-run", "-o", str(run_dir)],
        stdin=slave, stdout=slave, stderr=slave, cwd=tmp_path, env=env, start_new_session=True,
    )
    os.close(slave)
    seen = b""
    try:
        seen = _read_until(master, b"\x1b[?1049h", 120.0)  # Textual took the screen: the app runs
        seen += _read_until(master, b"beacon", 20.0)  # the safety panel drawn
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10.0
        while proc.poll() is None and time.monotonic() < deadline:  # keep the pty drained
            if select.select([master], [], [], 0.05)[0]:
                try:
                    seen += os.read(master, 65536)
                except OSError:
                    break
        code = proc.wait(timeout=5.0)
        try:
            while select.select([master], [], [], 0.2)[0]:
                seen += os.read(master, 65536)
        except OSError:
            pass
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    text = seen.decode("utf-8", errors="replace")
    assert code == ExitCode.INTERRUPTED, text[-600:]
    assert "uvc: interrupted by SIGTERM" in text, text[-600:]
    assert "Traceback" not in text
    names = [e["event"] for e in journal(run_dir)] if (run_dir / "journal.jsonl").exists() else []
    assert "lamp_on" not in names, names
