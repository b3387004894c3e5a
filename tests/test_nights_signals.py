"""Issue 13, item 8: signals.

SIGTERM or SIGINT at any stage (planning included) ends a real ``uvc`` process within
2 s of wall time, with a one-line message and exit 130, the lamp off; a signal in the
mission loop is journalled with its real cause (it was taken for a watchdog trip or a
device reset), and the run resumes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mission.exitcodes import ExitCode

from .conftest import MAPS
from .nights_rig import (
    copy_plan,
    credited,
    env,
    journal,
    spawn,
    stop,
    uvc,
    wait_for,
    write_mission,
)

#: The bound on how long a stop may take after the signal (wall seconds).
STOP_WITHIN_S = 2.0


@pytest.fixture(scope="module")
def planned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("signals_plan")
    mission = write_mission(folder / "m.toml")
    done = uvc("run", str(mission), "--dry-run", "--headless", "-o", str(folder / "run"))
    assert done.returncode == 0, done.stderr
    return folder / "run" / "plan"


def _stopped_within(proc: subprocess.Popen[str], sig: signal.Signals) -> tuple[float, str, str]:
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    return time.monotonic() - t0, out, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_mid_dwell_is_journalled_as_itself_and_the_run_resumes(tmp_path: Path, planned: Path,
                                                                         sig: signal.Signals) -> None:
    mission = write_mission(tmp_path / "m.toml")
    run_dir = copy_plan(planned, tmp_path / "run")
    proc = spawn("run", str(mission), "--dry-run", "--headless", "--speed", "40", "-o", str(run_dir))
    try:
        wait_for(lambda: credited(run_dir, 8.0), what="a dwell under way")
        took, out, err = _stopped_within(proc, sig)
    finally:
        stop(proc)
    assert proc.returncode == ExitCode.INTERRUPTED, err
    assert took < STOP_WITHIN_S, f"{took:.2f} s"
    assert f"outcome: interrupted by {sig.name} (no report; resume with `uvc run " in out, out
    assert "--resume`)" in out, out
    ev = journal(run_dir)
    names = [e["event"] for e in ev]
    # the signal with its own cause, and nothing blamed on the watchdog or a device
    assert [e["signal"] for e in ev if e["event"] == "signal"] == [sig.name]
    watchdog = [e for e in ev if "watchdog" in str(e)]
    assert not any("watchdog" in str(e) or "device reset" in str(e) for e in ev), watchdog
    causes = [e["cause"] for e in ev if e["event"] == "interrupted"]
    assert causes and all(sig.name in c for c in causes), causes
    stop_at = next(e["stop"] for e in ev if e["event"] == "signal")
    assert stop_at is not None and any(e["event"] == "interrupted" and e["stop"] == stop_at for e in ev)
    # the lamp off (the handler switched it off; a tick that ran after it journals the
    # lamp-off before the loop journals the signal), never on again; the journal unclean
    lamp = [n for n in names if n in ("lamp_on", "lamp_off")]
    assert lamp[-1] == "lamp_off" and "lamp_on" not in names[names.index("signal"):]
    assert names[-1] == "journal_closed" and ev[-1]["clean"] is False
    # the interruption ends with the run: the resumed run is not left with it open
    assert names.index("interruption_cleared") > names.index("signal")
    done = uvc("run", str(mission), "--dry-run", "--headless", "--resume", "-o", str(run_dir))
    assert done.returncode == ExitCode.OK, done.stderr
    assert "outcome: complete" in done.stdout


def test_sigterm_while_the_run_plans_exits_130_within_2_s(tmp_path: Path) -> None:
    """A run that must plan first (the HRI Lab mission at the default grids: about a
    minute, most of it in HiGHS; the test room is an open room and plans in seconds);
    SIGTERM after its planning started."""
    mission = write_mission(tmp_path / "m.toml", source=MAPS.parent / "missions" / "hri_lab.toml")
    run_dir = tmp_path / "run"
    proc = spawn("run", str(mission), "--dry-run", "--headless", "-o", str(run_dir))
    try:
        wait_for(lambda: (run_dir / "run.log").exists() and "planning" in (run_dir / "run.log").read_text(),
                 what="the planning to start")
        time.sleep(3.0)
        assert proc.poll() is None, "planned too fast for this test"
        took, _out, err = _stopped_within(proc, signal.SIGTERM)
    finally:
        stop(proc)
    assert proc.returncode == ExitCode.INTERRUPTED, err
    assert took < STOP_WITHIN_S, f"{took:.2f} s"
    assert err.strip().splitlines() == ["uvc: interrupted by SIGTERM"], err
    # nothing started (no journal): the next run is not refused as unclean
    assert not (run_dir / "journal.jsonl").exists()
    assert (run_dir / ".lock").read_text() == ""  # released


def test_sigterm_while_uvc_plan_solves_exits_130_within_2_s(tmp_path: Path) -> None:
    """``uvc plan`` of the test room at the default grids: SIGTERM once the dose LP stage
    started (it exited 143 without a word)."""
    proc = spawn("plan", str(MAPS / "test_room.geojson"), "-o", str(tmp_path / "p"))
    lines: list[str] = []
    in_lp = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line.rstrip("\n"))
            if line.startswith("doseable:"):  # the stage before the LP ended
                in_lp.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert in_lp.wait(600), lines
        time.sleep(1.0)
        assert proc.poll() is None, "planned too fast for this test"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=600)
        took = time.monotonic() - t0
    finally:
        stop(proc)
    reader.join(timeout=10)
    assert proc.returncode == ExitCode.INTERRUPTED, lines
    assert took < STOP_WITHIN_S, f"{took:.2f} s"
    assert lines[-1] == "uvc: interrupted by SIGTERM", lines
    assert not (tmp_path / "p" / "plan.json").exists()


#: uvc's main() with a SIGTERM arriving while the subcommand's modules load.
SIGTERM_WHILE_LOADING = """
import importlib, os, signal, sys
import mission.cli
real = importlib.import_module
def slow_import(name):
    os.kill(os.getpid(), signal.SIGTERM)  # delivered at once: the next bytecode runs the handler
    return real(name)
