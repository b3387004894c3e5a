"""The compensation pass: after a tour that skipped stops, or dwelt at some stops
outside their disc (farther than the position error from the planned point), cover what
they left under-dosed from the stops that were reached.

With ``D(v)`` the guaranteed (pessimistic) dose every room cell ``v`` already got from
the dwell delivered so far *at the poses where it was delivered* (the journalled dwell
poses, each a known point: ``delta = 0``), ``R`` the stops the robot did reach, and
``F`` the faulty stops (skipped, or outside their disc):

    minimize    sum_{u in R} t_u
    subject to  sum_{u in R} t_u E_delta(u, v) >= n(v)   for every cell v with n(v) > 0
                                                         that some u in R can dose
                t_u >= 0

(``E_delta`` the pessimistic irradiance of :func:`planning.dose.cell_irradiance` for a
stop that may again dwell anywhere within ``position_error_m`` of ``u``). The need
``n(v)`` is what the faulty stops failed to deliver, as far as it is needed:

    n(v) = min(r, D_F(v)) - D(v),   D_F(v) = D(v) - A_F(v) + P_F(v)

with ``A_F`` the dose the faulty stops delivered at their actual poses and ``P_F`` the
dose their planned dwell at their planned points would have given (what the plan
counted on). A cell short for another reason (the plan's own residual, the arrival error
of stops inside their disc) gets nothing from this pass: covering every cell a little
short of the plan would turn each dry run's arrival error into extra stops, and the
compensation must stay bounded (issue 13). Without the planned dwell of the faulty stops
the need is ``r - D(v)`` on the cells they see whole from their planned points. Cells no
reached stop can dose stay under-dosed; the mission's report audits the delivered dose
and says where.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse
import shapely
from numpy.typing import NDArray

from planning import grids, sight
from planning.dose import cell_irradiance, disc_fits, solve_cover_lp
from planning.lamp import LampModel

log = logging.getLogger(__name__)

#: Stops handled per block when summing the delivered dose (bounds memory).
STOP_BLOCK = 16
#: Extra dwell below this is LP round-off (seconds).
MIN_EXTRA_S = 1e-6


def delivered_dose(
    room: shapely.Polygon, cells: grids.RoomCells, stops_xy: NDArray[np.float64], dwell_s: NDArray[np.float64],
    lamp: LampModel,
) -> NDArray[np.float64]:
    """Guaranteed dose (J/m^2) of every cell from ``dwell_s`` seconds at ``stops_xy``."""
    dose = np.zeros(cells.n_cells)
    lit = np.flatnonzero(np.asarray(dwell_s) > 0)
    if lit.size == 0:
        return dose
    views = sight.build_views(sight.Boundary.from_polygon(room), np.asarray(stops_xy)[lit])
    all_cells = np.arange(cells.n_cells)
    for s0 in range(0, lit.size, STOP_BLOCK):
        vi = np.arange(s0, min(lit.size, s0 + STOP_BLOCK))
        e = cell_irradiance(views, vi, cells, all_cells, lamp)
        dose += np.asarray(dwell_s)[lit[vi]] @ e
    return dose


def compensation_stops(
    room: shapely.Polygon,
    *,
    reached_xy: NDArray[np.float64],
    delivered_xy: NDArray[np.float64],
    delivered_s: NDArray[np.float64],
    skipped_xy: NDArray[np.float64],
    lamp: LampModel,
    room_eps_m: float,
    outside_xy: NDArray[np.float64] | None = None,
    position_error_m: float = 0.0,
    faulty_planned_s: NDArray[np.float64] | None = None,
    faulty_pose_xy: NDArray[np.float64] | None = None,
    faulty_pose_s: NDArray[np.float64] | None = None,
) -> list[tuple[float, float, float]]:
    """Extra ``(x, y, dwell_s)`` at reached stops covering what the skipped stops
    (``skipped_xy``) and those that dwelt outside their disc (``outside_xy``), their
    planned points, left short (see the module doc).

    ``delivered_xy`` / ``delivered_s``: where all the dwell so far was really delivered
    (the dwell poses) and how long at each. ``faulty_planned_s``: the planned dwell of
    the faulty stops (skipped first, then outside, as given); ``faulty_pose_xy`` /
    ``faulty_pose_s``: the part of the delivered dwell that was theirs. Given, the need
    is what they failed to deliver; else everything short on the cells they see."""
    reached = np.asarray(reached_xy, dtype=np.float64).reshape(-1, 2)
    faulty = np.vstack([
        np.asarray(skipped_xy, dtype=np.float64).reshape(-1, 2),
        np.zeros((0, 2)) if outside_xy is None else np.asarray(outside_xy, dtype=np.float64).reshape(-1, 2),
    ])
    if len(reached) == 0 or len(faulty) == 0:
        return []
    r = lamp.dose_j_m2
    cells = grids.room_cells(room, room_eps_m)
    have = delivered_dose(room, cells, np.asarray(delivered_xy).reshape(-1, 2), np.asarray(delivered_s), lamp)
    boundary = sight.Boundary.from_polygon(room)
    if faulty_planned_s is not None:
        planned_s = np.asarray(faulty_planned_s, dtype=np.float64).reshape(-1)
        if len(planned_s) != len(faulty):
            raise ValueError(f"faulty_planned_s has {len(planned_s)} values for {len(faulty)} faulty stops")
        theirs = np.zeros(cells.n_cells) if faulty_pose_xy is None else delivered_dose(
            room, cells, np.asarray(faulty_pose_xy).reshape(-1, 2), np.asarray(faulty_pose_s), lamp)
        counted_on = have - theirs + delivered_dose(room, cells, faulty, planned_s, lamp)
        need = np.minimum(r, counted_on) - have
    else:
        need = r - have
        fviews = sight.build_views(boundary, faulty)
        seen = np.zeros(cells.n_cells, dtype=bool)
        for s0 in range(0, len(faulty), STOP_BLOCK):
            vi = np.arange(s0, min(len(faulty), s0 + STOP_BLOCK))
            seen |= (cell_irradiance(fviews, vi, cells, np.arange(cells.n_cells), lamp) > 0).any(axis=0)
        need[~seen] = 0.0
    short = np.flatnonzero(need > 1e-9 * r)
    if short.size == 0:
        log.info("compensation: the faulty stops left nothing short")
        return []
    views = sight.build_views(boundary, reached)
    e = cell_irradiance(views, np.arange(len(reached)), cells, short, lamp)  # (R, S), from the points
    if position_error_m > 0:
        # the extra dwell is delivered by a robot that again stops anywhere in the disc:
        # sight from every point of it (disc views), distances at their worst; a stop
        # that doses nothing from its point doses nothing from its disc
        # (a stop whose disc would not fit in the room is not used: its disc views need it)
        useful = np.flatnonzero((e.max(axis=1) > 0) & disc_fits(room, reached, position_error_m))
        e = np.zeros_like(e)
        if useful.size:
            dviews = sight.disc_views(views, position_error_m, sight.reflex_vertices(room), which=useful)
            e[useful] = cell_irradiance(dviews, np.arange(useful.size), cells, short, lamp,
                                        position_error_m=position_error_m)
    coverable = np.flatnonzero(e.max(axis=0) > 0)
    if coverable.size == 0:
        log.warning("compensation: no reached stop can dose the %d under-dosed cells", short.size)
        return []
    # rows scaled to 1: E(u, v) / n(v)
    a = scipy.sparse.csc_matrix((e[:, coverable] / need[short[coverable]][None, :]).T)
    lp = solve_cover_lp(a)
    uncovered = float(cells.area_m2[short].sum() - cells.area_m2[short[coverable]].sum())
    log.info(
        "compensation: %d under-dosed cells (%.2f m^2), %.2f m^2 beyond the reached stops' sight; %.0f s extra",
        short.size, float(cells.area_m2[short].sum()), uncovered, lp.objective,
    )
    keep = np.flatnonzero(lp.t > MIN_EXTRA_S)
    return [(float(reached[i, 0]), float(reached[i, 1]), float(lp.t[i])) for i in keep]
