"""The soak benchmark (``benchmarks/bench_soak.py``, issue 13's acceptance), small: six
nights of the test room through the cron line with a fixed seed, one of each main
fault kind, and the checks it makes caught on journals that break them.

The unplugged device here is the safety inputs: an unplugged lamp, drive or beacon still
logs every tick on this branch (issue 13 item 4, the log flood, is fixed on another
branch); the 200-night run reports those nights.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from benchmarks.bench_soak import (
    check_dose,
    check_lamp,
    check_remedy,
    documented_codes,
    soak,
    table,
    worst,
)
from mission.exitcodes import ExitCode

NIGHTS = ["sigkill:dwell", "corrupt_state", "unplug:safety", "sigterm:dwell", "corrupt_journal", "startup_fail"]


def test_six_nights_one_of_each_fault_end_cleanly_and_the_schedule_goes_on(tmp_path: Path) -> None:
    result = soak(tmp_path, len(NIGHTS), seed=5, faults=NIGHTS)
    text = table(result) + "\n" + worst(result)
    assert not result.failures, text + "\n" + "\n".join(f"{n.n} {c}: {t}" for n, c, t in result.failures)
    killed, damaged_state, unplugged, termed, damaged_line, failed_start = result.nights
    assert killed.code == 128 + 9 and killed.signal_at_s is not None
    # the cron line after the kill: the state file damaged too, rebuilt, and the dose owed resumed
    assert damaged_state.repaired and damaged_state.resumed and damaged_state.code == ExitCode.OK
    assert unplugged.kind == "unplug" and unplugged.code in (ExitCode.OK, ExitCode.PARTIAL, ExitCode.ABORTED)
    assert termed.code == ExitCode.INTERRUPTED and termed.signal_at_s is not None
    assert damaged_line.repaired and damaged_line.resumed and damaged_line.code == ExitCode.OK
    assert failed_start.code in (ExitCode.INPUT, ExitCode.DRIVER) and not failed_start.resumed
    assert result.probe is not None and result.probe.code == ExitCode.OK and not result.probe.resumed
    reports = json.loads((tmp_path / "runs" / "test_room" / "report.json").read_text())
    assert reports["outcome"] == "complete"
    assert all(n.log_bytes > 0 for n in result.nights)
    assert "all" in table(result) and "failed checks: 0" in worst(result)


def test_the_exit_code_table_is_read_from_the_readme() -> None:
    assert documented_codes() == {int(c) for c in ExitCode}


# ------------------------------------------------------------- the checks catch what they check
def _opened(*delivered: float, planned: float = 10.0) -> dict[str, Any]:
    return {"event": "journal_opened", "seq": 1, "wall": 0.0,
            "state": {"run_id": "r", "stops": [{"planned_s": planned, "delivered_s": d} for d in delivered]}}


ARMING = [{"event": "confirmed", "t_s": 5.0}, {"event": "armed", "t_s": 8.0}]


def test_check_lamp_catches_a_lamp_on_during_a_hazard() -> None:
    ok = [_opened(0.0), *ARMING, {"event": "lamp_on", "t_s": 8.0},
          {"event": "interrupted", "t_s": 20.0}, {"event": "lamp_off", "t_s": 20.0},
          {"event": "interruption_cleared", "t_s": 50.0}, *ARMING, {"event": "lamp_on", "t_s": 58.0},
          {"event": "lamp_off", "t_s": 90.0}]
    assert check_lamp(ok, killed=False, hazard_s=0.5) is None
    late = [*ok[:5], {"event": "lamp_off", "t_s": 21.0}, *ok[6:]]
    assert "still on" in (check_lamp(late, killed=False, hazard_s=0.5) or "")
    on_in_hold = [*ok[:6], *ARMING, {"event": "lamp_on", "t_s": 30.0}]
    assert "during an interruption" in (check_lamp(on_in_hold, killed=False, hazard_s=0.5) or "")
    unarmed = [_opened(0.0), {"event": "lamp_on", "t_s": 1.0}]
    assert "arming" in (check_lamp(unarmed, killed=False, hazard_s=0.5) or "")
    gone = [_opened(0.0), *ARMING, {"event": "lamp_on", "t_s": 8.0},
            {"event": "sim_event", "t_s": 30.0, "kind": "driver_unplug", "detail": "device unplugged"},
            {"event": "credit", "t_s": 40.0, "stop": 0, "delivered_s": 5.0}]
    assert "still on" in (check_lamp(gone, killed=False, hazard_s=0.5) or "")
    assert "ends with the lamp on" in (check_lamp(ok[:-1], killed=False, hazard_s=0.5) or "")
    assert check_lamp(ok[:-1], killed=True, hazard_s=0.5) is None


def _journal(tmp_path: Path, lines: list[dict[str, Any]]) -> Path:
    run = tmp_path / "run"
    run.mkdir(exist_ok=True)
    (run / "journal.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    return run


def test_check_dose_catches_a_second_credited_twice(tmp_path: Path) -> None:
    once = [_opened(0.0), {"event": "credit", "stop": 0, "delivered_s": 4.0},
            _opened(4.0), {"event": "credit", "stop": 0, "delivered_s": 10.0}]
    assert check_dose(_journal(tmp_path, once)) == (None, 0.0)
    # a resume that starts from more than was credited
    twice = [_opened(0.0), {"event": "credit", "stop": 0, "delivered_s": 4.0},
             _opened(8.0), {"event": "credit", "stop": 0, "delivered_s": 10.0}]
    assert "resumed from 8.000 s" in (check_dose(_journal(tmp_path, twice))[0] or "")
    # ... unless the damaged copy it set aside had credited it
    (tmp_path / "run" / "journal.jsonl.damaged-1").write_text(
        json.dumps(_opened(0.0)) + "\n" + json.dumps({"event": "credit", "stop": 0, "delivered_s": 8.0}) + "\n")
    assert check_dose(tmp_path / "run")[0] is None
    # ... or the state file the night found (its credit line then cut short) held it
    cut = [_opened(0.0), {"event": "credit", "stop": 0, "delivered_s": 4.0},
           {"event": "journal_repaired", "file": "journal.jsonl"}, _opened(9.0)]
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "journal.jsonl").write_text("".join(json.dumps(line) + "\n" for line in cut))
    assert "resumed from 9.000 s" in (check_dose(fresh)[0] or "")
    assert check_dose(fresh, [{"run_id": "r", "stops": [{"delivered_s": 9.0}]}])[0] is None
    assert "resumed from 9.000 s" in (check_dose(fresh, [{"run_id": "other", "stops": [{"delivered_s": 9.0}]}])[0]
                                      or "")
    over = [_opened(0.0), {"event": "credit", "stop": 0, "delivered_s": 12.0}]
    why, above = check_dose(_journal(tmp_path, over))
    assert "credited 12.000 s of 10.000 s" in (why or "") and above == pytest.approx(2.0)
    down = [_opened(0.0), {"event": "credit", "stop": 0, "delivered_s": 5.0},
            {"event": "credit", "stop": 0, "delivered_s": 3.0}]
    assert "went down" in (check_dose(_journal(tmp_path, down))[0] or "")


def test_check_remedy_wants_a_way_forward() -> None:
    assert check_remedy(12, "uvc: refused: busy elsewhere\n", signalled=None) is not None
    assert check_remedy(12, "uvc: refused: x; continue with `uvc run m.toml --resume`\n", signalled=None) is None
    assert check_remedy(3, "uvc: error: /r/lamp_hours.sim.json: lamp_hours: unreadable\n", signalled=None) is None
    assert check_remedy(3, "uvc: error: something\n", signalled=None) is not None
    assert check_remedy(11, "outcome: aborted: hazard held 120 s\n", signalled=None) is None
    assert check_remedy(11, "outcome: aborted for safety: hazard did not clear within 120 s: door open\n",
                        signalled=None) is None
    assert check_remedy(10, "outcome: partial: battery low\n", signalled=None) is None
    assert check_remedy(11, "outcome: aborted\n", signalled=None) is not None
    assert check_remedy(0, "Traceback (most recent call last):\n", signalled=None) is not None
    assert check_remedy(130, "outcome: interrupted (no report; resume with `uvc run m --resume`)\n",
                        signalled="SIGTERM") is None
    assert check_remedy(137, "", signalled="SIGKILL") is None
    # an interrupt before the run started (loading, planning) owes nothing: one line says it
    assert check_remedy(130, "uvc: interrupted by SIGTERM\n", signalled="SIGTERM", started=False) is None
    assert check_remedy(130, "uvc: interrupted by SIGTERM\n", signalled="SIGTERM") is not None
    assert check_remedy(130, "", signalled="SIGTERM", started=False) is not None
