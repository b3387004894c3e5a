"""Unattended nights under cron (issue 13): the schedule never stops for good.

The cron line (what ``uvc schedule`` installs; ``--dry-run`` for a rehearsal on the
simulated robot) has no ``--resume``. After an unclean end with dose delivered, under the
explicit unattended policy (``safety.unattended = true``, ``safety.unattended_resume =
"resume"``) the next night's plain headless run resumes the dose still owed, journalled
as an automatic resume, the lamp armed again as for any resume; without the policy it is
refused (exit 12) with remedies that work. A run that finished but was stopped before its
journal was closed owes nothing: the next night starts afresh and rebuilds its report.

Every night here is the cron line itself, run through ``/bin/sh`` in cron's environment
(``benchmarks/bench_soak.py``'s helpers), on a 3 x 2 m room.
"""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from benchmarks.bench_soak import (
    cron_environment,
    cron_schedule,
    plan_once,
    run_night,
    uvc_process,
)
from mission.cli import main
from mission.cmd_schedule import CRON_LOG, Schedule
from mission.exitcodes import ExitCode

from .conftest import REPO
from .test_nights_startup import _unclean_run_with_dose, commands_in, tiny_mission

HOLD = """
[[event]]
at_phase = "dwell"
after_s = 3.0
kind = "door_open"
duration_s = 400.0
"""


def events(run_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(t) for t in (run_dir / "journal.jsonl").read_text().splitlines() if t.strip()]


