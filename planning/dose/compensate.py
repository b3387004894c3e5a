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

(``E_delta`` the pessimistic irradiance of :func:`planning.dose.planner.cell_irradiance` for a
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

**The budget** (issue 13: one 0.3 m obstacle made the pass plan 5.9x the whole plan's
dwell for 2.75 m^2, and the mission then aborted on its own compensation). The extra
dwell is capped at ``max_extra_s`` (the mission gives the smaller of
``planner.compensation_max_s`` and the battery's reach). A cell ``v`` alone costs at
least ``c(v) = n(v) / max_u E_delta(u, v)`` seconds, whatever stops cover it, so cells
dearer than the budget are left at once; when the LP over the rest still exceeds the
budget, the cells are taken cheapest first: a bisection on the cost threshold ``T``
finds the largest set ``{v : c(v) <= T}`` whose cover LP fits (the LP's optimum only
grows as cells are added). What stays short is returned as parts (area, centroid,
bounding box) with the cause: ``over budget`` or ``no reached stop can dose it``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose import disc_sight, grids, sight
from planning.dose.cover_lp import solve_cover_lp
from planning.dose.floor import disc_fits
from planning.dose.irradiance import cell_irradiance
from planning.dose.lamp import LampModel

log = logging.getLogger(__name__)

#: Stops handled per block when summing the delivered dose (bounds memory).
STOP_BLOCK = 16
#: A cell needs dose when its need exceeds this share of the threshold (below: round-off).
NEED_MIN = 1e-9
#: The faulty stops' shortfall below which a cell cannot need dose (a share of the
#: threshold, half of NEED_MIN: the need exceeds the shortfall by round-off at most).
NEED_SLACK = 0.5 * NEED_MIN
#: Extra dwell below this is LP round-off (seconds).
MIN_EXTRA_S = 1e-6
#: Bisection steps on the cost threshold when the cover LP exceeds the budget.
BUDGET_BISECTION_STEPS = 14

#: Default cap of the compensation pass's extra dwell (when none is given):
#: this fraction of the plan's dwell.
COMPENSATION_PLAN_FRACTION = 0.25
#: Share of the battery's reach (above the reserve, after the rest of the plan) the
#: compensation pass may plan as dwell: the rest is for driving to its stops, warm-ups
#: after interruptions and the way home.
COMPENSATION_BATTERY_SHARE = 0.8

CAUSE_OVER_BUDGET = "over budget"
CAUSE_OUT_OF_SIGHT = "no reached stop can dose it"


@dataclass
class CompensationPlan:
    """What the compensation pass planned and what it left (see the module doc)."""

    #: extra ``(x, y, dwell_s)`` at reached stops
    stops: list[tuple[float, float, float]] = field(default_factory=list)
    #: the cap on the extra dwell (s; inf: none) and what set it
    budget_s: float = math.inf
    budget_from: str = ""
    #: the extra dwell covering every cell a reached stop can dose (s), and the planned extra
    needed_s: float = 0.0
    extra_s: float = 0.0
    #: under-dosed area the faulty stops left (m^2), and how much of it the extra dwell covers
    short_m2: float = 0.0
    covered_m2: float = 0.0
    #: what stays short: ``{"area_m2", "x", "y", "bbox": [x0, y0, x1, y1], "cause"}``, largest first
    left: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "budget_s": None if math.isinf(self.budget_s) else self.budget_s,
            "budget_from": self.budget_from,
            "needed_s": self.needed_s,
            "extra_s": self.extra_s,
            "short_m2": self.short_m2,
            "covered_m2": self.covered_m2,
            "left": self.left,
        }


def compensation_budget_s(plan_s: float, given_s: float | None, reach_s: float | None, *,
                          setting: str = "max_extra_s") -> tuple[float, str]:
    """The compensation pass's cap on extra dwell and what sets it: the smaller of
    ``given_s`` (default :data:`COMPENSATION_PLAN_FRACTION` of ``plan_s``, the plan's
    dwell) and :data:`COMPENSATION_BATTERY_SHARE` of the battery's reach ``reach_s``
    (None: unknown). ``setting`` is the name under which the caller gives ``given_s``."""
    if given_s is None:
        budget, why = COMPENSATION_PLAN_FRACTION * plan_s, (
            f"{COMPENSATION_PLAN_FRACTION:g} x the plan's {plan_s:.0f} s ({setting})")
    else:
        budget, why = float(given_s), setting
    if reach_s is not None and COMPENSATION_BATTERY_SHARE * reach_s < budget:
        budget, why = COMPENSATION_BATTERY_SHARE * reach_s, (
            f"{COMPENSATION_BATTERY_SHARE:g} x the battery's reach of {reach_s:.0f} s")
    return budget, why


def _left_parts(
    room: BaseGeometry, cells: grids.RoomCells, idx: NDArray[np.int64], cause: str
) -> list[dict[str, Any]]:
    """The connected parts of cells ``idx`` (their lattice squares cut to the room)."""
    if idx.size == 0:
        return []
    half = cells.spacing_m / 2.0
    c = cells.centre_xy[idx]
    # the squares of neighbouring cells touch: a hair of growth makes the union connected
    grow = 1e-9
    squares = shapely.box(c[:, 0] - half - grow, c[:, 1] - half - grow, c[:, 0] + half + grow, c[:, 1] + half + grow)
    union = shapely.intersection(shapely.union_all(squares), room)
    parts = shapely.get_parts(union)
    parts = parts[(shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)]
    if len(parts) == 0:
        return []
    # each part's area is the area of its cells (not of the grown squares)
    owner = shapely.STRtree(parts).query_nearest(shapely.points(c), return_distance=False)[1]
    areas = np.bincount(owner, weights=cells.area_m2[idx], minlength=len(parts))
    centres = shapely.get_coordinates(shapely.centroid(parts))
    bounds = shapely.bounds(parts)
    return [
        {"area_m2": float(areas[k]), "x": float(centres[k, 0]), "y": float(centres[k, 1]),
         "bbox": [float(v) for v in bounds[k]], "cause": cause}
        for k in np.argsort(-areas, kind="stable") if areas[k] > 0
    ]


def _fit_budget(
    e: NDArray[np.float64], need: NDArray[np.float64], budget_s: float
) -> tuple[NDArray[np.int64], Any, float]:
    """Columns of ``e`` (cells) to cover within ``budget_s``, their LP, and the LP's
    optimum over every column (``needed_s``). See the module doc."""
    n = e.shape[1]

    def lp_for(cols: NDArray[np.int64]) -> Any:
        a = scipy.sparse.csc_matrix((e[:, cols] / need[cols][None, :]).T)
        return solve_cover_lp(a)

    every = np.arange(n)
    full = lp_for(every)
    if full.objective <= budget_s:
        return every, full, float(full.objective)
    cost = need / e.max(axis=0)  # the least dwell that covers each cell on its own
    order = np.argsort(cost, kind="stable")
    fits = int(np.searchsorted(cost[order], budget_s, side="right"))  # the cells not dearer than the budget
    best: tuple[NDArray[np.int64], Any] = (order[:0], None)
    lo, hi = 0, fits  # prefix lengths: lo fits, hi is unknown
    if hi > 0:
        lp = lp_for(order[:hi])
        if lp.objective <= budget_s:
            return order[:hi], lp, float(full.objective)
        for _ in range(BUDGET_BISECTION_STEPS):
            if hi - lo <= 1:
                break
            mid = (lo + hi) // 2
            lp = lp_for(order[:mid])
            if lp.objective <= budget_s:
                lo, best = mid, (order[:mid], lp)
            else:
                hi = mid
    if best[1] is None and lo > 0:
        best = (order[:lo], lp_for(order[:lo]))
    return best[0], best[1], float(full.objective)


def delivered_dose(
    room: shapely.Polygon, cells: grids.RoomCells, stops_xy: NDArray[np.float64], dwell_s: NDArray[np.float64],
    lamp: LampModel, rows: NDArray[np.int64] | None = None,
) -> NDArray[np.float64]:
    """Guaranteed dose (J/m^2) from ``dwell_s`` seconds at ``stops_xy`` of every cell, or
    of the cells ``rows`` (in that order) when given."""
    rows = np.arange(cells.n_cells) if rows is None else np.asarray(rows, dtype=np.int64)
    dose = np.zeros(rows.size)
    lit = np.flatnonzero(np.asarray(dwell_s) > 0)
    if lit.size == 0 or rows.size == 0:
        return dose
    views = sight.build_views(sight.Boundary.from_polygon(room), np.asarray(stops_xy)[lit])
    for s0 in range(0, lit.size, STOP_BLOCK):
        vi = np.arange(s0, min(lit.size, s0 + STOP_BLOCK))
        e = cell_irradiance(views, vi, cells, rows, lamp)
        dose += np.asarray(dwell_s)[lit[vi]] @ e
    return dose


def compensation_stops(room: shapely.Polygon, **kw: Any) -> list[tuple[float, float, float]]:
    """The extra stops of :func:`plan_compensation` (same keyword arguments; no budget unless
    ``max_extra_s`` is given)."""
    return plan_compensation(room, **kw).stops


def _need(room: shapely.Polygon, cells: grids.RoomCells, boundary: sight.Boundary,
          delivered_xy: NDArray[np.float64], delivered_s: NDArray[np.float64],
          faulty: NDArray[np.float64], lamp: LampModel, faulty_planned_s: NDArray[np.float64] | None,
          faulty_pose_xy: NDArray[np.float64] | None, faulty_pose_s: NDArray[np.float64] | None,
          ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The cells that may still need dose after the dwell delivered at ``delivered_xy``
    (``delivered_s`` seconds at each), and the dose each needs (J/m^2): what the faulty
    stops failed to deliver when their planned dwell is given, else everything short on
    the cells they see (see :func:`plan_compensation`).

    The need is positive only where the faulty stops' planned dose exceeds what they
    delivered (or, without their planned dwell, where they see the cell), so the
    delivered dose of every stop, the costly sum, is taken on those cells alone (the
    faulty stops' own doses, on every cell, are few stops' worth). Elsewhere the need is
    at most ``NEED_SLACK * r`` below the threshold :func:`plan_compensation` applies."""
    r = lamp.dose_j_m2
    if faulty_planned_s is not None:
        planned_s = np.asarray(faulty_planned_s, dtype=np.float64).reshape(-1)
        if len(planned_s) != len(faulty):
            raise ValueError(f"faulty_planned_s has {len(planned_s)} values for {len(faulty)} faulty stops")
        theirs = np.zeros(cells.n_cells) if faulty_pose_xy is None else delivered_dose(
            room, cells, np.asarray(faulty_pose_xy).reshape(-1, 2), np.asarray(faulty_pose_s), lamp)
        planned = delivered_dose(room, cells, faulty, planned_s, lamp)
        # need = min(r, have - theirs + planned) - have <= planned - theirs (+ round-off)
        cand = np.flatnonzero(planned - theirs > NEED_SLACK * r)
        have = delivered_dose(room, cells, delivered_xy, delivered_s, lamp, rows=cand)
        return cand, np.minimum(r, have - theirs[cand] + planned[cand]) - have
    fviews = sight.build_views(boundary, faulty)
    seen = np.zeros(cells.n_cells, dtype=bool)
    for s0 in range(0, len(faulty), STOP_BLOCK):
        vi = np.arange(s0, min(len(faulty), s0 + STOP_BLOCK))
        seen |= (cell_irradiance(fviews, vi, cells, np.arange(cells.n_cells), lamp) > 0).any(axis=0)
    cand = np.flatnonzero(seen)
    return cand, r - delivered_dose(room, cells, delivered_xy, delivered_s, lamp, rows=cand)


def _reached_irradiance(room: shapely.Polygon, cells: grids.RoomCells, boundary: sight.Boundary,
                        reached: NDArray[np.float64], short: NDArray[np.intp], lamp: LampModel,
                        position_error_m: float) -> NDArray[np.float64]:
    """Irradiance ``(R, S)`` of the ``short`` cells from the reached stops, guaranteed
    within ``position_error_m`` of each."""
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
            dviews = disc_sight.disc_views(views, position_error_m, disc_sight.reflex_vertices(room), which=useful)
            e[useful] = cell_irradiance(dviews, np.arange(useful.size), cells, short, lamp,
                                        position_error_m=position_error_m)
    return e


def plan_compensation(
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
    max_extra_s: float = math.inf,
    budget_from: str = "",
) -> CompensationPlan:
    """Extra ``(x, y, dwell_s)`` at reached stops covering what the skipped stops
    (``skipped_xy``) and those that dwelt outside their disc (``outside_xy``), their
    planned points, left short (see the module doc).

    ``delivered_xy`` / ``delivered_s``: where all the dwell so far was really delivered
    (the dwell poses) and how long at each. ``faulty_planned_s``: the planned dwell of
    the faulty stops (skipped first, then outside, as given); ``faulty_pose_xy`` /
    ``faulty_pose_s``: the part of the delivered dwell that was theirs. Given, the need
    is what they failed to deliver; else everything short on the cells they see.
    ``max_extra_s``: the budget of extra dwell (``budget_from`` says what set it)."""
    if not max_extra_s >= 0:
        raise ValueError(f"max_extra_s must be >= 0, got {max_extra_s!r}")
    result = CompensationPlan(budget_s=float(max_extra_s), budget_from=budget_from)
    reached = np.asarray(reached_xy, dtype=np.float64).reshape(-1, 2)
    faulty = np.vstack([
        np.asarray(skipped_xy, dtype=np.float64).reshape(-1, 2),
        np.zeros((0, 2)) if outside_xy is None else np.asarray(outside_xy, dtype=np.float64).reshape(-1, 2),
    ])
    if len(reached) == 0 or len(faulty) == 0:
        return result
    r = lamp.dose_j_m2
    cells = grids.room_cells(room, room_eps_m)
    boundary = sight.Boundary.from_polygon(room)
    cand, need_c = _need(room, cells, boundary, np.asarray(delivered_xy).reshape(-1, 2), np.asarray(delivered_s),
                         faulty, lamp, faulty_planned_s, faulty_pose_xy, faulty_pose_s)
    need = np.zeros(cells.n_cells)
    need[cand] = need_c
    short = np.flatnonzero(need > NEED_MIN * r)
    if short.size == 0:
        log.info("compensation: the faulty stops left nothing short")
        return result
    result.short_m2 = float(cells.area_m2[short].sum())
    e = _reached_irradiance(room, cells, boundary, reached, short, lamp, position_error_m)
    coverable = np.flatnonzero(e.max(axis=0) > 0)
    blind = np.setdiff1d(np.arange(short.size), coverable)
    left = _left_parts(room, cells, short[blind], CAUSE_OUT_OF_SIGHT)
    if coverable.size == 0:
        log.warning("compensation: no reached stop can dose the %d under-dosed cells", short.size)
        result.left = left
        return result
    # rows scaled to 1: E(u, v) / n(v)
    ec = e[:, coverable]
    nc = need[short[coverable]]
    chosen, lp, result.needed_s = _fit_budget(ec, nc, result.budget_s)
    dropped = np.setdiff1d(np.arange(coverable.size), chosen)
    left += _left_parts(room, cells, short[coverable[dropped]], CAUSE_OVER_BUDGET)
    result.left = sorted(left, key=lambda part: -part["area_m2"])
    result.covered_m2 = float(cells.area_m2[short[coverable[chosen]]].sum())
    uncovered = result.short_m2 - result.covered_m2
    if lp is None:
        log.warning("compensation: no under-dosed cell can be covered within the budget of %.0f s (%s);"
                    " %.0f s would cover what the reached stops see", result.budget_s, budget_from or "given",
                    result.needed_s)
        return result
    result.extra_s = float(lp.objective)
    log.info(
        "compensation: %d under-dosed cells (%.2f m^2); %.0f s extra covers %.2f m^2 (budget %s, all %.0f s);"
        " %.2f m^2 left",
        short.size, result.short_m2, lp.objective, result.covered_m2,
        "none" if math.isinf(result.budget_s) else f"{result.budget_s:.0f} s ({budget_from or 'given'})",
        result.needed_s, uncovered,
    )
    keep = np.flatnonzero(lp.t > MIN_EXTRA_S)
    result.stops = [(float(reached[i, 0]), float(reached[i, 1]), float(lp.t[i])) for i in keep]
    return result
