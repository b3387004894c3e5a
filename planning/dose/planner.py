"""The dose planner: stops and dwell times so that the room gets the lethal dose.

Methods (:data:`METHODS`, :class:`PlanSettings.method`):

``pessimistic`` (default, guaranteed)
    Stops on a lattice of spacing ``eps_m`` in the reachable region; room cells of
    spacing ``room_eps_m`` clipped to the room (boundary slivers included). A stop doses
    a cell only if the whole cell is visible from it and outside its shadow disc, and
    then with the irradiance at the cell's farthest point: the minimum over the cell.
    Every cell some stop can dose that way is constrained, so the dose on every point
    of those cells is at least the threshold; the claimed coverage is their area.
``lower-bound`` (a bound, not a plan)
    Optimistic: each candidate stop stands for a whole stop cell (square ``&``
    reachable), dosing a room point as if from the cell's nearest point, and seeing it if
    any point of the cell does. Any plan with stops anywhere in the reachable region
    that doses the room points is feasible for this LP, so its optimum is a lower bound
    on every plan. Constraints sit at the vertices of the cells the pessimistic method
    can dose (so the bound never exceeds the pessimistic plan); the stop cells start at
    ``lb_eps_m`` and those the LP uses are split until ``lb_min_eps_m``.
``point``
    The plain grid-point LP: stops at lattice points, constraints at room-cell centres.
``naive``
    One stop at the reachable region's representative point, dwelling until its
    farthest visible point has the dose (the paper's baseline).
``bnb``
    The point plan scaled by a certified lower bound on the dimmest point of the region
    it doses, from branch and bound over a triangulation of that region.

The LP (all methods but naive), rows scaled by the threshold r:

    minimize    sum_u t_u
    subject to  sum_u t_u E(u, v) / r >= 1     for every constrained room element v
                t_u >= 0

solved with HiGHS (through highspy, one model kept and re-solved from its last basis)
by *constraint generation*: start from a subset of the rows, solve, evaluate every row
under the plan (only stops with t > 0), add the violated rows, repeat until none is
violated (relative tolerance ``PlanSettings.violation_tol``). Rows met with a margin
leave the LP again (they are still checked every round). Inside each round, *column
generation*: only stops priced in by a negative reduced cost ``1 - y . A[:, u]`` are in
the LP; stops are priced with a cheap upper bound of their column first
(:func:`.irradiance.cell_irradiance_bound`), and get an exact column only if that bound lets them
enter. For ``pessimistic``, once no row is violated, a *search* proposes
better-placed stops from a lattice four times finer than ``eps_m`` over the whole
reachable region, scored by the duals of the binding rows (:meth:`.floor.Floor.search`); they
are priced like the others, pass after pass, until a pass gains less than
``SEARCH_MIN_GAIN``. On the HRI Lab (room cells 0.025 m) that takes the plan from
40,715 s (lattice stops only) to 33,669 s. (``refine_levels`` adds half-spacing
neighbours of the stops in use instead: a local search, which misses a better place
away from the stops in use.) An *open room*, whose first rows are dosed from nearly
every stop, is priced on the lattice at twice ``eps_m`` with candidates along the
reachable region's boundary, and its search is bounded
(:meth:`.generation.Generation._open_room`, ``PlanSettings.open_room``).

Evaluating every 2.5 cm cell under the plan is the expensive step; it is certified in
bulk with coarse cells (``COARSE_M``) that nest the fine ones: a stop that wholly sees
every coarse piece of a square doses every fine cell inside it at least as much as the
dimmest of those pieces, so a square whose guaranteed dose already reaches the
threshold needs no fine evaluation.

The planner in modules: :mod:`.plan_types` (:class:`PlanSettings`, :class:`DosePlan`),
:mod:`.cover_lp` (the HiGHS model), :mod:`.irradiance` (the LP's entries), :mod:`.floor`
(rows and candidate stops), :mod:`.generation` (constraint and column generation),
:mod:`.methods` (pessimistic, point, naive), :mod:`.lower_bound`, :mod:`.bnb`. This module
is the entry: :func:`plan_dose`, :func:`check_grids`, and the names callers use.
"""

from __future__ import annotations

import time

import shapely

