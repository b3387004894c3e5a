"""Run journal and state file: durable, atomic, replayable without double counting."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from itertools import pairwise
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.journal import Journal, recover
from trees.progress import MissionProgress, StopProgress, StopStatus


def make_progress(n: int = 3, planned_s: float = 100.0) -> MissionProgress:
    stops = [StopProgress(index=i, x_m=float(i), y_m=0.0, planned_s=planned_s) for i in range(n)]
    return MissionProgress(run_id="run-1", plan_hash="abc", stops=stops)


def test_state_file_written_atomically_and_complete(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    progress.credit(0, 40.0, 1.0, durable=True)
    journal.sync(wait=True)  # durable events are fsync'd by the writer thread
    state = json.loads((tmp_path / "state.json").read_text())
    assert state["stops"][0]["delivered_s"] == 40.0
    assert state["clean"] is False
    assert not list(tmp_path.glob(".*.tmp"))
    journal.close(clean=True)
    assert json.loads((tmp_path / "state.json").read_text())["clean"] is True


def test_recover_replays_credits_after_the_state_file(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    progress.credit(0, 30.0, 1.0, durable=True)
    journal.sync(wait=True)  # state.json now has 30
    progress.credit(0, 20.0, 2.0, durable=False)  # journal only
    progress.credit(0, 10.0, 3.0, durable=False)
    # every line is flushed to the OS as it is recorded: a crash now loses none of it
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None
    assert rec.progress.stops[0].delivered_s == pytest.approx(60.0)
    assert rec.clean is False
    assert rec.replayed == 2


def test_replaying_twice_never_counts_twice(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    for t in range(5):
        progress.credit(1, 10.0, float(t), durable=(t % 2 == 0))
    journal.sync()
    first = recover(tmp_path)
    second = recover(tmp_path)
    assert first is not None and second is not None and first.progress is not None and second.progress is not None
    assert first.progress.stops[1].delivered_s == second.progress.stops[1].delivered_s == pytest.approx(50.0)


def test_torn_last_line_is_dropped(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    progress.credit(2, 25.0, 1.0, durable=True)
    journal.close(clean=False)
    with (tmp_path / "journal.jsonl").open("a") as fh:
        fh.write('{"seq": 99, "event": "cre')
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None and rec.torn_line
    assert rec.progress.stops[2].delivered_s == 25.0


def test_corrupt_middle_line_is_reported_not_fatal(tmp_path: Path) -> None:
    # a damaged line is reported (file, line) and what precedes it is kept; recover
    # itself changes nothing on disk (mission.journal.set_aside does the repair)
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    progress.credit(0, 1.0, 1.0, durable=True)
    journal.close(clean=False)
    lines = (tmp_path / "journal.jsonl").read_text().splitlines()
    lines.insert(0, "garbage")
    (tmp_path / "journal.jsonl").write_text("\n".join(lines) + "\n")
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None
    assert [(d.file, d.line, d.torn) for d in rec.damage] == [("journal.jsonl", 1, False)]
    assert rec.progress.stops[0].delivered_s == 1.0  # the state file holds it
    assert (tmp_path / "journal.jsonl").read_text().splitlines()[0] == "garbage"


def test_no_previous_run(tmp_path: Path) -> None:
    assert recover(tmp_path) is None


def test_skips_done_and_compensation_replay(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    progress = make_progress(2)
    journal.attach(progress)
    progress.credit(0, 100.0, 1.0)
    progress.finish_stop(0, 1.0)
    progress.skip_stop(1, 2.0, "blocked")
    progress.add_compensation_stops([StopProgress(index=2, x_m=5.0, y_m=5.0, planned_s=42.0, compensation=True)], 3.0)
    # simulate a crash before any later state write: drop state.json back to the first write
    journal.sync(wait=True)
    state = json.loads((tmp_path / "state.json").read_text())
    state["stops"] = [s for s in state["stops"] if not s["compensation"]]
    state["compensation_done"] = False
    state["seq"] = 1
    for s in state["stops"]:
        s["status"], s["delivered_s"] = "pending", 0.0
    (tmp_path / "state.json").write_text(json.dumps(state))
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None
    stops = rec.progress.stops
    assert [s.status for s in stops] == [StopStatus.DONE, StopStatus.SKIPPED, StopStatus.PENDING]
    assert stops[2].planned_s == 42.0 and stops[2].compensation


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2), st.floats(0.0, 50.0), st.booleans()), min_size=1, max_size=40))
def test_recovered_dose_equals_recorded_dose(
    tmp_path_factory: pytest.TempPathFactory, credits: list[tuple[int, float, bool]]
) -> None:
    folder = tmp_path_factory.mktemp("run")
    journal = Journal(folder)
    progress = make_progress(3, planned_s=200.0)
    journal.attach(progress)
    for pos, dt, durable in credits:
        progress.credit(pos, dt, 0.0, durable=durable)
    rec = recover(folder)
    assert rec is not None and rec.progress is not None
    for mine, theirs in zip(progress.stops, rec.progress.stops, strict=True):
        assert theirs.delivered_s == pytest.approx(mine.delivered_s)
        assert theirs.delivered_s <= 200.0


def test_sigkill_mid_run_loses_nothing_that_was_made_durable(tmp_path: Path) -> None:
    """A child process credits dose and is SIGKILLed; recovery sees every durable credit."""
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
        from mission.journal import Journal
        from trees.progress import MissionProgress, StopProgress
        p = MissionProgress(run_id="r", plan_hash="h",
                            stops=[StopProgress(index=0, x_m=0, y_m=0, planned_s=1000.0)])
        j = Journal({str(tmp_path)!r}); j.attach(p)
        for i in range(50):
            p.credit(0, 2.0, float(i), durable=True)
        os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=60)
    assert proc.returncode == -9
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None and rec.clean is False
    assert rec.progress.stops[0].delivered_s == pytest.approx(100.0)
    assert os.path.exists(tmp_path / "state.json")


def test_damaged_pose_line_and_state_are_reported(tmp_path: Path) -> None:
    # A pose line missing its fields (or a state.json whose stops are damaged) is damage
    # naming the file and line, not a KeyError out of the replay.
    journal = Journal(tmp_path)
    progress = make_progress()
    journal.attach(progress)
    progress.credit(0, 1.0, 1.0, durable=True)
    journal.close(clean=False)
    with (tmp_path / "journal.jsonl").open("a") as fh:
        fh.write(json.dumps({"seq": 999, "event": "pose", "stop": 0}) + "\n")
        fh.write(json.dumps({"seq": 1000, "event": "note"}) + "\n")
    n_lines = len((tmp_path / "journal.jsonl").read_text().splitlines())
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None
    assert [(d.file, d.line) for d in rec.damage] == [("journal.jsonl", n_lines - 1)]
    assert "damaged (KeyError" in rec.damage[0].reason and rec.damage[0].dropped_lines == 2
    state = json.loads((tmp_path / "state.json").read_text())
    state["stops"][0] = {"index": 0}
    (tmp_path / "state.json").write_text(json.dumps(state))
    (tmp_path / "journal.jsonl").unlink()
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is None  # nothing left to rebuild from
    assert rec.damage[0].file == "state.json" and "damaged state" in rec.damage[0].reason


#: What importing the journal must not load: the LP solver, OpenCV and the dose planner
#: (2.2 s when ``write_json_atomic`` came from ``planning.planfile``).
HEAVY_MODULES = ("highspy", "cv2", "planning.dose.planner")


@pytest.mark.parametrize("module", ["mission.journal", "mission.errors", "planning.atomicfile"])
def test_importing_the_journal_loads_nothing_of_the_planner(module: str) -> None:
    script = f"import {module}, sys; print(sorted(m for m in {HEAVY_MODULES!r} if m in sys.modules))"
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, cwd=repo,
                          env={**os.environ, "PYTHONPATH": str(repo)}, check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]", f"import {module} loaded {proc.stdout.strip()}"


def test_a_stops_document_follows_every_change_of_the_stop() -> None:
    """StopProgress.to_json keeps its document while the stop is unchanged (the state file
    is rewritten at every durable event); every kind of change must still show."""
    from trees.progress import PoseRecord

    stop = StopProgress(index=3, x_m=1.0, y_m=2.0, planned_s=60.0)

    def fresh() -> dict[str, object]:  # what the document must say, made anew
        return StopProgress._document(stop, stop.poses)

    seen = [stop.to_json()]
    assert seen[-1] == fresh()
    rec = PoseRecord(t_s=1.0, x_m=1.01, y_m=2.0, yaw_rad=0.0, delivered_s=0.0, why="lamp_on")
    stop.poses.append(rec)  # poses are appended in place
    seen.append(stop.to_json())
    stop.delivered_s = 12.5
    seen.append(stop.to_json())
    stop.status = StopStatus.DONE
    seen.append(stop.to_json())
    stop.attempts, stop.reason = 2, "blocked"
    seen.append(stop.to_json())
    # a new list of the same length (a recovery adopts another progress's poses)
    stop.poses = [PoseRecord(t_s=2.0, x_m=1.2, y_m=2.1, yaw_rad=0.5, delivered_s=3.0, why="moved")]
    seen.append(stop.to_json())
    stop.compensation, stop.planned_s = True, 90.0
    seen.append(stop.to_json())
    # the last record replaced in place (nothing does this today; the document still follows)
    stop.poses.pop()
    stop.poses.append(PoseRecord(t_s=3.0, x_m=1.3, y_m=2.2, yaw_rad=0.5, delivered_s=4.0, why="end"))
    seen.append(stop.to_json())
    assert seen[-1] == fresh()
    assert all(a != b for a, b in pairwise(seen)), "a change of the stop did not reach its document"
    # what a caller does with the document does not change the next one
    doc = stop.to_json()
    doc["delivered_s"] = -1.0
    doc["poses"].append({"bogus": True})
    doc["poses"][0]["x"] = 99.0
    assert stop.to_json() == fresh()
