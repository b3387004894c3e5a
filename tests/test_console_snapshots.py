"""Snapshot tests of the operator console's layout (pytest-textual-snapshot).

The scripted controller is stepped by hand (no thread, no wall clock in what is shown),
so each screen is byte-stable. After an intended layout change, look at the report, then
regenerate with ``pytest tests/test_console_snapshots.py --snapshot-update`` and commit
``tests/__snapshots__/``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from textual.pilot import Pilot

from mission.console import ConsoleApp
from tests.console_controller import ManualClock, ScriptedController
from tests.test_console import TO_FIRST_DWELL, held_console, settle, shows

SnapCompare = Callable[..., bool]


async def _settle(pilot: Pilot[None]) -> None:
    await pilot.pause(0.3)


def mid_mission() -> ScriptedController:
    """Stop 1 done, dwelling at stop 2 with the lamp on."""
    c = ScriptedController()
    c.send("arm")
    c.steps(TO_FIRST_DWELL + 120 + 14 + 40)
    snap = c.latest()
    assert snap is not None and snap.lamp_on and snap.phase == "Dwell" and snap.current_stop == 1
    return c


def door_open_with_skip_and_fault() -> ScriptedController:
    """Stop 2 skipped, the door opened at stop 3 (lamp off, holding), the drive faulted."""
    c = mid_mission()
    c.send("skip")
    c.steps(25)
    c.open_door()
    c.set_driver("drive", "fault", "overcurrent on axis 1")
    c.steps(2)
    snap = c.latest()
    assert snap is not None and not snap.lamp_on and snap.phase == "SafetyHold"
    return c


def test_main_screen_80x24_lamp_on(snap_compare: SnapCompare) -> None:
    assert snap_compare(ConsoleApp(mid_mission()), terminal_size=(80, 24), run_before=_settle)


def test_main_screen_100x30_lamp_on(snap_compare: SnapCompare) -> None:
    assert snap_compare(ConsoleApp(mid_mission()), terminal_size=(100, 30), run_before=_settle)


def test_main_screen_100x30_door_open(snap_compare: SnapCompare) -> None:
    assert snap_compare(ConsoleApp(door_open_with_skip_and_fault()), terminal_size=(100, 30),
                        run_before=_settle)


def test_main_screen_80x24_door_open(snap_compare: SnapCompare) -> None:
    assert snap_compare(ConsoleApp(door_open_with_skip_and_fault()), terminal_size=(80, 24),
                        run_before=_settle)


@pytest.mark.parametrize("size", [(80, 24), (100, 30)], ids=["80x24", "100x30"])
def test_arm_confirmation_modal(snap_compare: SnapCompare, size: tuple[int, int]) -> None:
    assert snap_compare(ConsoleApp(ScriptedController()), terminal_size=size, press=["a"],
                        run_before=_settle)


@pytest.mark.parametrize("size", [(80, 24), (100, 30)], ids=["80x24", "100x30"])
def test_preparation_while_planning(snap_compare: SnapCompare, size: tuple[int, int], tmp_path: Path) -> None:
    """The console's first screen: lock taken, the plan being made (the planner in its
    "doseable" stage, 45 % done), previous run and drivers to come; times on a fixed clock."""
    app, _prep, held = held_console(tmp_path / "run", clock=ManualClock())

    async def planning(pilot: Pilot[None]) -> None:
        await settle(pilot, until=held.solving.is_set)
        await shows(pilot, "45%")
        await _settle(pilot)

    assert snap_compare(app, terminal_size=size, run_before=planning)
