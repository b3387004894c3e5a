"""As driven (issue 12, part 3): the robot's map pose during each dwell is journalled,
survives a crash and a resume, and the stop's dwell is split over those poses.

Unit level (progress, journal) and tick by tick on the tree rig.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import pytest

from mission.journal import Journal, recover
from tests.tree_rig import DT_S, TreeRig, clean_blackboard, make_rig
from trees.progress import DwellPose, MissionProgress, PoseRecord, StopProgress, StopStatus
from trees.tour import POSE_PERIOD_S

__all__ = ["clean_blackboard"]


def _progress(planned_s: float = 100.0) -> MissionProgress:
    stops = [StopProgress(index=i, x_m=float(i), y_m=0.0, planned_s=planned_s) for i in range(2)]
    return MissionProgress(run_id="r", plan_hash="h", stops=stops)


# ------------------------------------------------------------------ splitting dwell
def test_dwell_is_split_over_the_poses_by_the_time_between_records() -> None:
    p = _progress()
    p.record_pose(0, 10.0, 0.05, 0.0, 0.1, "lamp_on")
    p.credit(0, 10.0, 20.0)
    p.record_pose(0, 20.0, 0.05, 0.0, 0.1, "periodic")  # same place: merged
    p.credit(0, 15.0, 35.0)
    p.record_pose(0, 35.0, 0.35, 0.2, 0.1, "moved")  # a jump after 25 s
    p.credit(0, 5.0, 40.0)
    p.record_pose(0, 40.0, 0.35, 0.2, 0.1, "interrupted")
    poses = p.stops[0].dwell_poses()
    assert poses == [DwellPose(0.05, 0.0, 0.1, 25.0, 2), DwellPose(0.35, 0.2, 0.1, 5.0, 2)]
    assert sum(d.dwell_s for d in poses) == pytest.approx(p.stops[0].delivered_s)
    assert p.stops[0].max_offset_m() == pytest.approx(math.hypot(0.35, 0.2))
    assert p.outside_disc(0.15) == [0]
    assert p.outside_disc(0.5) == []


def test_dwell_after_the_last_record_goes_to_its_pose_and_none_without_records_to_the_plan() -> None:
    p = _progress()
    p.record_pose(0, 0.0, 0.02, 0.01, 0.0, "lamp_on")
    p.credit(0, 12.5, 12.5)  # crashed before the next record
    assert p.stops[0].dwell_poses() == [DwellPose(0.02, 0.01, 0.0, 12.5, 1)]
    p.credit(1, 7.0, 20.0)  # a journal from before pose records
    assert p.stops[1].dwell_poses() == [DwellPose(1.0, 0.0, None, 7.0, 0)]
    assert StopProgress(index=2, x_m=0.0, y_m=0.0, planned_s=5.0).dwell_poses() == []


def test_pose_records_round_trip_through_json() -> None:
    p = _progress()
    p.record_pose(1, 3.0, 1.1, -0.2, 0.5, "lamp_on")
    again = MissionProgress.from_json(p.to_json())
    assert again.stops[1].poses == [PoseRecord(3.0, 1.1, -0.2, 0.5, 0.0, "lamp_on")]
    assert again.stops[0].poses == []


# ------------------------------------------------------------------ journal / resume
def test_journal_replays_poses_once_and_a_resume_adds_to_them(tmp_path: Path) -> None:
    journal = Journal(tmp_path)
    p = _progress()
    journal.attach(p)
    p.record_pose(0, 1.0, 0.03, 0.0, 0.0, "lamp_on")
    p.credit(0, 10.0, 11.0, durable=True)  # state.json now holds the first pose
    journal.sync(wait=True)
    p.record_pose(0, 11.0, 0.03, 0.0, 0.0, "periodic")  # journal only: the crash comes now
    p.credit(0, 4.0, 15.0)
    rec = recover(tmp_path)
    assert rec is not None and rec.progress is not None and not rec.clean
    assert [r.why for r in rec.progress.stops[0].poses] == ["lamp_on", "periodic"]
    again = recover(tmp_path)
    assert again is not None and again.progress is not None
    assert again.progress.stops[0].poses == rec.progress.stops[0].poses
    journal.close(clean=False)

    # the resumed run continues the same progress in a new journal session
    resumed = rec.progress
    journal2 = Journal(tmp_path, seq=rec.seq)
    journal2.attach(resumed)
    resumed.record_pose(0, 100.0, -0.04, 0.05, 0.0, "lamp_on")
    resumed.credit(0, 86.0, 186.0)
    resumed.record_pose(0, 186.0, -0.04, 0.05, 0.0, "end")
    resumed.finish_stop(0, 186.0)
    journal2.close(clean=False)
    final = recover(tmp_path)
    assert final is not None and final.progress is not None
    stop = final.progress.stops[0]
    assert [r.t_s for r in stop.poses] == [1.0, 11.0, 100.0, 186.0]
    assert stop.status is StopStatus.DONE and stop.delivered_s == pytest.approx(100.0)
    split = stop.dwell_poses()
    assert [d.x_m for d in split] == [0.03, -0.04]
    assert [d.dwell_s for d in split] == pytest.approx([14.0, 86.0])


# ------------------------------------------------------------------ tree, tick by tick
def _poses(rig: TreeRig, pos: int) -> list[dict[str, Any]]:
    return [f for f in rig.sink.of("pose") if f["stop"] == pos]


def test_tree_journals_the_pose_at_lamp_on_every_10_s_and_at_the_end() -> None:
    with make_rig(dwell_s=(25.0, 6.0, 5.0)) as rig:
        rig.run_to_end()
        assert rig.progress.outcome == "complete"
        first = _poses(rig, 0)
        assert [f["why"] for f in first] == ["lamp_on", "periodic", "periodic", "end"]
        assert [f["delivered_s"] for f in first] == pytest.approx([0.0, POSE_PERIOD_S, 2 * POSE_PERIOD_S, 25.0])
        # each record is the robot's map pose then, within the arrival tolerance of the stop
        stop = rig.progress.stops[0]
        for f in first:
            assert math.hypot(f["x"] - stop.x_m, f["y"] - stop.y_m) <= rig.ctx.arrival_tolerance_m
        # the lamp-on record comes with the first credited interval, not before the warm-up
        credits = [f for f in rig.sink.of("credit") if f["stop"] == 0]
        assert first[0]["t_s"] == pytest.approx(credits[0]["t_s"] - DT_S)
        assert [f["why"] for f in _poses(rig, 1)] == ["lamp_on", "end"]
        for pos, s in enumerate(rig.progress.stops):
            assert sum(d.dwell_s for d in s.dwell_poses()) == pytest.approx(s.delivered_s)
            assert len(s.poses) == len(_poses(rig, pos))


def test_a_hazard_mid_dwell_journals_the_pose_at_the_interruption() -> None:
    with make_rig(dwell_s=(12.0, 6.0, 5.0)) as rig:
        rig.tick_until(lambda r: r.progress.stops[0].delivered_s >= 4.0, what="4 s at stop 0")
        rig.world.set_input("door_closed", False)
        rig.tick()
        assert not rig.lamp_on()
        whys = [f["why"] for f in _poses(rig, 0)]
        assert whys == ["lamp_on", "interrupted"]
        rig.world.set_input("door_closed", True)
        rig.run_to_end()
        records = _poses(rig, 0)
        assert [f["why"] for f in records] == ["lamp_on", "interrupted", "lamp_on", "end"]
        # the period counts from the last record: 4 s + 10 s is past the 12 s dwell
        assert records[1]["delivered_s"] == records[2]["delivered_s"] == pytest.approx(4.0 + DT_S)
        stop = rig.progress.stops[0]
        assert sum(d.dwell_s for d in stop.dwell_poses()) == pytest.approx(12.0)


def test_a_localisation_jump_mid_dwell_is_journalled_and_the_rest_credited_there() -> None:
    with make_rig(dwell_s=(20.0, 6.0, 5.0)) as rig:
        rig.tick_until(lambda r: r.progress.stops[0].delivered_s >= 8.0, what="8 s at stop 0")
        before = rig.drivers.drive.odometry()
        rig.world.jump_localisation(0.25, -0.1)
        rig.tick()
        assert rig.lamp_on()  # the dwell goes on
        moved = _poses(rig, 0)[-1]
        assert moved["why"] == "moved"
        assert (moved["x"], moved["y"]) == pytest.approx((before.x_m + 0.25, before.y_m - 0.1))
        at_jump = moved["delivered_s"]
        rig.run_to_end()
        split = rig.progress.stops[0].dwell_poses()
        assert len(split) == 2
        # the jump happened at the start of the tick that saw it: that tick's interval is
        # the old pose's; the rest of the dwell is the jumped pose's
        assert at_jump == pytest.approx(8.0 + DT_S)
        assert split[0].dwell_s == pytest.approx(at_jump)
        assert split[1].dwell_s == pytest.approx(20.0 - at_jump)
        assert (split[1].x_m, split[1].y_m) == pytest.approx((moved["x"], moved["y"]))
        # the navigator set off for the next stop and re-localised: later poses are true again
        assert rig.world.localisation_offset() == (0.0, 0.0, 0.0)
        nxt = rig.progress.stops[1]
        assert rig.progress.stops[1].max_offset_m() <= rig.ctx.arrival_tolerance_m
        assert nxt.poses and all(p.why != "moved" for p in nxt.poses)
        rig.ctx.position_error_m = 0.15
        assert rig.progress.outside_disc(0.15) == [0]


def test_the_journalled_pose_is_the_map_pose_the_context_gives() -> None:
    # on hardware the runner passes the navigator's map pose (odometry through its
    # localisation); here a map frame 5 m off the odometry
    with make_rig() as rig:
        odometry = rig.drivers.drive.odometry
        rig.ctx.pose_source = lambda: dataclasses.replace(odometry(), x_m=odometry().x_m + 5.0)
        rig.run_to_end()
        for stop in rig.progress.stops:
            assert stop.poses
            for rec in stop.poses:
                assert rec.x_m - 5.0 == pytest.approx(stop.x_m, abs=rig.ctx.arrival_tolerance_m)
