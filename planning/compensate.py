"""The compensation pass: after a tour that skipped stops, cover what they left
under-dosed from the stops that were reached.

With ``D(v)`` the guaranteed (pessimistic) dose every room cell ``v`` already got
from the dwell delivered so far, and ``R`` the stops the robot did reach:

    minimize    sum_{u in R} t_u
    subject to  sum_{u in R} t_u E(u, v) >= r - D(v)   for every cell v with D(v) < r
                                                       that some u in R can dose
                t_u >= 0

(``E`` the pessimistic irradiance of :func:`planning.dose.cell_irradiance`). Cells no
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
from planning.dose import cell_irradiance, solve_cover_lp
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
) -> list[tuple[float, float, float]]:
    """Extra ``(x, y, dwell_s)`` at reached stops covering what the skipped ones left."""
    reached = np.asarray(reached_xy, dtype=np.float64).reshape(-1, 2)
    if len(reached) == 0 or len(np.asarray(skipped_xy).reshape(-1, 2)) == 0:
        return []
    cells = grids.room_cells(room, room_eps_m)
    have = delivered_dose(room, cells, np.asarray(delivered_xy).reshape(-1, 2), np.asarray(delivered_s), lamp)
    need = lamp.dose_j_m2 - have
    short = np.flatnonzero(need > 1e-9 * lamp.dose_j_m2)
    if short.size == 0:
        return []
    views = sight.build_views(sight.Boundary.from_polygon(room), reached)
    e = cell_irradiance(views, np.arange(len(reached)), cells, short, lamp)  # (R, S)
    coverable = np.flatnonzero(e.max(axis=0) > 0)
    if coverable.size == 0:
        log.warning("compensation: no reached stop can dose the %d under-dosed cells", short.size)
        return []
    # rows scaled to 1: E(u, v) / (r - D(v))
    a = scipy.sparse.csc_matrix((e[:, coverable] / need[short[coverable]][None, :]).T)
    lp = solve_cover_lp(a)
    uncovered = float(cells.area_m2[short].sum() - cells.area_m2[short[coverable]].sum())
    log.info(
        "compensation: %d under-dosed cells (%.2f m^2), %.2f m^2 beyond the reached stops' sight; %.0f s extra",
        short.size, float(cells.area_m2[short].sum()), uncovered, lp.objective,
    )
    keep = np.flatnonzero(lp.t > MIN_EXTRA_S)
    return [(float(reached[i, 0]), float(reached[i, 1]), float(lp.t[i])) for i in keep]
