"""Issue 13, item 4: no log flood.

With a device gone during a safe-state hold (battery at 0 %, lamp unplugged) every tick's
safe state fails the same way. Each failure is logged once per change of state, with a
count when it clears or at shutdown, never with a traceback per tick: a 600 s hold wrote
39 MB of stderr and 40 MB of ``run.log`` before.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from drivers.clock import SimClock
from drivers.sim.devices import sim_drivers
from drivers.sim.world import SimWorld
from mission.exitcodes import ExitCode
from trees.context import Drivers

from .nights_rig import journal, uvc, write_mission

#: A hold of this long: 2400 ticks at 20 Hz, each failing lamp off and beacon off.
HOLD_S = 120.0

FLOOD = """\
name = "power gone mid-dwell"
[[event]]
at_phase = "dwell"
after_s = 1.0
kind = "battery_set"
fraction = 0.0
[[event]]
at_phase = "dwell"
after_s = 1.0
kind = "driver_unplug"
role = "lamp"
"""


def test_a_device_gone_in_a_hold_logs_each_fault_once_with_its_count(tmp_path: Path) -> None:
    mission = write_mission(tmp_path / "m.toml", {"safety": {"max_hold_s": HOLD_S}})
    scenario = tmp_path / "flood.toml"
    scenario.write_text(FLOOD)
    run_dir = tmp_path / "run"
    done = uvc("run", str(mission), "--dry-run", "--headless", "--scenario", str(scenario), "-o", str(run_dir))
    assert done.returncode == ExitCode.ABORTED, done.stderr[-2000:]
    assert "aborted for safety" in done.stdout
    run_log = (run_dir / "run.log").read_text()
    for name, text in (("stderr", done.stderr), ("run.log", run_log)):
        assert "Traceback" not in text, f"{name}: a traceback"
        assert len(text.encode()) < 16_000, f"{name}: {len(text.encode())} bytes"
    # each failing command: one line when it starts failing, one count at shutdown
    failed = [ln for ln in done.stderr.splitlines() if "safe state: lamp off failed" in ln]
    summary = [ln for ln in done.stderr.splitlines() if "safe state: lamp off still failing at shutdown" in ln]
    assert len(failed) == 1 and len(summary) == 1, done.stderr
    repeats = int(summary[0].split("repeated ")[1].split(" times")[0])
    assert repeats >= HOLD_S * 20 * 0.9  # one per tick of the hold (the control period is 0.05 s)
    assert f"over {HOLD_S:.0f} s" in summary[0] or f"over {HOLD_S + 1:.0f} s" in summary[0], summary[0]
    # and the lamp went off the moment power went (the sim lamp lost its power)
    events = [e["event"] for e in journal(run_dir)]
    assert "lamp_on" in events and "lamp_off" in events[events.index("lamp_on"):]


def test_safe_state_failures_are_counted_not_logged_per_call(caplog: pytest.LogCaptureFixture) -> None:
    """The bundle's safe state, called as the hold calls it: the lamp's port gone for
    60 s of 0.05 s ticks, then back."""
    world = SimWorld(SimClock())
    d = sim_drivers(world)
    drivers = Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"], battery=d["battery"], beacon=d["beacon"])
    drivers.faults.now = world.clock.now
    for driver in drivers.all():
        driver.open()
    world.unplug("lamp", 60.0)
    caplog.set_level(logging.DEBUG, logger="trees.context")
    calls = 0
    while world.clock.now() < 80.0:
        world.step(0.05)
        drivers.safe_state()
        calls += 1
    records = [r for r in caplog.records if r.name == "trees.context" and r.levelno >= logging.INFO]
    assert [r.levelname for r in records] == ["ERROR", "WARNING"], [r.getMessage() for r in records]
    assert all(r.exc_info is None for r in records)
    assert "lamp off failed" in records[0].getMessage()
    cleared = records[1].getMessage()
    assert "lamp off cleared" in cleared
    count = int(cleared.split("repeated ")[1].split(" times")[0])
    assert 1100 <= count <= 1210 and "over 60 s" in cleared, cleared
    assert drivers.faults.open_actions() == []
    for driver in drivers.all():
        driver.close()
