"""The compensation pass covers what a stop that dwelt outside its disc left short,
computed from the dose delivered at the actual dwell poses (issue 12, part 3)."""

from __future__ import annotations

import numpy as np
from shapely.geometry import box

from planning.dose import grids
from planning.dose.compensate import compensation_stops, delivered_dose
from planning.dose.lamp import LampModel

ROOM = box(0.0, 0.0, 4.0, 3.0)
LAMP = LampModel()
EPS_M = 0.1
STOPS = np.array([[1.0, 1.5], [3.0, 1.5]])


def _plan() -> np.ndarray:
    """Dwell at STOPS that doses every cell they can (the pass itself, from nothing)."""
    extra = compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=np.zeros((0, 2)), delivered_s=np.zeros(0),
        skipped_xy=np.zeros((0, 2)), outside_xy=STOPS, lamp=LAMP, room_eps_m=EPS_M,
    )
    dwell = np.zeros(len(STOPS))
    for x, y, t in extra:
        dwell[int(np.argmin(np.hypot(STOPS[:, 0] - x, STOPS[:, 1] - y)))] += t
    assert (dwell > 0).all()
    return dwell


def test_a_stop_dwelt_outside_its_disc_is_compensated_and_the_shortfall_covered() -> None:
    dwell = _plan()
    cells = grids.room_cells(ROOM, EPS_M)
    # as planned: nothing short, nothing to do
    assert compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=STOPS, delivered_s=dwell, skipped_xy=np.zeros((0, 2)),
        outside_xy=STOPS[:1], lamp=LAMP, room_eps_m=EPS_M,
    ) == []
    # stop 0 dwelt 0.6 m off (a localisation jump): its cells are short
    actual = STOPS.copy()
    actual[0] += (-0.6, 0.6)
    have = delivered_dose(ROOM, cells, actual, dwell, LAMP)
    assert (have < LAMP.dose_j_m2 * (1 - 1e-6)).any()
    extra = compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=actual, delivered_s=dwell, skipped_xy=np.zeros((0, 2)),
        outside_xy=STOPS[:1], lamp=LAMP, room_eps_m=EPS_M,
    )
    assert extra and all(t > 0 for _, _, t in extra)
    total = sum(t for _, _, t in extra)
    assert total <= dwell.sum()  # bounded: never more than the plan itself here
    # dose from the delivered dwell at the actual poses plus the extra at the reached
    # stops reaches the lethal dose on every cell the faulty stop was there to dose
    xy = np.vstack([actual, [[x, y] for x, y, _ in extra]])
    t = np.concatenate([dwell, [t for _, _, t in extra]])
    after = delivered_dose(ROOM, cells, xy, t, LAMP)
    short_before = have < LAMP.dose_j_m2 * (1 - 1e-6)
    assert (after[short_before] >= LAMP.dose_j_m2 * (1 - 1e-6)).all()


def test_only_the_faulty_stops_cells_are_compensated() -> None:
    dwell = _plan()
    # both stops' dwell cut by a tenth (a shortfall everywhere), but only stop 1 is faulty
    short = dwell * 0.9
    extra_one = compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=STOPS, delivered_s=short, skipped_xy=np.zeros((0, 2)),
        outside_xy=STOPS[1:], lamp=LAMP, room_eps_m=EPS_M,
    )
    extra_all = compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=STOPS, delivered_s=short, skipped_xy=np.zeros((0, 2)),
        outside_xy=STOPS, lamp=LAMP, room_eps_m=EPS_M,
    )
    assert 0 < sum(t for *_, t in extra_one) < sum(t for *_, t in extra_all)


def test_extra_dwell_is_planned_for_a_robot_that_again_stops_within_the_disc() -> None:
    dwell = _plan()
    actual = STOPS.copy()
    actual[0] += (-0.6, 0.6)
    kw = dict(reached_xy=STOPS, delivered_xy=actual, delivered_s=dwell, skipped_xy=np.zeros((0, 2)),
              outside_xy=STOPS[:1], lamp=LAMP, room_eps_m=EPS_M)
    exact = sum(t for *_, t in compensation_stops(ROOM, **kw))
    robust = sum(t for *_, t in compensation_stops(ROOM, position_error_m=0.15, **kw))
    assert robust > exact * (1 + 1e-3)


def test_nothing_faulty_means_no_compensation() -> None:
    assert compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=STOPS, delivered_s=np.zeros(2), skipped_xy=np.zeros((0, 2)),
        outside_xy=np.zeros((0, 2)), lamp=LAMP, room_eps_m=EPS_M,
    ) == []


def test_with_the_faulty_stops_planned_dwell_only_what_they_failed_to_deliver_is_owed() -> None:
    dwell = _plan()
    cells = grids.room_cells(ROOM, EPS_M)
    # every stop delivered only 90 % (short everywhere), and stop 0 at a pose 0.6 m off
    short = dwell * 0.9
    actual = STOPS.copy()
    actual[0] += (-0.6, 0.6)
    base = dict(reached_xy=STOPS, delivered_xy=actual, delivered_s=short, skipped_xy=np.zeros((0, 2)),
                outside_xy=STOPS[:1], lamp=LAMP, room_eps_m=EPS_M)
    lost = dict(faulty_planned_s=dwell[:1], faulty_pose_xy=actual[:1], faulty_pose_s=short[:1])
    owed = compensation_stops(ROOM, **base, **lost)
    everything = compensation_stops(ROOM, **base)
    assert 0 < sum(t for *_, t in owed) < sum(t for *_, t in everything)
    # the extra dwell gives back, on every cell, what stop 0 was counted on for (up to the
    # lethal dose), and no more is asked for: stop 1's own 10 % is not the faulty stop's doing
    have = delivered_dose(ROOM, cells, actual, short, LAMP)
    counted_on = have - delivered_dose(ROOM, cells, actual[:1], short[:1], LAMP) \
        + delivered_dose(ROOM, cells, STOPS[:1], dwell[:1], LAMP)
    target = np.minimum(LAMP.dose_j_m2, counted_on)
    xy = np.vstack([actual, [[x, y] for x, y, _ in owed]])
    t = np.concatenate([short, [t for *_, t in owed]])
    after = delivered_dose(ROOM, cells, xy, t, LAMP)
    assert (after >= target - 1e-6 * LAMP.dose_j_m2).all()
    assert (after < LAMP.dose_j_m2 * (1 - 1e-6)).any()  # the rest stays short, reported by the audit


def test_a_faulty_stop_that_delivered_what_was_counted_on_owes_nothing() -> None:
    dwell = _plan()
    assert compensation_stops(
        ROOM, reached_xy=STOPS, delivered_xy=STOPS, delivered_s=dwell, skipped_xy=np.zeros((0, 2)),
        outside_xy=STOPS[:1], lamp=LAMP, room_eps_m=EPS_M,
        faulty_planned_s=dwell[:1], faulty_pose_xy=STOPS[:1], faulty_pose_s=dwell[:1],
    ) == []
