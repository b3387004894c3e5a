"""The mission's plan (mission/plan.py): a plan made for a run is taken as it is written,
without reading it back from the disk, and is the same plan, float for float, as the one
the next run reads from the run directory's cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mission import plan as mission_plan
from mission.config import load_config
from planning.errors import InputError
from planning.planfile import SavedPlan

from .nights_rig import write_mission


def test_a_fresh_plan_is_not_read_back_and_equals_the_cached_one(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(write_mission(tmp_path / "m.toml"))
    run_dir = tmp_path / "run"
    real_read = mission_plan.read_plan

    def no_reads(path: Path) -> SavedPlan:
        raise AssertionError(f"read {path} back")

    monkeypatch.setattr(mission_plan, "read_plan", no_reads)
    fresh = mission_plan.prepare_plan(cfg, run_dir)
    assert fresh.source == "planned"
    assert (run_dir / "plan" / "plan.json").exists()  # written for the next run

    monkeypatch.setattr(mission_plan, "read_plan", real_read)
    cached = mission_plan.prepare_plan(cfg, run_dir)
    assert cached.source == "cache"
    a, b = fresh.mission_plan, cached.mission_plan
    assert len(a.stops_xy) > 1
    assert a.plan_hash == b.plan_hash
    assert np.array_equal(a.stops_xy, b.stops_xy)
    assert np.array_equal(a.dwell_s, b.dwell_s)
    assert len(a.legs) == len(b.legs) and all(np.array_equal(x, y) for x, y in zip(a.legs, b.legs, strict=True))
    assert a.room.equals_exact(b.room, 0.0) and a.reachable.equals_exact(b.reachable, 0.0)
    assert a.extra == b.extra
    assert fresh.planned_coverage_pct == cached.planned_coverage_pct


def test_a_fresh_plan_goes_through_the_same_checks_as_a_saved_one(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The in-memory plan is validated as plan.json is (a stop outside the room would be
    refused with the file named), not trusted because it was just made."""
    cfg = load_config(write_mission(tmp_path / "m.toml"))
    real_document = mission_plan.plan_document

    def moved_stop(result):  # type: ignore[no-untyped-def]
        doc = real_document(result)
        doc["waypoints"][0]["x"] = 1e3
        return doc

    monkeypatch.setattr(mission_plan, "plan_document", moved_stop)
    with pytest.raises(InputError, match=r"waypoints\[0\].*outside the plan's reachable region"):
        mission_plan.prepare_plan(cfg, tmp_path / "run")
