"""Unattended nights, the journal (issue 13, item 3 and one of 11): a damaged journal
line or state file never stops a run directory for good. What precedes the damage is
recovered, the damaged file is kept aside (renamed, never deleted), the damage is logged
and reported (``report.json``'s ``journal_recovery``), and the run resumes from what is
known; ``--ack-unclean`` always gives a way forward. After a resume the journal's
``seq`` continues.

The interrupted run is real: a dry run of a 3 x 2 m room SIGKILLed mid-mission (once per
module, copied per test).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from mission.cli import main
from mission.exitcodes import ExitCode
from mission.journal import recover

from .conftest import REPO
from .test_nights_startup import commands_in, tiny_mission


def lines_of(run: Path) -> list[str]:
    return [t for t in (run / "journal.jsonl").read_text().splitlines() if t.strip()]


def events(run: Path) -> list[dict[str, Any]]:
    return [json.loads(t) for t in lines_of(run)]


def report(run: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads((run / "report.json").read_text())
    return doc


def run(mission: Path, run_dir: Path, *extra: str) -> int:
    return main(["run", str(mission), "--dry-run", "--headless", "-o", str(run_dir), *extra])


@pytest.fixture(scope="module")
def killed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The tiny mission and a run directory whose run was SIGKILLed in its third dwell."""
    folder = tmp_path_factory.mktemp("killed")
    mission = tiny_mission(folder)
    out = folder / "run"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", "run", str(mission), "--dry-run", "--headless", "--speed", "100",
         "-o", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=REPO,
    )
    try:
        end = time.monotonic() + 180.0
        while time.monotonic() < end and proc.poll() is None:
            path = out / "journal.jsonl"
            if path.exists() and sum('"event":"stop_done"' in t for t in path.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        time.sleep(0.3)  # into the next dwell
        assert proc.poll() is None, "the run ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    path = out / "journal.jsonl"
    text = path.read_text()
    if not text.endswith("\n"):  # the kill cut the last write: keep the journal whole (a torn line has its own test)
        path.write_text(text[: text.rfind("\n") + 1])
    state = json.loads((out / "state.json").read_text())
    assert state["clean"] is False and sum(s["delivered_s"] for s in state["stops"]) > 0
    return mission, out


@pytest.fixture
def run_dir(tmp_path: Path, killed: tuple[Path, Path]) -> Path:
    out = tmp_path / "run"
    shutil.copytree(killed[1], out)
    return out


def expected_delivered(state: dict[str, Any] | None, lines: list[str]) -> list[float]:
    """Per stop, the dwell a recovery must credit: the state file's, then the running
    totals of the journal lines after its seq (independent of mission.journal)."""
    if state is None:  # rebuild from the journal: its first line holds the whole progress
        first = json.loads(lines[0])
        assert first["event"] == "journal_opened"
        state, lines = {**first["state"], "seq": first["seq"]}, lines[1:]
    out = [float(s["delivered_s"]) for s in state["stops"]]
    for text in lines:
        e = json.loads(text)
        if e["seq"] > state["seq"] and e["event"] in ("credit", "stop_done"):
            out[e["stop"]] = max(out[e["stop"]], float(e["delivered_s"]))
    return out


def opened_states(run: Path) -> list[dict[str, Any]]:
    return [e["state"] for e in events(run) if e["event"] == "journal_opened"]


def assert_dose_once(rep: dict[str, Any]) -> None:
    for stop in rep["stops"]:
        assert stop["delivered_s"] <= stop["planned_s"] + 1e-9
        if stop["status"] == "done":
            assert stop["delivered_s"] == pytest.approx(stop["planned_s"], abs=1e-9)
    assert rep["delivered_dwell_s"] == pytest.approx(rep["planned_dwell_s"], abs=1e-6)


def _damage_line(run: Path, k: int) -> tuple[str, list[str]]:
    """Replace journal line ``k`` (0-based) with bytes no JSON reader takes; returns the
    damaged file's text and the good lines before it."""
    lines = lines_of(run)
    lines[k] = '{"seq": 4\x00\x17 garbled by a bad sector'
    text = "\n".join(lines) + "\n"
    (run / "journal.jsonl").write_text(text)
    return text, lines[:k]


# ---------------------------------------------------------------- a damaged journal line
def test_damaged_line_plain_run_refuses_naming_the_damage_and_the_commands(
    tmp_path: Path, killed: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # without the unattended resume policy (under it the plain run resumes: bench_soak's corrupt nights)
    refuse = tiny_mission(tmp_path / "refuse", replace={'unattended_resume = "resume"': 'unattended_resume = "refuse"'})
    n = len(lines_of(run_dir))
    damaged, before = _damage_line(run_dir, n // 2)
    assert run(refuse, run_dir) == ExitCode.REFUSED
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"journal.jsonl line {n // 2 + 1}: is not JSON" in err and "internal error" not in err
    assert [c[-1] for c in commands_in(err)] == ["--resume", "--ack-unclean"]
    # the damaged file kept, byte for byte; the journal is what preceded it plus the repair
    (kept,) = run_dir.glob("journal.jsonl.damaged-*")
    assert kept.read_text() == damaged
    now = lines_of(run_dir)
    assert now[:-1] == before
    repair = json.loads(now[-1])
    assert repair["event"] == "journal_repaired" and repair["line"] == n // 2 + 1
    assert repair["kept_as"] == str(kept) and repair["dropped_lines"] >= 1
    assert "journal.jsonl line" in (run_dir / "run.log").read_text()


def test_damaged_line_resume_continues_from_what_precedes_it(
    killed: tuple[Path, Path], run_dir: Path
) -> None:
    state = json.loads((run_dir / "state.json").read_text())
    k = len(lines_of(run_dir)) - 3
    _, before = _damage_line(run_dir, k)
    # the state file may already hold what the lost lines said; never more than is known
    want = expected_delivered(state, before)
    assert run(killed[0], run_dir, "--resume") == ExitCode.OK
    resumed_from = opened_states(run_dir)[-1]
    assert [s["delivered_s"] for s in resumed_from["stops"]] == pytest.approx(want)
    rep = report(run_dir)
    assert rep["resumed"] == 1 and rep["outcome"] == "complete"
    assert_dose_once(rep)
    (entry,) = rep["journal_recovery"]
    assert entry["file"] == "journal.jsonl" and entry["line"] == k + 1 and entry["reason"] == "is not JSON"
    assert Path(entry["kept_as"]).exists()


# ------------------------------------------------------------------ a damaged state file
def test_damaged_state_file_resume_rebuilds_it_from_the_journal(
    killed: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = lines_of(run_dir)
    (run_dir / "state.json").write_bytes(b'{"run_id": "x", "stops": [\x00\x00')
    assert run(killed[0], run_dir, "--resume") == ExitCode.OK
    want = expected_delivered(None, lines)
    assert sum(want) > 0
    (kept,) = run_dir.glob("state.json.damaged-*")
    assert kept.read_bytes() == b'{"run_id": "x", "stops": [\x00\x00'
    resumed_from = opened_states(run_dir)[-1]
    assert [s["delivered_s"] for s in resumed_from["stops"]] == pytest.approx(want)
    rep = report(run_dir)
    assert rep["resumed"] == 1
    assert_dose_once(rep)
    assert [e["file"] for e in rep["journal_recovery"]] == ["state.json"]
    assert "internal error" not in capsys.readouterr().err


def test_nothing_recoverable_refuses_with_ack_unclean_which_always_works(
    killed: tuple[Path, Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (run_dir / "state.json").write_text("not json at all")
    _damage_line(run_dir, 0)  # the journal's base line too: nothing to rebuild from
    for extra in ((), ("--resume",)):
        assert run(killed[0], run_dir, *extra) == ExitCode.REFUSED
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "internal error" not in err
        (cmd,) = commands_in(err)
        assert cmd[-1] == "--ack-unclean"
    assert main(cmd[1:]) == ExitCode.OK
    rep = report(run_dir)
    assert rep["resumed"] == 0 and rep["outcome"] == "complete"
    # nothing deleted: both damaged files kept, the old journal archived
    assert len(list(run_dir.glob("state.json.damaged-*"))) == 1
    assert len(list(run_dir.glob("journal.jsonl.damaged-*"))) == 1
    assert list((run_dir / "history").glob("*/journal.jsonl"))


def test_ack_unclean_after_a_damaged_line_starts_afresh(killed: tuple[Path, Path], run_dir: Path) -> None:
    _damage_line(run_dir, 5)
    assert run(killed[0], run_dir, "--ack-unclean") == ExitCode.OK
    rep = report(run_dir)
    assert rep["resumed"] == 0 and rep["outcome"] == "complete"
    assert rep["journal_recovery"] and rep["journal_recovery"][0]["line"] == 6
    assert len(list(run_dir.glob("journal.jsonl.damaged-*"))) == 1


# ------------------------------------------------------- torn line, seq across a resume
def test_torn_last_line_is_set_aside_before_the_resume_appends(killed: tuple[Path, Path], run_dir: Path) -> None:
    with (run_dir / "journal.jsonl").open("a") as fh:
        fh.write('{"seq": 999, "event": "cre')  # the kill hit mid-write
    assert run(killed[0], run_dir, "--resume") == ExitCode.OK
    for text in lines_of(run_dir):  # no torn line left in the middle of the journal
        json.loads(text)
    (kept,) = run_dir.glob("journal.jsonl.damaged-*")
    assert kept.read_text().endswith('"event": "cre')
    rec = recover(run_dir)
    assert rec is not None and rec.damage == () and rec.clean


def test_seq_continues_after_a_resume(killed: tuple[Path, Path], run_dir: Path) -> None:
    before = events(run_dir)[-1]["seq"]
    assert run(killed[0], run_dir, "--resume") == ExitCode.OK
    seqs = [e["seq"] for e in events(run_dir)]
    assert seqs == list(range(1, len(seqs) + 1))
    assert seqs[-1] > before
    # a second recovery of the finished journal replays nothing twice
    rec = recover(run_dir)
    assert rec is not None and rec.progress is not None and rec.clean and rec.damage == ()
    rep = report(run_dir)
    for mine, stop in zip(rec.progress.stops, rep["stops"], strict=True):
        assert mine.delivered_s == pytest.approx(stop["delivered_s"])
        assert len({(p.t_s, p.why, p.x_m, p.y_m, p.delivered_s) for p in mine.poses}) == len(mine.poses)


def test_set_aside_renames_and_never_deletes(run_dir: Path) -> None:
    from mission.journal import set_aside

    original = lines_of(run_dir)
    _damage_line(run_dir, 3)
    damaged = (run_dir / "journal.jsonl").read_bytes()
    rec = recover(run_dir)
    assert rec is not None and rec.damage and rec.damage[0].line == 4
    assert (run_dir / "journal.jsonl").read_bytes() == damaged  # recover changes nothing
    fixed = set_aside(run_dir, rec)
    assert fixed.damage == () and fixed.progress is not None
    (kept,) = run_dir.glob("journal.jsonl.damaged-*")
    assert kept.read_bytes() == damaged
    now = lines_of(run_dir)
    assert now[:3] == original[:3] and len(now) == 4
    assert json.loads(now[3])["event"] == "journal_repaired"
    assert json.loads((run_dir / "state.json").read_text())["seq"] == json.loads(now[3])["seq"]