def report(run_dir: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((run_dir / "report.json").read_text())
    return doc


def night_mission(folder: Path, *, policy: str = "resume") -> Path:
    """The tiny mission with a scenario file (``tonight.toml``, empty: nothing happens)
    and the given ``safety.unattended_resume``."""
    mission = tiny_mission(folder, replace={'unattended_resume = "resume"': f'unattended_resume = "{policy}"'})
    # the robot's lock beside the mission: cron's environment has no UVC_LOCK_DIR, and a
    # night of another test (another worker) or a real run of this machine must not make it busy
    mission.write_text(mission.read_text() + '\n[sim]\nscenario = "tonight.toml"\n\n[robot]\nlock_dir = "locks"\n')
    (folder / "tonight.toml").write_text("")
    return mission


def tonight(mission: Path, text: str) -> None:
    (mission.parent / "tonight.toml").write_text(text)


def cron_log(schedule: Schedule) -> str:
    return (schedule.run_dir / CRON_LOG).read_text()


def stopped_in_a_hold(schedule: Schedule, home: Path, signum: signal.Signals) -> int:
    """A night whose door opens 3 s into the first dwell that lasts that long (a long
    hold): ``signum`` goes to the uvc process during the hold, that dwell partly credited."""
    tonight(schedule.mission_file, HOLD)
    proc = subprocess.Popen(["/bin/sh", "-c", schedule.shell_command()], cwd=home, env=cron_environment(home),
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 180.0
        journal = schedule.run_dir / "journal.jsonl"
        while not (journal.exists() and '"kind":"door_open"' in journal.read_text()):
            assert proc.poll() is None and time.monotonic() < end, "the night ended before its hold"
            time.sleep(0.05)
        pid = uvc_process(proc.pid, schedule)
        assert pid is not None
        os.kill(pid, signum)
        return proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        tonight(schedule.mission_file, "")


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill", "sigterm"])
def test_the_next_cron_night_resumes_the_dose_owed_under_the_unattended_policy(
    tmp_path: Path, signum: signal.Signals
) -> None:
    schedule = cron_schedule(night_mission(tmp_path / "m"))
    home = tmp_path / "home"
    home.mkdir()
    code = stopped_in_a_hold(schedule, home, signum)
    assert code == (128 + signal.SIGKILL if signum is signal.SIGKILL else ExitCode.INTERRUPTED)
    run_dir = schedule.run_dir
    state = json.loads((run_dir / "state.json").read_text())
    assert state["clean"] is False
    credited: dict[int, float] = {}  # the journal's running totals (the state file may lag them)
    for e in events(run_dir):
        if e["event"] in ("credit", "stop_done"):
            credited[e["stop"]] = max(credited.get(e["stop"], 0.0), e["delivered_s"])
    delivered = sum(credited.values())
    planned = sum(s["planned_s"] for s in state["stops"])
    assert 0 < delivered < planned
    before = len(events(run_dir))

    # the next night: the same cron line, nothing else
    night = run_night(schedule, home)
    log = cron_log(schedule)
    assert night.code == ExitCode.OK, log
    rep = report(run_dir)
    assert rep["run_id"] == state["run_id"] and rep["resumed"] == 1 and rep["outcome"] == "complete"
    assert rep["resume"]["by"] == "unattended policy"
    assert rep["delivered_dwell_s"] == pytest.approx(planned, abs=1e-6)
    for stop in rep["stops"]:  # each second once
        assert stop["delivered_s"] == pytest.approx(stop["planned_s"], abs=1e-9)
    # journalled as an automatic resume under the policy, with what was owed
    tail = events(run_dir)[before:]
    (started,) = [e for e in tail if e["event"] == "run_started"]
    assert started["resumed"] == 1 and started["resume"]["by"] == "unattended policy"
    assert started["resume"]["owed_s"] == pytest.approx(planned - delivered, abs=1e-6)
    assert started["resume"]["delivered_s"] == pytest.approx(delivered, abs=1e-6)
    # the lamp stays off until armed again: preflight, clear time, the policy's confirmation, countdown
    names = [e["event"] for e in tail]
    first_on = names.index("lamp_on")
    assert "confirmed" in names[:first_on] and "armed" in names[:first_on]
    assert not any(e["event"] == "credit" for e in tail[:first_on])
    (confirmed,) = [e for e in tail[:first_on] if e["event"] == "confirmed"]
    assert confirmed["by"] == "unattended policy"
    assert "resuming it automatically" in log and 'safety.unattended_resume = "resume"' in log
    # and the night after starts afresh
    assert run_night(schedule, home).code == ExitCode.OK
    assert report(run_dir)["resumed"] == 0


def test_without_the_policy_the_cron_night_refuses_naming_remedies_that_work(tmp_path: Path) -> None:
    mission = night_mission(tmp_path / "m", policy="refuse")
    schedule = cron_schedule(mission)
    home = tmp_path / "home"
    run_dir = schedule.run_dir
    plan_once(mission)
    planned = _unclean_run_with_dose(run_dir, delivered_s=12.0)
    state = (run_dir / "state.json").read_text()
    for _ in range(2):  # night after night, the same refusal; nothing changed
        night = run_night(schedule, home)
        assert night.code == ExitCode.REFUSED
        assert (run_dir / "state.json").read_text() == state
    refusals = [t for t in cron_log(schedule).splitlines() if t.startswith("uvc: refused: ")]
    assert len(refusals) == 2 and refusals[0] == refusals[1]
    line = refusals[-1]
    assert "12 s of" in line and "Traceback" not in cron_log(schedule)
    assert f'safety.unattended_resume = "resume" in {mission}' in line
    resume, ack = commands_in(line)
    # the resume it names is attended (a headless --resume would be refused without the policy)
    assert resume[-1] == "--resume" and "--headless" not in resume
    assert ack[-1] == "--ack-unclean" and "--headless" in ack
    # the key it names: set it, and the cron line itself resumes the run
    mission.write_text(mission.read_text().replace('unattended_resume = "refuse"', 'unattended_resume = "resume"'))
    assert run_night(schedule, home).code == ExitCode.OK
    rep = report(run_dir)
    assert rep["run_id"] == "killed-1" and rep["resumed"] == 1
    assert rep["delivered_dwell_s"] == pytest.approx(planned, abs=1e-6)


def test_the_attended_resume_a_headless_refusal_names_works_from_a_terminal(tmp_path: Path) -> None:
    mission = night_mission(tmp_path / "m", policy="refuse")
    schedule = cron_schedule(mission)
    run_dir = schedule.run_dir
    plan_once(mission)
    planned = _unclean_run_with_dose(run_dir, delivered_s=7.0)
    assert run_night(schedule, tmp_path / "home").code == ExitCode.REFUSED
    (line,) = [t for t in cron_log(schedule).splitlines() if t.startswith("uvc: refused: ")]
    resume = commands_in(line)[0]
    # typed at a terminal (a pty), answering the confirmation it asks for
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "mission", *resume[1:]], stdin=slave, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONPATH=str(REPO)), cwd=REPO)
    os.close(slave)
    seen = b""
    try:
        assert proc.stdout is not None
        end = time.monotonic() + 180.0
        while proc.poll() is None:
            assert time.monotonic() < end, seen[-2000:]
            ready, _, _ = select.select([proc.stdout], [], [], 0.5)
            if ready:
                chunk = os.read(proc.stdout.fileno(), 4096)
                seen += chunk
                if b"Type 'yes'" in chunk:
                    os.write(master, b"yes\n")
        seen += proc.stdout.read()
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == ExitCode.OK, seen.decode(errors="replace")[-2000:]
    rep = report(run_dir)
    assert rep["run_id"] == "killed-1" and rep["resumed"] == 1 and rep["resume"]["by"] == "--resume"
    assert rep["delivered_dwell_s"] == pytest.approx(planned, abs=1e-6)