from planning.dose import grids
from planning.dose.bnb import plan_bnb
from planning.dose.cover_lp import InfeasibleError, SolverError
from planning.dose.floor import build_floor
from planning.dose.lower_bound import plan_lower_bound
from planning.dose.methods import plan_grid_lp, plan_naive
from planning.dose.plan_types import METHODS, DosePlan, EmptyRoomError, PlanSettings, Progress, Region
from planning.errors import RoomError

__all__ = [
    "METHODS",
    "DosePlan",
    "EmptyRoomError",
    "InfeasibleError",
    "PlanSettings",
    "Progress",
    "Region",
    "SolverError",
    "check_grids",
    "plan_dose",
]


def _validate(room: object, reachable: object) -> tuple[Region, Region]:
    if not isinstance(room, (shapely.Polygon, shapely.MultiPolygon)):
        raise RoomError("must be a shapely Polygon or MultiPolygon", field="room", value=type(room).__name__)
    if not room.is_valid:
        raise RoomError(f"invalid polygon ({shapely.is_valid_reason(room)})", field="room")
    if room.is_empty or room.area <= 0:
        raise EmptyRoomError("room: the room polygon has no area")
    if not isinstance(reachable, (shapely.Polygon, shapely.MultiPolygon)):
        raise RoomError("must be a shapely Polygon or MultiPolygon", field="reachable", value=type(reachable).__name__)
    if reachable.is_empty or reachable.area <= 0:
        raise EmptyRoomError("reachable: the reachable region has no area (room narrower than the robot?)")
    if not room.buffer(1e-9).covers(reachable):
        raise RoomError("reachable region is not inside the room", field="reachable")
    return room, reachable


def plan_dose(
    room: shapely.Polygon | shapely.MultiPolygon,
    reachable: shapely.Polygon | shapely.MultiPolygon,
    settings: PlanSettings = PlanSettings(),
    *,
    progress: Progress | None = None,
) -> DosePlan:
    """Plan stops and dwell times for ``room`` with stops in ``reachable`` (see module doc)."""
    t0 = time.perf_counter()
    room, reachable = _validate(room, reachable)
    check_grids(room, reachable, settings)
    if settings.method == "naive":
        plan = plan_naive(room, reachable, settings)
    elif settings.method in ("pessimistic", "point"):
        delta = settings.position_error_m if settings.method == "pessimistic" else 0.0
        fl = build_floor(room, reachable, settings, progress, delta_m=delta)
        plan, _, _ = plan_grid_lp(fl, settings, progress, method=settings.method)
    elif settings.method == "lower-bound":
        plan = plan_lower_bound(room, reachable, settings, progress)
    else:
        plan = plan_bnb(room, reachable, settings, progress)
    return _with_time(plan, time.perf_counter() - t0)


def check_grids(room: Region, reachable: Region, settings: PlanSettings) -> None:
    """Refuse settings whose grids would not fit in memory, before any is allocated
    (:class:`grids.GridTooLarge`, an InputError naming the spacing and the estimate)."""
    est: list[grids.GridEstimate] = []
    if settings.method != "naive":
        est.append(grids.estimate_grid("room cells", "room_eps_m", room.bounds, settings.room_eps_m,
                                       grids.ROOM_SQUARE_BYTES))
    if settings.method in ("pessimistic", "point", "bnb"):
        est.append(grids.estimate_grid("candidate stops", "eps_m", reachable.bounds, settings.eps_m,
                                       grids.STOP_POINT_BYTES, pad=2))
        if settings.search_spacing_m is not None:
            own = settings.search_eps_m is not None
            est.append(grids.estimate_grid(
                "stop search" if own else "stop search (eps_m / 4)", "search_eps_m" if own else "eps_m",
                reachable.bounds, settings.search_spacing_m, grids.STOP_POINT_BYTES, pad=2,
                value=None if own else settings.eps_m))
    if settings.method == "lower-bound":
        est.append(grids.estimate_grid("lower-bound stop cells", "lb_min_eps_m", reachable.bounds,
                                       settings.lb_min_eps_m, grids.ROOM_SQUARE_BYTES, pad=2))
    cap = None if settings.max_grid_mib is None else int(settings.max_grid_mib * 1024**2)
    grids.check_grid_memory(est, cap)


def _with_time(plan: DosePlan, solve_s: float) -> DosePlan:
    return DosePlan(**{**plan.__dict__, "solve_s": solve_s})