mission.cli.importlib.import_module = slow_import
sys.exit(mission.cli.main(["plan", "--help"]))
"""


def test_sigterm_while_the_command_loads_exits_130_with_its_line() -> None:
    """The handlers come before the subcommand's imports (a second or two under load): a
    SIGTERM then ends with 130 and one line, not the shell's 143 (seen in the soak)."""
    done = subprocess.run([sys.executable, "-c", SIGTERM_WHILE_LOADING], capture_output=True, text=True,
                          env=env(), timeout=60)
    assert done.returncode == ExitCode.INTERRUPTED, (done.returncode, done.stderr)
    assert done.stderr.strip().splitlines() == ["uvc: interrupted by SIGTERM"], done.stderr
    assert done.stdout == ""


#: A cover LP HiGHS needs tens of seconds for (49 s here), solved through CoverLP.
LONG_LP = """
import signal, sys, threading, time
# Ctrl-C raises KeyboardInterrupt, as under uvc's own handlers: a shell starts a background
# job (a CI run started with &) with SIGINT ignored, and Python then leaves it ignored
signal.signal(signal.SIGINT, signal.default_int_handler)
import numpy as np, scipy.sparse as sp
from planning.dose.cover_lp import CoverLP
rng = np.random.default_rng(0)
a = sp.random(3000, 1500, density=0.02, random_state=1, format="csr")
a.data = rng.random(a.nnz)
lp = CoverLP()
lp.add_cols(sp.csc_matrix((0, 1500)))
lp.add_rows(a)
mode = sys.argv[1]
if mode == "main":
    print("solving", flush=True)
    lp.solve()
    print("solved", flush=True)
else:  # a worker thread solves (the mission's compensation); the main thread asks it to stop
    from planning import interrupt
    out = []
    def work():
        try:
            lp.solve()
            out.append("solved")
        except BaseException as err:
            out.append(type(err).__name__)
    t = threading.Thread(target=work)
    t.start()
    print("solving", flush=True)
    time.sleep(1.0)
    t0 = time.monotonic()
    interrupt.request_stop()
    t.join()
    print(out[0], "%.2f" % (time.monotonic() - t0), flush=True)
"""


def test_ctrl_c_during_a_long_highs_solve_acts_at_once(tmp_path: Path) -> None:
    """A real process in a long HiGHS solve gets SIGINT: it stops within 2 s (it used to
    finish the solve first: 49 s for this LP, 95-165 s seen on a mission)."""
    proc = subprocess.Popen([sys.executable, "-c", LONG_LP, "main"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env())
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "solving"
        time.sleep(1.0)
        took, out, err = _stopped_within(proc, signal.SIGINT)
    finally:
        stop(proc)
    assert took < STOP_WITHIN_S, f"{took:.2f} s, exit {proc.returncode}: {out!r} {err[-1500:]!r}"
    assert "solved" not in out and "KeyboardInterrupt" in err, (out, err)


def test_a_stop_request_ends_a_solve_on_a_worker_thread() -> None:
    done = subprocess.run([sys.executable, "-c", LONG_LP, "worker"], capture_output=True, text=True, env=env(),
                          timeout=120)
    lines = done.stdout.split()
    assert done.returncode == 0 and lines[:2] == ["solving", "Interrupted"], done.stdout + done.stderr
    assert float(lines[2]) < STOP_WITHIN_S, lines