def test_a_run_stopped_after_it_finished_does_not_block_the_next_night(tmp_path: Path) -> None:
    """Killed after its outcome was journalled, before its report and the journal's
    close: nothing is owed. On main this refused every night (its ``--resume`` remedy
    answered "nothing to resume", the plain run refused again)."""
    schedule = cron_schedule(night_mission(tmp_path / "m"))
    home = tmp_path / "home"
    run_dir = schedule.run_dir
    assert run_night(schedule, home).code == ExitCode.OK
    finished = report(run_dir)
    # what a kill right after run_ended leaves: no journal_closed, state not clean, no report
    lines = [t for t in (run_dir / "journal.jsonl").read_text().splitlines() if t.strip()]
    ended = max(k for k, t in enumerate(lines) if json.loads(t)["event"] == "run_ended")
    (run_dir / "journal.jsonl").write_text("\n".join(lines[: ended + 1]) + "\n")
    state = json.loads((run_dir / "state.json").read_text())
    state.update(clean=False, seq=json.loads(lines[ended])["seq"])
    (run_dir / "state.json").write_text(json.dumps(state))
    (run_dir / "report.json").unlink()
    (run_dir / "dose.png").unlink()

    night = run_night(schedule, home)
    assert night.code == ExitCode.OK, cron_log(schedule)
    rep = report(run_dir)
    assert rep["run_id"] != finished["run_id"] and rep["resumed"] == 0 and rep["outcome"] == "complete"
    # the finished run archived with its report rebuilt from its journal
    kept = run_dir / "history" / finished["run_id"]
    rebuilt = json.loads((kept / "report.json").read_text())
    assert rebuilt["run_id"] == finished["run_id"] and rebuilt["outcome"] == finished["outcome"]
    assert rebuilt["delivered_dwell_s"] == pytest.approx(finished["delivered_dwell_s"])
    assert [s["delivered_s"] for s in rebuilt["stops"]] == pytest.approx([s["delivered_s"] for s in finished["stops"]])
    assert "rebuilt from its journal" in rebuilt["rebuilt"] and (kept / "journal.jsonl").exists()
    assert "finished (complete) but was stopped before its journal was closed" in cron_log(schedule)


def test_schedule_dry_run_puts_the_rehearsal_in_the_cron_line_and_the_service(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = night_mission(tmp_path / "m")
    assert main(["schedule", str(mission), "--cron", "0 2 * * *", "--dry-run"]) == ExitCode.OK
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("0 2 * * * ") and f"run {mission} --headless --dry-run >> " in line
    assert main(["schedule", str(mission), "--cron", "0 2 * * *"]) == ExitCode.OK
    assert "--dry-run" not in capsys.readouterr().out
    assert main(["schedule", str(mission), "--cron", "0 2 * * *", "--dry-run", "--systemd", str(tmp_path / "u")]) == 0
    (service,) = (tmp_path / "u").glob("*.service")
    exec_start = next(t for t in service.read_text().splitlines() if t.startswith("ExecStart="))
    assert exec_start.endswith(f"run {mission} --headless --dry-run")
