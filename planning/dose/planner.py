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
(:func:`cell_irradiance_bound`), and get an exact column only if that bound lets them
enter. For ``pessimistic``, once no row is violated, a *search* proposes
better-placed stops from a lattice four times finer than ``eps_m`` over the whole
reachable region, scored by the duals of the binding rows (:meth:`_Floor.search`); they
are priced like the others, pass after pass, until a pass gains less than
``SEARCH_MIN_GAIN``. On the HRI Lab (room cells 0.025 m) that takes the plan from
40,715 s (lattice stops only) to 33,669 s. (``refine_levels`` adds half-spacing
neighbours of the stops in use instead: a local search, which misses a better place
away from the stops in use.)

Evaluating every 2.5 cm cell under the plan is the expensive step; it is certified in
bulk with coarse cells (``COARSE_M``) that nest the fine ones: a stop that wholly sees
every coarse piece of a square doses every fine cell inside it at least as much as the
dimmest of those pieces, so a square whose guaranteed dose already reaches the
threshold needs no fine evaluation.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import highspy
import numpy as np
import scipy.sparse
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning import interrupt
from planning.dose import grids, sight
from planning.dose.audit import area_parts
from planning.dose.lamp import LampModel
from planning.errors import GeometryError, InputError, PlanningError, RoomError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
#: a room or reachable region, as :func:`plan_dose` takes them
Region = shapely.Polygon | shapely.MultiPolygon
#: LP rows or columns, dense or sparse
_Matrix = FloatArray | scipy.sparse.csr_matrix | scipy.sparse.csc_matrix
Progress = Callable[[str, float], None]

METHODS = ("pessimistic", "lower-bound", "point", "naive", "bnb")

#: (stop, element) pairs evaluated per vectorized block (bounds temporary memory).
PAIR_BLOCK = 300_000
#: LP rows exceeding the dose by this share (and without dual weight) leave the LP.
DROP_SLACK = 0.02
#: Spacing of the coarse cells that certify most fine cells at once (m).
COARSE_M = 0.1
#: The search for better stops ends when a pass lowers the dwell by less than this share.
SEARCH_MIN_GAIN = 1e-3
#: Share of the dual weight the search scores against (its heaviest rows).
SEARCH_DUAL_SHARE = 0.95
#: Boundary-point nudge into its cell for lower-bound constraint points (m).
NUDGE_M = 1e-6


class SolverError(PlanningError):
    """HiGHS did not return an optimal solution; carries its ``status`` and ``message``."""

    def __init__(self, what: str, *, status: int | None = None, message: str = "") -> None:
        self.status = status
        self.message = message
        text = f"{what}: HiGHS status {status}: {message}" if status is not None else what
        super().__init__(" ".join(text.split()))


class InfeasibleError(SolverError):
    """The dose cannot be delivered: the LP is infeasible, or no room element can be dosed."""


class EmptyRoomError(PlanningError):
    """The room or the reachable region has no area, or holds no candidate stop."""


@dataclass(frozen=True)
class PlanSettings:
    """What to plan and how finely.

    ``eps_m``: stop lattice spacing; ``room_eps_m``: room-cell spacing; ``walls``: also
    dose the lowest wall points (pieces of ``room_eps_m``); ``lb_eps_m`` and
    ``lb_min_eps_m``: initial and finest stop-cell size of the lower bound;
    ``refine_levels``: times the stops in use get neighbours at half their spacing;
    ``search``: once the rows have converged, also look for better stops on a lattice
    of ``search_eps_m`` (default ``eps_m / 4``) over the whole reachable region, at most
    ``search_batch`` new candidates per pass (see :meth:`_Floor.search`);
    ``max_rounds``: constraint-generation rounds before giving up; ``rows_per_round``:
    rows added per round at most; ``violation_tol``: relative dose shortfall tolerated
    before a row counts as violated; ``bnb_gap``: relative gap at which branch and bound
    stops; ``bnb_max_triangles``: its budget of triangles evaluated;
    ``lb_time_budget_s``: the lower bound's wall time, checked each time its pricing
    converges (inside a round too): the best bound so far is returned, valid, with
    ``stats["stopped_at_time_budget"]`` set.

    ``max_cell_dwell_s`` (``pessimistic``; default None: no limit): a floor cell that no
    candidate stop alone could dose within this dwell is not a constraint of the plan:
    on a scan, a cell in a nook seen whole only from a few distant stops can otherwise
    force days of dwell by itself. Such cells are reported (``stats["costly_cells"]``,
    ``"costly_area_m2"``, ``"costly_parts"``) and are in the claim only where the plan
    doses them anyway. Only cells that bind the plan are tested (by LP duality the
    others cost nothing), each against its exact value from every candidate stop.

    ``position_error_m`` (``delta``): how far from its planned point the robot may really
    dwell (arrival tolerance plus localisation error). ``pessimistic`` and
    ``lower-bound`` plan each stop as the disc of that radius (see
    :func:`cell_irradiance`); 0 plans for a robot that stops exactly on the point. The
    other methods plan for exact stops (``DosePlan.stats["position_error_m"]`` says what
    a plan honours). It must stay below ``lamp.robot_radius_m``: the disc has to lie
    inside the room, which a stop in the reachable region guarantees only then.
    Candidate stops stay where they were (in the reachable region, the robot radius
    from walls) and the disc is not clipped: the bound is taken over the whole disc, a
    part of it the robot cannot enter included, so it holds wherever in the disc the
    robot really stops (clipping to the reachable region could only make it cheaper,
    never safer).
    """

    method: str = "pessimistic"
    eps_m: float = 0.2
    room_eps_m: float = 0.025
    lamp: LampModel = field(default_factory=LampModel)
    walls: bool = False
    lb_eps_m: float = 0.2
    lb_min_eps_m: float = 0.025
    max_rounds: int = 60
    rows_per_round: int = 3000
    violation_tol: float = 1e-9
    bnb_gap: float = 1e-3
    bnb_max_triangles: int = 50_000
    lb_time_budget_s: float = 600.0
    refine_levels: int = 0
    search: bool = True
    search_eps_m: float | None = None
    search_batch: int = 200
    seed: int = 0
    position_error_m: float = 0.0
    max_cell_dwell_s: float | None = None
    #: Cap on the memory one grid may take while it is built (MiB); None: a quarter of
    #: this machine's memory (:func:`grids.default_max_grid_bytes`). Checked before any
    #: grid is allocated (:func:`check_grids`); it does not change the plan.
    max_grid_mib: float | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method; choose one of {', '.join(METHODS)}", field="method", value=self.method)
        for name in ("eps_m", "room_eps_m", "lb_eps_m", "lb_min_eps_m", "violation_tol", "bnb_gap", "lb_time_budget_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError("must be a positive number", field=name, value=value)
        levels = self.refine_levels
        if not (isinstance(levels, int) and not isinstance(levels, bool) and 0 <= levels <= 6):
            raise InputError("must be an integer from 0 to 6", field="refine_levels", value=self.refine_levels)
        for name in ("max_rounds", "rows_per_round", "bnb_max_triangles", "search_batch"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise InputError("must be a positive integer", field=name, value=value)
        if not isinstance(self.search, bool):
            raise InputError("must be true or false", field="search", value=self.search)
        if self.search_eps_m is not None and not (
            isinstance(self.search_eps_m, (int, float)) and not isinstance(self.search_eps_m, bool)
            and math.isfinite(self.search_eps_m) and 0 < self.search_eps_m <= self.eps_m
        ):
            raise InputError(
                "must be a positive number no larger than eps_m, or None (eps_m / 4)", field="search_eps_m",
                value=self.search_eps_m
            )
        if self.lb_min_eps_m > self.lb_eps_m:
            raise InputError("must not exceed lb_eps_m", field="lb_min_eps_m", value=self.lb_min_eps_m)
        if not isinstance(self.lamp, LampModel):
            raise InputError("must be a LampModel", field="lamp", value=self.lamp)
        if not isinstance(self.walls, bool):
            raise InputError("must be true or false", field="walls", value=self.walls)
        cap = self.max_cell_dwell_s
        if cap is not None and not (
            isinstance(cap, (int, float)) and not isinstance(cap, bool) and math.isfinite(cap) and cap > 0
        ):
            raise InputError(
                "must be a positive number of seconds, or None (no limit)", field="max_cell_dwell_s", value=cap
            )
        mib = self.max_grid_mib
        if mib is not None and not (
            isinstance(mib, (int, float)) and not isinstance(mib, bool) and math.isfinite(mib) and mib > 0
        ):
            raise InputError("must be a positive number of MiB, or None (a quarter of the machine's memory)",
                             field="max_grid_mib", value=mib)
        delta = self.position_error_m
        if not (
            isinstance(delta, (int, float)) and not isinstance(delta, bool) and math.isfinite(delta)
            and 0 <= delta < self.lamp.robot_radius_m
        ):
            raise InputError(
                f"must be a number >= 0 and below the robot radius ({self.lamp.robot_radius_m:g} m)",
                field="position_error_m", value=delta,
            )

    @property
    def search_spacing_m(self) -> float | None:
        """Spacing of the lattice searched for better stops (None: no search)."""
        if not self.search:
            return None
        return float(self.search_eps_m or self.eps_m / 4)


@dataclass(frozen=True)
class DosePlan:
    """A plan (or, with ``is_bound``, a lower bound) and how it was obtained.

    ``claimed_coverage_pct``: share of the room floor the method guarantees (pessimistic),
    constrains (point, lower-bound) or certifies (bnb, naive). ``unseen``: room area no
    stop can dose (pessimistic: wholly see and outside its shadow).
    """

    method: str
    stops_xy: FloatArray
    dwell_s: FloatArray
    total_dwell_s: float
    claimed_coverage_pct: float
    unseen: BaseGeometry
    unseen_pct: float
    is_bound: bool
    lower_bound_s: float | None
    solve_s: float
    eps_m: float
    room_eps_m: float
    iterations: int
    stats: dict[str, Any]
    #: floor cells left out of the plan by ``max_cell_dwell_s`` and not dosed anyway
    left_out: BaseGeometry = field(default_factory=shapely.Polygon)


# --- the LP --------------------------------------------------------------------------


@dataclass(frozen=True)
class LPResult:
    t: FloatArray
    duals: FloatArray
    objective: float
    solve_s: float


def solve_cover_lp(a_rows: _Matrix, required: float = 1.0) -> LPResult:
    """Minimize ``sum t`` subject to ``a_rows @ t >= required``, ``t >= 0`` (HiGHS).

    Raises :class:`InfeasibleError` when HiGHS proves infeasibility and
    :class:`SolverError` on any other non-optimal status, both with HiGHS's message.
    """
    a = scipy.sparse.csr_matrix(a_rows, dtype=np.float64)
    n_rows, n_cols = a.shape
    if n_rows == 0 or n_cols == 0:
        raise InfeasibleError(f"cover LP with {n_rows} rows and {n_cols} columns")
    model = CoverLP()
    model.add_cols(scipy.sparse.csc_matrix((0, n_cols)))
    model.add_rows(scipy.sparse.csr_matrix(a / float(required)))  # scipy-stubs: a quotient of any sparse kind
    return model.solve()


def _swallow_highs_banner() -> None:
    """HiGHS (1.16) prints a copyright banner on stdout when a process makes its first
    solver object. Stdout belongs to the command (a cron job's mail, the console's
    screen), so that first object is made here, at import, before any other thread can
    write, with file descriptor 1 pointed at /dev/null."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        highspy.Highs()
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


_swallow_highs_banner()


def _highs_sparse(m: scipy.sparse.csr_matrix | scipy.sparse.csc_matrix) -> tuple[int, Any, Any, Any]:
    """``(nnz, starts, indices, values)`` of a compressed matrix, as HiGHS's addRows and
    addCols take them."""
    return m.nnz, m.indptr[:-1].astype(np.int32), m.indices.astype(np.int32), m.data.astype(np.float64)


class CoverLP:
    """The cover LP ``minimize sum t  s.t.  A t >= 1, t >= 0`` kept in one HiGHS instance
    while constraint and column generation change it, so that every re-solve starts from
    the last optimal basis (rows added: dual simplex; columns added: primal simplex).
    scipy's ``linprog`` drives the same solver but starts each solve from scratch: on the
    HRI Lab polygon with both grids at 0.2 m its 20-30 solves took 2-3 s, warm they take
    under 0.5 s.

    Rows and columns are kept in the order they were added; :meth:`solve` returns ``t`` in
    column order and the duals in row order.
    """

    def __init__(self) -> None:
        self.h = highspy.Highs()
        for name, value in (("output_flag", False), ("presolve", "off"), ("threads", 1)):
            self.h.setOptionValue(name, value)
        self.n_rows = 0
        self.n_cols = 0
        self.cold_restarts = 0
        # a solve can be stopped (SIGINT / SIGTERM): see _run and planning.interrupt
        self._cancel = False
        self.h.cbSimplexInterrupt.subscribe(self._interrupt_event)
        self.h.cbIpmInterrupt.subscribe(self._interrupt_event)

    def _interrupt_event(self, event: Any) -> None:
        if self._cancel:
            event.interrupt()

    def _run(self) -> None:
        """``Highs.run`` on a helper thread, so that a signal (or
        :func:`planning.interrupt.request_stop`) stops the solve within a fraction of a
        second instead of when it ends; see :func:`planning.interrupt.run_interruptible`."""
        self._cancel = False

        def cancel() -> None:
            self._cancel = True

        interrupt.run_interruptible(self.h.run, cancel, name="highs-solve")

    def add_rows(self, block: _Matrix) -> None:
        """Rows ``block`` (new rows x current columns), each ``>= 1``."""
        n = block.shape[0]
        if n == 0:
            return
        self.h.addRows(n, np.ones(n), np.full(n, highspy.kHighsInf), *_highs_sparse(scipy.sparse.csr_matrix(block)))
        self.n_rows += n

    def add_cols(self, block: _Matrix) -> None:
        """Columns ``block`` (current rows x new columns), cost 1, ``t >= 0``."""
        n = block.shape[1]
        if n == 0:
            return
        self.h.addCols(
            n, np.ones(n), np.zeros(n), np.full(n, highspy.kHighsInf), *_highs_sparse(scipy.sparse.csc_matrix(block))
        )
        self.n_cols += n

    def retire_cols(self, idx: IntArray) -> None:
        """Fix columns ``idx`` at zero. They keep their place (and the basis stays usable:
        HiGHS cannot warm-start after basic columns are deleted)."""
        if len(idx) == 0:
            return
        n = len(idx)
        self.h.changeColsBounds(n, np.asarray(idx, dtype=np.int32), np.zeros(n), np.zeros(n))

    def delete_rows(self, idx: IntArray) -> None:
        if len(idx) == 0:
            return
        self.h.deleteRows(len(idx), np.asarray(idx, dtype=np.int32))
        self.n_rows -= len(idx)

    def solve(self) -> LPResult:
        """Solve from the last basis. Raises :class:`InfeasibleError` when HiGHS proves
        infeasibility and :class:`SolverError` on any other non-optimal outcome."""
        if self.n_rows == 0 or self.n_cols == 0:
            raise InfeasibleError(f"cover LP with {self.n_rows} rows and {self.n_cols} columns")
        t0 = time.perf_counter()
        self._run()
        status = self.h.getModelStatus()
        if status not in (highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kInfeasible):
            # A basis HiGHS could not use (seen when basic columns had been deleted, which
            # retire_cols now avoids): once more from scratch before giving up.
            log.debug(
                "cover LP: HiGHS %s from the last basis; solving from scratch", self.h.modelStatusToString(status)
            )
            self.h.clearSolver()
            self._run()
            status = self.h.getModelStatus()
            self.cold_restarts += 1
        dt = time.perf_counter() - t0
        # sum t >= 0 bounds the objective, so "unbounded or infeasible" is infeasible
        if status in (highspy.HighsModelStatus.kInfeasible, highspy.HighsModelStatus.kUnboundedOrInfeasible):
            raise InfeasibleError("cover LP infeasible", status=int(status), message=self.h.modelStatusToString(status))
        if status != highspy.HighsModelStatus.kOptimal:
            raise SolverError("cover LP not solved", status=int(status), message=self.h.modelStatusToString(status))
        sol = self.h.getSolution()
        t = np.maximum(np.asarray(sol.col_value, dtype=np.float64), 0.0)
        duals = np.maximum(np.asarray(sol.row_dual, dtype=np.float64), 0.0)
        return LPResult(t=t, duals=duals, objective=float(self.h.getInfo().objective_function_value), solve_s=dt)


# --- irradiance blocks (vectorized over stop x element pairs) ------------------------


def cell_irradiance(
    views: sight.ViewSet, vi: IntArray, cells: grids.RoomCells, cidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Guaranteed floor irradiance (W/m^2) of cells ``cidx`` from views ``vi``: (S, C).

    With ``position_error_m = delta = 0``: the irradiance at the cell's farthest point if
    the whole cell is visible and outside the shadow disc, else 0.

    With ``delta > 0`` the stop is the disc ``D`` of radius ``delta`` around the view's
    origin ``o`` (the robot dwells somewhere in it), and the value is a lower bound on the
    irradiance at every point ``q`` of the cell from every lamp position ``p`` of ``D``:

    * distance: ``|p - q| <= |o - q| + delta <= dmax + delta`` (``dmax`` the farthest
      corner from ``o``), and the floor irradiance (inverse square with the lamp height,
      cosine incidence) falls with the distance, so ``E(dmax + delta)`` is at most the
      irradiance of every pair;
    * shadow: ``|p - q| >= dmin - delta``; the pair is counted only if
      ``dmin >= shadow_radius + delta``, so no pair is in the robot's shadow;
    * sight: only if every point of ``D`` sees every point of the cell, else 0: ``views``
      must then be the stops' disc views (:func:`sight.disc_views`, built for the same
      ``delta``), in which a cell is wholly visible exactly when the whole disc sees it.

    Each factor is bounded separately at its worst over ``D x C``, so the product is
    never above the true minimum over the pairs (the tests check it against dense
    sampling of disc and cell). ``delta = 0`` gives the point value exactly.
    """
    vi = np.asarray(vi, dtype=np.int64)
    cidx = np.asarray(cidx, dtype=np.int64)
    out = np.zeros((len(vi), len(cidx)))
    delta = _check_disc(views, position_error_m)
    rs = lamp.shadow_radius_m + delta
    full = cidx < cells.n_full
    fpos = np.flatnonzero(full)
    ppos = np.flatnonzero(~full)
    if fpos.size:
        fc = cidx[fpos]
        uniq, inv = np.unique(cells.full_corners[fc], return_inverse=True)
        inv = inv.reshape(-1, 4)
        lxy = cells.lattice_xy[uniq]
        centre = cells.centre_xy[fc]
        half = 0.5 * cells.spacing_m
        step = max(1, PAIR_BLOCK // (4 * max(len(uniq), len(fc))))
        for s0 in range(0, len(vi), step):
            vv = vi[s0 : s0 + step]
            ox = views.origin_xy[vv, 0][:, None]
            oy = views.origin_xy[vv, 1][:, None]
            bx = np.maximum(np.abs(ox - centre[None, :, 0]) - half, 0.0)
            by = np.maximum(np.abs(oy - centre[None, :, 1]) - half, 0.0)
            dmin = np.hypot(bx, by)
            ok, dmax = sight.lattice_cells_visible(views, vv, lxy, inv)
            ok &= dmin >= rs
            si, ci = np.nonzero(ok)
            out[s0 + si, fpos[ci]] = lamp.floor_irradiance_w_m2(dmax[si, ci] + delta)
    if ppos.size:
        verts, nv = cells.vertices(cidx[ppos])
        _generic_cell_block(
            views, vi, verts, nv, cells.centre_xy[cidx[ppos]], lamp, out, ppos, _floor_far, delta=delta
        )
    return out


def cell_irradiance_bound(
    views: sight.ViewSet, vi: IntArray, cells: grids.RoomCells, cidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """An upper bound on :func:`cell_irradiance` (W/m^2), (S, C), without its whole-cell
    sight test, for pricing: column generation computes exact columns only for stops whose
    bounded reduced cost is negative.

    Zero unless the cell's inner point (``centre_xy``, inside the convex cell) is visible,
    leniently: a wholly visible cell has a visible inner point. Full squares: the exact
    value otherwise (farthest corner, shadow by the nearest point). Pieces: the irradiance
    at the inner point, if it is outside the shadow disc (the farthest point of a convex
    cell is no nearer than any of its points, and its nearest point no farther). With a
    position error ``delta`` the same bounds with ``delta`` added to the distance and to
    the shadow radius, as in :func:`cell_irradiance`, whose robust value they bound.
    """
    vi = np.asarray(vi, dtype=np.int64)
    cidx = np.asarray(cidx, dtype=np.int64)
    out = np.zeros((len(vi), len(cidx)))
    if len(vi) == 0 or len(cidx) == 0:
        return out
    delta = float(position_error_m)  # plain or disc views: what a disc sees, its centre sees
    rs = lamp.shadow_radius_m + delta
    piece = cidx >= cells.n_full
    inner = cells.centre_xy[cidx]
    half = np.where(piece, 0.0, 0.5 * cells.spacing_m)[None, :]
    step = max(1, PAIR_BLOCK // len(cidx))
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        ox = views.origin_xy[vv, 0][:, None]
        oy = views.origin_xy[vv, 1][:, None]
        ax = np.abs(inner[None, :, 0] - ox)
        ay = np.abs(inner[None, :, 1] - oy)
        dmin = np.hypot(np.maximum(ax - half, 0.0), np.maximum(ay - half, 0.0))
        dfar = np.hypot(ax + half, ay + half)
        seen = sight.points_visible(views, vv[:, None], inner[None, :, 0], inner[None, :, 1], strict=False)
        ok = seen & (dmin >= rs)
        out[s0 : s0 + len(vv)] = np.where(ok, lamp.floor_irradiance_w_m2(dfar + delta), 0.0)
    return out


def _check_disc(views: sight.ViewSet, position_error_m: float) -> float:
    """The position error, checked against what ``views`` were built for: sight from a
    disc needs the disc views (a plain view would claim sight the disc does not have)."""
    delta = float(position_error_m)
    if views.disc_radius_m != delta:
        raise ValueError(
            f"views were built for a disc of {views.disc_radius_m:g} m, not the position error {delta:g} m "
            "(use sight.disc_views)"
        )
    return delta


def _floor_far(
    lamp: LampModel, ox: FloatArray, oy: FloatArray, far_xy: FloatArray, far_d: FloatArray, pos: IntArray, delta: float
) -> FloatArray:
    return lamp.floor_irradiance_w_m2(far_d + delta)


def _generic_cell_block(
    views: sight.ViewSet,
    vi: IntArray,
    verts: FloatArray,
    nv: IntArray,
    inner_xy: FloatArray,
    lamp: LampModel,
    out: FloatArray,
    cols: IntArray,
    value: Callable[..., FloatArray],
    *,
    delta: float = 0.0,
) -> None:
    """Fill ``out[:, cols]`` with ``value(...)`` for wholly visible, unshadowed pairs.

    ``inner_xy``: a point of each cell; a cell whose point is hidden is not wholly visible.
    With a position error ``delta``: unshadowed and wholly visible from the whole disc of
    radius ``delta`` (see :func:`cell_irradiance`); ``value`` gets ``delta`` to bound its
    distance and incidence.
    """
    n = len(nv)
    step = max(1, PAIR_BLOCK // max(1, n))
    k = verts.shape[1]
    rs = lamp.shadow_radius_m + delta
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        seen = sight.points_visible(views, vv[:, None], inner_xy[None, :, 0], inner_xy[None, :, 1]).ravel()
        pair = np.flatnonzero(seen)
        pv = vv[pair // n]
        pc = pair % n
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        # Shadow: cheap accept when the inner point is far enough, exact distance otherwise.
        d_in = np.hypot(inner_xy[pc, 0] - ox, inner_xy[pc, 1] - oy)
        rad = np.sqrt(((verts[pc] - inner_xy[pc][:, None, :]) ** 2).sum(axis=2).max(axis=1))
        near = d_in - rad < rs
        okd = ~near
        if np.any(near):
            nn = np.flatnonzero(near)
            dmin, _ = sight.polygon_distances(ox[nn], oy[nn], verts[pc[nn]], nv[pc[nn]])
            okd[nn] = dmin >= rs
        cand = np.flatnonzero(okd)
        if cand.size == 0:
            continue
        vis = sight.cells_visible(views, pv[cand], verts[pc[cand]], nv[pc[cand]])
        good = cand[vis]
        if good.size == 0:
            continue
        # farthest vertex of each pair
        rel = verts[pc[good]] - np.stack([ox[good], oy[good]], axis=1)[:, None, :]
        d2 = np.where(np.arange(k)[None, :] < nv[pc[good]][:, None], (rel * rel).sum(axis=2), -1.0)
        j = d2.argmax(axis=1)
        far_xy = verts[pc[good], j]
        val = value(lamp, ox[good], oy[good], far_xy, np.sqrt(d2[np.arange(len(good)), j]), pc[good], delta)
        out[s0 + pair[good] // n, cols[pc[good]]] = val


def wall_irradiance(
    views: sight.ViewSet, vi: IntArray, walls: grids.WallPieces, widx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Guaranteed irradiance of the lowest wall point over wall pieces ``widx``: (S, W).

    Along a straight piece the lamp's distance to the wall's plane is constant, so the
    irradiance is least at the farthest end; the whole piece must be visible. With a
    position error ``delta`` (see :func:`robust_wall_irradiance_w_m2`): from the whole
    disc, distance plus ``delta`` and distance to the wall's plane minus ``delta``.
    """
    vi = np.asarray(vi, dtype=np.int64)
    widx = np.asarray(widx, dtype=np.int64)
    out = np.zeros((len(vi), len(widx)))
    verts, nv = walls.vertices(widx)
    normals = walls.normal_xy[widx]

    def value(
        lamp_: LampModel, ox: FloatArray, oy: FloatArray, far_xy: FloatArray, far_d: FloatArray, pos: IntArray,
        delta: float,
    ) -> FloatArray:
        return robust_wall_irradiance_w_m2(
            lamp_, ox - far_xy[:, 0], oy - far_xy[:, 1], normals[pos, 0], normals[pos, 1], delta
        )

    mid = 0.5 * (walls.a_xy[widx] + walls.b_xy[widx])
    _generic_cell_block(
        views, vi, verts, nv, mid, lamp, out, np.arange(len(widx)), value, delta=_check_disc(views, position_error_m)
    )
    return out


def robust_wall_irradiance_w_m2(
    lamp: LampModel, dx_m: FloatArray, dy_m: FloatArray, normal_x: FloatArray, normal_y: FloatArray, delta_m: float
) -> FloatArray:
    """A lower bound on the wall irradiance of :meth:`LampModel.wall_irradiance_w_m2` over
    every lamp position within ``delta_m`` of the given one (``(dx, dy)`` from the wall
    point to the lamp): ``E = P (n . v) / (4 pi (|v|^2 + h^2)^1.5)`` with the numerator
    at its least (``n . v - delta``) and the denominator at its largest (``|v| + delta``);
    zero where some position is inside the shadow radius or behind the wall. Equal to
    the point value at ``delta_m = 0``."""
    if delta_m <= 0:
        return lamp.wall_irradiance_w_m2(dx_m, dy_m, normal_x, normal_y)
    dx = np.asarray(dx_m, dtype=np.float64)
    dy = np.asarray(dy_m, dtype=np.float64)
    d = np.hypot(dx, dy)
    h = lamp.height_m
    r2 = (d + delta_m) ** 2 + h * h
    num = np.clip(np.asarray(normal_x) * dx + np.asarray(normal_y) * dy - delta_m, 0.0, None)
    e = lamp.power_w * num / (4.0 * math.pi * r2 * np.sqrt(r2))
    return np.where(d - delta_m < lamp.shadow_radius_m, 0.0, e)


def point_irradiance(
    views: sight.ViewSet, vi: IntArray, pts: FloatArray, lamp: LampModel, *, ray: bool = False
) -> FloatArray:
    """Floor irradiance at points ``pts`` (P, 2) from views ``vi``: (S, P), strict sight."""
    vi = np.asarray(vi, dtype=np.int64)
    out = np.zeros((len(vi), len(pts)))
    step = max(1, PAIR_BLOCK // max(1, len(pts)))
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        ox = views.origin_xy[vv, 0][:, None]
        oy = views.origin_xy[vv, 1][:, None]
        d = np.hypot(pts[None, :, 0] - ox, pts[None, :, 1] - oy)
        vis = sight.points_visible(views, vv[:, None], pts[None, :, 0], pts[None, :, 1], ray=ray)
        out[s0 : s0 + len(vv)] = np.where(vis, lamp.floor_irradiance_w_m2(d), 0.0)
    return out


def region_irradiance(
    views: sight.ViewSet, vi: IntArray, regions: grids.StopCells, gidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Optimistic irradiance at viewpoints ``vi`` (room points) from stop cells ``gidx``: (R, G).

    The best any stop in the cell could do: irradiance at the cell's nearest distance (but
    not inside the shadow radius) if some point of the cell sees the room point and some
    point of the cell is outside the shadow disc.

    With a position error ``delta`` the best any *robust* stop ``u`` of the cell could do:
    its guaranteed value is at most the irradiance from the point of its disc farthest
    from the room point, ``E(|u - v| + delta)``, and zero unless ``|u - v| >= shadow +
    delta``; over the cell that is at most ``E(max(dmin, shadow + delta) + delta)``, and
    zero when ``dmax < shadow + delta``. Sight: a robust stop's whole disc sees the room
    point, so for every offset ``e`` of length ``delta`` the point ``u + e`` of the cell
    shifted by ``e`` sees it; the cell counts only if, for each of eight such offsets
    (and for ``e = 0``), some point of the shifted cell sees the point (necessary, so
    never denying what a robust stop has). So every robust plan is feasible for the lower
    bound's LP at the same ``delta``.
    """
    vi = np.asarray(vi, dtype=np.int64)
    gidx = np.asarray(gidx, dtype=np.int64)
    out = np.zeros((len(vi), len(gidx)))
    n = len(gidx)
    if n == 0:
        return out
    verts, nv = regions.verts[gidx], regions.nv[gidx]
    delta = float(position_error_m)
    rs = lamp.shadow_radius_m + delta
    step = max(1, PAIR_BLOCK // n)
    for r0 in range(0, len(vi), step):
        vv = vi[r0 : r0 + step]
        pv = np.repeat(vv, n)
        pc = np.tile(np.arange(n), len(vv))
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        dmin, dmax = sight.polygon_distances(ox, oy, verts[pc], nv[pc])
        cand = np.flatnonzero(dmax >= rs)
        if cand.size == 0:
            continue
        seen = sight.regions_seen(views, pv[cand], verts[pc[cand]], nv[pc[cand]])
        if delta > 0:
            for e in _DISC_OFFSETS * delta:
                idx = np.flatnonzero(seen)
                if idx.size == 0:
                    break
                c = cand[idx]
                seen[idx] = sight.regions_seen(views, pv[c], verts[pc[c]] + e, nv[pc[c]])
        good = cand[seen]
        out[r0 + good // n, pc[good]] = lamp.floor_irradiance_w_m2(np.maximum(dmin[good], rs) + delta)
    return out


#: Unit offsets (eight directions) a robust stop's disc reaches, for the lower bound's sight.
_DISC_OFFSETS = np.stack(
    [np.cos(np.arange(8) * math.pi / 4), np.sin(np.arange(8) * math.pi / 4)], axis=1
)


# --- shared machinery ----------------------------------------------------------------


@dataclass
class _Rows:
    """The constrained elements of a floor (and optionally wall) LP and their irradiance."""

    n_rows: int
    block: Callable[[IntArray, IntArray], FloatArray]  # (stops, rows) -> (S, R)
    area_m2: FloatArray  # area per row (0 for walls)
    plan_ratio: Callable[[FloatArray, IntArray, float], FloatArray] | None = None
    #: (stops, rows) -> (S, R), entrywise at least ``block`` and cheaper (default: ``block``)
    bound: Callable[[IntArray, IntArray], FloatArray] | None = None
    cols: dict[int, FloatArray] = field(default_factory=dict)

    def upper(self, stop_idx: IntArray, row_idx: IntArray) -> FloatArray:
        return (self.bound or self.block)(stop_idx, row_idx)

    def doses(self, stop_idx: IntArray, row_idx: IntArray) -> BoolArray:
        """Which stops dose which rows at all (``block > 0``)."""
        return self.block(stop_idx, row_idx) > 0

    def dose_ratio(self, t: FloatArray, cand: IntArray, tol: float) -> FloatArray:
        """Dose / r of rows ``cand`` under dwell ``t`` (per-stop columns, cached)."""
        if self.plan_ratio is not None:
            return self.plan_ratio(t, cand, tol)
        dose = np.zeros(self.n_rows)
        for u in np.flatnonzero(t > 0):  # loop over stops, vectorized over rows
            col = self.cols.get(int(u))
            if col is None:
                col = np.zeros(self.n_rows)
                col[cand] = self.block(np.array([u]), cand)[0]
                self.cols[int(u)] = col
            dose += t[u] * col
        return dose

    def columns(self) -> int:
        return len(self.cols)


def _notify(progress: Progress | None, stage: str, fraction: float) -> None:
    if progress is not None:
        progress(stage, float(min(max(fraction, 0.0), 1.0)))


def _doseable(
    rows: _Rows, n_stops: int, rng: np.random.Generator, progress: Progress | None
) -> tuple[BoolArray, IntArray]:
    """Rows that at least one stop doses (E > 0), and for each such row a *witness*: a
    stop that doses it (-1 for the others). Stops in random order, batches growing as
    fewer rows remain undecided."""
    open_rows = np.arange(rows.n_rows)
    witness = np.full(rows.n_rows, -1, dtype=np.int64)
    order = rng.permutation(n_stops)
    pos = 0
    while open_rows.size and pos < n_stops:
        batch = int(min(n_stops - pos, max(1, PAIR_BLOCK // max(1, open_rows.size))))
        stops = order[pos : pos + batch]
        # exact entries only for stops whose upper bound doses some open row
        maybe = rows.upper(stops, open_rows) > 0
        some = np.flatnonzero(maybe.any(axis=1))
        hit = np.zeros_like(maybe)
        if some.size:
            hit[some] = rows.doses(stops[some], open_rows)
        pos += batch
        got = hit.any(axis=0)
        witness[open_rows[got]] = stops[hit[:, got].argmax(axis=0)]
        open_rows = open_rows[~got]
        _notify(progress, "doseable", pos / n_stops)
    return witness >= 0, witness


def _initial_rows(cells: grids.RoomCells, doseable: BoolArray, n_rows: int, room: BaseGeometry) -> IntArray:
    """A coarse subgrid (about 0.8 m) of the cells, the pieces at room vertices, every
    tenth wall piece."""
    k = max(1, int(round(0.8 / cells.spacing_m)))
    ij = np.concatenate([cells.full_ij, cells.piece_ij])
    sub = (ij[:, 0] % k == 0) & (ij[:, 1] % k == 0)
    coords = shapely.get_coordinates(room)
    x0, y0 = cells.lattice_origin_xy
    corner_ij = np.floor((coords - np.array([x0, y0])) / cells.spacing_m).astype(np.int64)
    code = corner_ij[:, 0] * 1_000_003 + corner_ij[:, 1]
    pcode = cells.piece_ij[:, 0] * 1_000_003 + cells.piece_ij[:, 1]
    at_corner = np.isin(pcode, code)
    sel = np.zeros(n_rows, dtype=bool)
    sel[: cells.n_cells] = sub
    sel[cells.n_full : cells.n_cells] |= at_corner
    sel[cells.n_cells :: 10] = True
    return np.flatnonzero(sel & doseable)


@dataclass
class _GenResult:
    t: FloatArray
    dose_ratio: FloatArray  # per row (dose / r) under the final plan
    rounds: int
    rows_used: int
    lp_s: float
    eval_s: float
    lp_objective: float
    rows_s: float
    lp_solves: int
    columns_evaluated: int
    lp_rows: IntArray  # rows in the final LP, in order
    duals: FloatArray  # their duals (seconds of dwell per unit of required dose)
    exact_pairs: int = 0  # (stop, row) entries computed exactly for the LP
    cold_restarts: int = 0  # re-solves HiGHS had to start from scratch
    search_s: float = 0.0  # time spent proposing stops from the search lattice
    search_passes: int = 0


def _generate(
    rows: _Rows,
    stops: _Floor,
    doseable: BoolArray,
    witness: IntArray,
    start: IntArray,
    settings: PlanSettings,
    progress: Progress | None,
    stage: str,
    *,
    refine: bool,
    search: bool = False,
) -> _GenResult:
    """Constraint generation over the doseable rows (see the module docstring).

    Inside each round, column generation: the LP holds only the stops priced in so far;
    a stop enters when its reduced cost ``1 - y . A[:, u]`` is negative under the duals
    ``y``. Pricing is done first with cheap upper bounds of the entries (``rows.upper``:
    ``y >= 0``, so a stop whose bounded reduced cost is not negative cannot enter); only
    stops that pass get exact columns. Every new row starts covered by its witness stop,
    so each LP is feasible. With ``refine``, once no stop prices in, the stops the plan
    uses get candidate neighbours on a lattice of half their spacing (down to
    ``eps_m / 2**refine_levels``), which are priced in the same way.
    """
    tol = 1e-9
    in_lp = np.zeros(rows.n_rows, dtype=bool)
    lp_rows = np.zeros(0, dtype=np.int64)
    # Pricing matrix, (LP rows, every stop): stop s's entries are exact in its first
    # ex_len[s] rows and upper bounds below (rows are appended, so the exact part is a
    # prefix). Every entry bounds the exact one from above, so a stop whose reduced cost
    # under it is not negative cannot enter; the LP's own columns are exact throughout.
    a_pr = np.zeros((0, stops.n_stops))
    ex_len = np.zeros(stops.n_stops, dtype=np.int64)
    col_in = np.zeros(stops.n_stops, dtype=bool)
    cand = np.flatnonzero(doseable)
    new = np.asarray(start, dtype=np.int64)
    lp_s = eval_s = rows_s = search_s = 0.0
    solves = exact_pairs = search_passes = 0
    model = CoverLP()
    lp_cols = np.zeros(0, dtype=np.int64)  # the model's columns (stops), in its order
    # The search lattice is consulted once the rows have converged, pass after pass,
    # until a pass gains less than SEARCH_MIN_GAIN of the dwell or rows must be added.
    searching = search_over = False
    search_ref: float | None = None  # the LP objective when the last pass started
    before_search: _GenResult | None = None

    def exact(cols: IntArray) -> None:
        """Make the columns ``cols`` exact in every LP row."""
        nonlocal rows_s, exact_pairs
        n_lp = len(lp_rows)
        cols = cols[ex_len[cols] < n_lp]
        if cols.size == 0:
            return
        t1 = time.perf_counter()
        for k in np.unique(ex_len[cols]):  # one block per exact-prefix length (one per round)
            part = cols[ex_len[cols] == k]
            a_pr[k:, part] = rows.block(part, lp_rows[k:]).T
            exact_pairs += part.size * (n_lp - int(k))
        ex_len[cols] = n_lp
        rows_s += time.perf_counter() - t1

    def grow(born: IntArray) -> None:
        """New candidate stops ``born`` (the last ones): bounds in every LP row."""
        nonlocal a_pr, ex_len, col_in, rows_s
        t1 = time.perf_counter()
        a_pr = np.hstack([a_pr, rows.upper(born, lp_rows).T])
        rows_s += time.perf_counter() - t1
        ex_len = np.concatenate([ex_len, np.zeros(born.size, dtype=np.int64)])
        col_in = np.concatenate([col_in, np.zeros(born.size, dtype=bool)])

    def entering(lp: LPResult) -> IntArray:
        """Stops outside the LP with a negative exact reduced cost (exact columns are
        computed for the most promising first, as many as needed)."""
        red_pr = 1.0 - lp.duals @ a_pr
        maybe = np.flatnonzero((red_pr < -tol) & ~col_in)
        maybe = maybe[np.argsort(red_pr[maybe], kind="stable")]
        batch = max(100, stops.n_stops // 5)
        for b0 in range(0, maybe.size, batch):
            part = maybe[b0 : b0 + batch]
            exact(part)
            red = 1.0 - lp.duals @ a_pr[:, part]
            enter = part[red < -tol]
            if enter.size:
                return enter
        return np.zeros(0, dtype=np.int64)

    rnd = 0
    # The round that starts the search adds no row: it does not count against max_rounds.
    while rnd < settings.max_rounds + int(searching or search_over):
        rnd += 1
        if searching and new.size:
            # New rows change the duals the search's gains were measured against: the
            # search is over (it ran on the rows that first converged).
            searching, search_over = False, True
        t1 = time.perf_counter()
        block = rows.upper(np.arange(stops.n_stops), new).T  # (new rows, all stops), per unit dose
        if lp_cols.size:  # the LP's columns stay exact
            block[:, lp_cols] = rows.block(lp_cols, new).T
            exact_pairs += lp_cols.size * new.size
        rows_s += time.perf_counter() - t1
        a_pr = np.vstack([a_pr, block])
        lp_rows = np.concatenate([lp_rows, new])
        in_lp[new] = True
        ex_len[lp_cols] = len(lp_rows)
        model.add_rows(block[:, lp_cols])
        # every row can be met: rows no stop of the LP doses get their witness
        open_rows = ~(block[:, col_in] > 0).any(axis=1)
        enter = np.unique(witness[new[open_rows]])
        exact(enter)
        while True:
            col_in[enter] = True
            model.add_cols(a_pr[:, enter])
            lp_cols = np.concatenate([lp_cols, enter])
            sel = lp_cols
            lp = model.solve()
            solves += 1
            lp_s += lp.solve_s
            enter = entering(lp)
            if enter.size == 0 and searching:
                if search_ref is not None and search_ref - lp.objective < SEARCH_MIN_GAIN * search_ref:
                    searching, search_over = False, True
                else:
                    search_ref = lp.objective
                    t1 = time.perf_counter()
                    born = stops.search(lp_rows, lp.duals, settings.search_batch)
                    search_s += time.perf_counter() - t1
                    search_passes += 1
                    if born.size:
                        grow(born)
                        enter = entering(lp)
            if enter.size == 0 and refine:
                t_sel = np.zeros(stops.n_stops)
                t_sel[sel] = lp.t
                born = stops.refine(np.flatnonzero(t_sel > 0))
                if born.size:
                    grow(born)
                    enter = entering(lp)
            if enter.size == 0:
                break
        t = np.zeros(stops.n_stops)
        t[sel] = lp.t
        active = np.flatnonzero(t > 0)
        t1 = time.perf_counter()
        dose = rows.dose_ratio(t, cand, settings.violation_tol)
        eval_s += time.perf_counter() - t1
        short = cand[dose[cand] < 1.0 - settings.violation_tol]
        short = short[~in_lp[short]]
        log.info(
            "%s round %d: %d rows, %d/%d stops priced in (%d exact), %d used, %.1f s dwell, %d rows short",
            stage, rnd, int(in_lp.sum()), int(col_in.sum()), stops.n_stops, int(np.sum(ex_len == len(lp_rows))),
            len(active), lp.objective, len(short),
        )
        _notify(progress, stage, 1.0 - len(short) / max(1, len(cand)))
        if short.size == 0:
            result = _GenResult(
                t, dose, rnd, len(lp_rows), lp_s, eval_s, lp.objective, rows_s, solves, rows.columns(),
                lp_rows, lp.duals, exact_pairs, model.cold_restarts, search_s, search_passes,
            )
            if not search or searching or search_over:
                return result
            # The duals now point at the rows that really bind: look for better stops.
            # This plan meets every row; it is kept in case the rounds run out.
            before_search = result
            searching = True
            new = np.zeros(0, dtype=np.int64)
            continue
        order = np.argsort(dose[short], kind="stable")
        new = short[order[: settings.rows_per_round]]
        # Keep the LP small: rows met with a margin and without dual weight leave it (they
        # are still checked every round and come back if ever violated).
        slack = a_pr[:, sel] @ lp.t
        drop = (slack > 1.0 + DROP_SLACK) & (lp.duals <= 0)
        if np.any(drop):
            in_lp[lp_rows[drop]] = False
            model.delete_rows(np.flatnonzero(drop))
            kept_before = np.concatenate([[0], np.cumsum(~drop)])
            ex_len = kept_before[ex_len]  # exact prefixes lose their dropped rows
            a_pr, lp_rows = a_pr[~drop], lp_rows[~drop]
    if before_search is not None:
        log.warning(
            "%s: the rows added after the search did not converge in max_rounds = %d rounds; "
            "keeping the plan from before the search (%.1f s)",
            stage, settings.max_rounds, before_search.lp_objective,
        )
        return dataclasses.replace(before_search, search_s=search_s, search_passes=search_passes)
    raise SolverError(
        f"{stage}: constraint generation did not converge in max_rounds = {settings.max_rounds} rounds"
    )


def _greedy_cover(blk: FloatArray, chosen: BoolArray) -> IntArray:
    """Columns that, with ``chosen``, give every row of ``blk`` a positive entry (greedy)."""
    pos = blk > 0
    open_rows = ~pos[:, chosen].any(axis=1) & pos.any(axis=1)
    picked: list[int] = []
    while np.any(open_rows):
        j = int(pos[open_rows].sum(axis=0).argmax())
        picked.append(j)
        open_rows &= ~pos[:, j]
    return np.array(picked, dtype=np.int64)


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


@dataclass
class _Floor:
    room: shapely.Polygon | shapely.MultiPolygon
    boundary: sight.Boundary
    cells: grids.RoomCells
    walls: grids.WallPieces | None
    stops: FloatArray
    views: sight.ViewSet
    lamp: LampModel
    grid_s: float
    views_s: float
    reachable: Region
    spacing_m: FloatArray  # lattice spacing each stop was created at
    refine_levels: int
    refined: BoolArray  # stop already has its children
    known: set[tuple[int, int]]  # stop positions (in units of the finest spacing)
    coarse: grids.RoomCells | None = None  # nesting coarser cells, to certify fine ones
    coarse_square: IntArray | None = None  # coarse square of each coarse cell
    fine_square: IntArray | None = None  # coarse square of each fine cell
    n_squares: int = 0
    coarse_cols: dict[int, FloatArray] = field(default_factory=dict)
    fine_cols: dict[int, FloatArray] = field(default_factory=dict)
    search_m: float | None = None  # spacing of the search lattice (None: no search)
    search_xy: FloatArray | None = None  # its points not yet made candidates (built lazily)
    row_views: sight.ViewSet | None = None  # views from room cells' inner points
    row_view: IntArray | None = None  # each row's view in row_views (-1: none yet)
    n_searched: int = 0  # candidate stops the search added
    n_lattice: int = 0  # the first candidates: the eps_m lattice
    delta_m: float = 0.0  # position error: each stop is the disc of this radius
    n_too_close: int = 0  # candidates left out: their disc would not fit in the room
    dviews: sight.ViewSet | None = None  # what each stop's whole disc sees, built on demand
    dview_of: IntArray | None = None  # each stop's view in dviews (-1: not built yet)
    reflex_xy: FloatArray | None = None  # the room's reflex vertices (for the disc views)
    dviews_s: float = 0.0  # time spent building disc views

    def sight_views(self, stop_idx: IntArray) -> tuple[sight.ViewSet, IntArray]:
        """The views the guaranteed dose of stops ``stop_idx`` is computed with, and their
        indices: at delta 0 the stops' views; else their disc views, built the first time
        a stop's exact dose is needed (pricing bounds use the plain views: what the whole
        disc sees, the centre sees too, so they stay upper bounds)."""
        stop_idx = np.asarray(stop_idx, dtype=np.int64)
        if self.delta_m <= 0:
            return self.views, stop_idx
        if self.reflex_xy is None:
            raise RuntimeError("disc views need the reflex vertices (set with delta_m > 0)")
        if self.dview_of is None or len(self.dview_of) < self.n_stops:
            have = np.zeros(0, dtype=np.int64) if self.dview_of is None else self.dview_of
            self.dview_of = np.concatenate([have, np.full(self.n_stops - len(have), -1, dtype=np.int64)])
        missing = np.unique(stop_idx[self.dview_of[stop_idx] < 0])
        if missing.size:
            t0 = time.perf_counter()
            new = sight.disc_views(self.views, self.delta_m, self.reflex_xy, which=missing)
            base = 0 if self.dviews is None else self.dviews.n_views
            self.dviews = new if self.dviews is None else self.dviews.concat(new)
            self.dview_of[missing] = base + np.arange(missing.size)
            self.dviews_s += time.perf_counter() - t0
        if self.dviews is None:
            raise RuntimeError("no disc views after building them")
        return self.dviews, self.dview_of[stop_idx]

    @property
    def n_stops(self) -> int:
        return len(self.stops)

    def _key(self, xy: FloatArray) -> list[tuple[int, int]]:
        quantum = float(self.spacing_m.max()) / 2**self.refine_levels
        if self.search_m is not None:
            quantum = min(quantum, self.search_m)
        q = np.round(xy / (quantum / 2)).astype(np.int64)
        return [(int(a), int(b)) for a, b in q]

    def refine(self, active: IntArray) -> IntArray:
        """Add the half-spacing lattice neighbours of the ``active`` stops (in the reachable
        region, not yet candidates); returns their indices."""
        base = float(self.spacing_m.max())
        todo = active[~self.refined[active] & (self.spacing_m[active] > base / 2**self.refine_levels * 1.5)]
        self.refined[todo] = True
        if todo.size == 0:
            return np.zeros(0, dtype=np.int64)
        h = self.spacing_m[todo] / 2
        offs = np.array([[-1, -1], [0, -1], [1, -1], [-1, 0], [1, 0], [-1, 1], [0, 1], [1, 1]], dtype=float)
        xy = (self.stops[todo][:, None, :] + offs[None] * h[:, None, None]).reshape(-1, 2)
        hh = np.repeat(h, 8)
        inside = shapely.intersects_xy(self.reachable, xy[:, 0], xy[:, 1])
        xy, hh = xy[inside], hh[inside]
        keys = self._key(xy)
        fresh: list[int] = []
        for i, k in enumerate(keys):  # loop over new candidates (not pairs): dedupe
            if k not in self.known:
                self.known.add(k)
                fresh.append(i)
        if not fresh:
            return np.zeros(0, dtype=np.int64)
        return self._add_stops(xy[fresh], hh[fresh], refined=False)

    def _add_stops(self, xy: FloatArray, spacing_m: FloatArray, *, refined: bool) -> IntArray:
        fit = disc_fits(self.room, xy, self.delta_m)
        if not np.all(fit):
            self.n_too_close += int((~fit).sum())
            xy, spacing_m = xy[fit], spacing_m[fit]
            if len(xy) == 0:
                return np.zeros(0, dtype=np.int64)
        first = self.n_stops
        self.stops = np.concatenate([self.stops, xy])
        self.spacing_m = np.concatenate([self.spacing_m, spacing_m])
        self.refined = np.concatenate([self.refined, np.full(len(xy), refined)])
        self.views = self.views.concat(sight.build_views(self.boundary, xy))
        return np.arange(first, self.n_stops, dtype=np.int64)

    def search(self, lp_rows: IntArray, duals: FloatArray, batch: int) -> IntArray:
        """New candidate stops from the search lattice (spacing ``search_m`` over the whole
        reachable region): the ``batch`` points of best dual-weighted dose, among those
        that promise a negative reduced cost; returns their indices.

        Refinement only looks next to the stops in use; a better place can lie anywhere
        (a cell in a corner may be seen whole only through a narrow gap). Scoring every
        search point against every LP row would cost as much as the LP's columns
        themselves, but the reduced cost ``1 - y . A[:, u]`` only involves the rows with
        a positive dual, a few hundred. Sight is taken from those rows' inner points
        (views cached per row), dose as at the inner point: a cheap estimate that only
        proposes stops; each one proposed is priced exactly like any other candidate.
        """
        if self.search_m is None:
            return np.zeros(0, dtype=np.int64)
        if self.search_xy is None:
            pool = grids.stop_points(self.reachable, self.search_m)
            keep = np.array([k not in self.known for k in self._key(pool)], dtype=bool)  # loop over points: dedupe
            self.search_xy = pool[keep]
            self.row_view = np.full(self.n_rows, -1, dtype=np.int64)
        if self.row_view is None:
            raise RuntimeError("no row views after making the search pool")
        support = duals > 1e-12
        rows, y = lp_rows[support], duals[support]
        if rows.size == 0 or len(self.search_xy) == 0:
            return np.zeros(0, dtype=np.int64)
        # The duals are concentrated: score against the heaviest rows that hold
        # SEARCH_DUAL_SHARE of their sum (the estimate only proposes; pricing decides).
        order = np.argsort(-y, kind="stable")
        n_top = int(np.searchsorted(np.cumsum(y[order]), SEARCH_DUAL_SHARE * y.sum())) + 1
        rows, y = rows[order[:n_top]], y[order[:n_top]]
        inner = self._inner_points(rows)
        todo = np.flatnonzero(self.row_view[rows] < 0)
        if todo.size:
            v = sight.build_views(self.boundary, inner[todo])
            base = 0 if self.row_views is None else self.row_views.n_views
            self.row_views = v if self.row_views is None else self.row_views.concat(v)
            self.row_view[rows[todo]] = base + np.arange(todo.size)
        if self.row_views is None:
            raise RuntimeError("no row views after building them")
        vi = self.row_view[rows]
        wall = rows >= self.cells.n_cells
        normal = np.zeros((len(rows), 2))
        if np.any(wall):
            if self.walls is None:
                raise RuntimeError("a wall row without wall pieces")
            normal[wall] = self.walls.normal_xy[rows[wall] - self.cells.n_cells]
        pts = self.search_xy
        score = np.zeros(len(pts))
        step = max(1, PAIR_BLOCK // len(rows))
        for p0 in range(0, len(pts), step):
            q = pts[p0 : p0 + step]
            dx = q[None, :, 0] - inner[:, 0, None]
            dy = q[None, :, 1] - inner[:, 1, None]
            d = np.hypot(dx, dy)
            seen = sight.points_visible(self.row_views, vi[:, None], q[None, :, 0], q[None, :, 1], strict=False)
            e = np.zeros_like(d)
            fl = ~wall
            dl = self.delta_m
            e[fl] = np.where(d[fl] >= self.lamp.shadow_radius_m + dl, self.lamp.floor_irradiance_w_m2(d[fl] + dl), 0.0)
            if np.any(wall):
                e[wall] = robust_wall_irradiance_w_m2(
                    self.lamp, dx[wall], dy[wall], normal[wall, 0, None], normal[wall, 1, None], dl
                )
            e[~seen] = 0.0  # both irradiances are already zero inside the shadow radius
            score[p0 : p0 + step] = (y / self.lamp.dose_j_m2) @ e
        good = np.flatnonzero(score > SEARCH_DUAL_SHARE)
        if good.size == 0:
            return np.zeros(0, dtype=np.int64)
        good = good[np.argsort(-score[good], kind="stable")]
        # Refinement may have made some of them candidates since the pool was built:
        # those leave the pool unproposed.
        fresh = np.array([k not in self.known for k in self._key(pts[good])], dtype=bool)  # loop over points
        pick = good[fresh][:batch]
        self.search_xy = np.delete(pts, np.concatenate([pick, good[~fresh]]), axis=0)
        if pick.size == 0:
            return np.zeros(0, dtype=np.int64)
        xy = pts[pick]
        self.known.update(self._key(xy))
        self.n_searched += len(xy)
        return self._add_stops(xy, np.full(len(xy), self.search_m), refined=True)

    def _inner_points(self, rows: IntArray) -> FloatArray:
        """A point inside each row's element: the cell's inner point, or a wall piece's
        midpoint moved ``NUDGE_M`` into the room."""
        out = np.empty((len(rows), 2))
        fl = rows < self.cells.n_cells
        out[fl] = self.cells.centre_xy[rows[fl]]
        if np.any(~fl):
            if self.walls is None:
                raise RuntimeError("a wall row without wall pieces")
            w = rows[~fl] - self.cells.n_cells
            out[~fl] = 0.5 * (self.walls.a_xy[w] + self.walls.b_xy[w]) + NUDGE_M * self.walls.normal_xy[w]
        return out

    @property
    def n_rows(self) -> int:
        return self.cells.n_cells + (self.walls.n if self.walls is not None else 0)

    def plan_dose_ratio(self, t: FloatArray, cand: IntArray, tol: float) -> FloatArray:
        """Guaranteed dose / r of the rows ``cand`` under dwell times ``t`` (lower bounds that
        are at least ``1 - tol`` where certified by the coarse cells, exact elsewhere)."""
        r = self.lamp.dose_j_m2
        active = np.flatnonzero(t > 0)
        dose = np.zeros(self.n_rows)
        open_rows = cand
        if self.coarse is not None:
            if self.coarse_square is None or self.fine_square is None:
                raise RuntimeError("a coarse grid without its square maps")
            sq = np.zeros(self.n_squares)
            for u in active:  # loop over stops, vectorized over cells
                col = self.coarse_cols.get(int(u))
                if col is None:
                    # A fine cell lies in its coarse piece: the disc's hull with it lies in the
                    # hull with the piece, and it is no farther: the piece's value bounds it.
                    e = cell_irradiance(
                        *self.sight_views(np.array([u])), self.coarse, np.arange(self.coarse.n_cells), self.lamp,
                        position_error_m=self.delta_m,
                    )[0]
                    col = np.full(self.n_squares, np.inf)
                    np.minimum.at(col, self.coarse_square, e / r)
                    self.coarse_cols[int(u)] = col
                sq += t[u] * col
            fl_rows = cand[cand < self.cells.n_cells]
            ok = sq[self.fine_square[fl_rows]] >= 1.0 - tol
            dose[fl_rows[ok]] = sq[self.fine_square[fl_rows[ok]]]
            open_rows = np.concatenate([fl_rows[~ok], cand[cand >= self.cells.n_cells]])
        for u in active:
            col = self.fine_cols.get(int(u))
            if col is None:
                col = np.full(self.n_rows, np.nan)
                self.fine_cols[int(u)] = col
            missing = open_rows[np.isnan(col[open_rows])]
            if missing.size:
                col[missing] = self.block(np.array([u]), missing)[0] / r
            dose[open_rows] += t[u] * col[open_rows]
        return dose

    def block(self, stop_idx: IntArray, row_idx: IntArray, *, bound: bool = False) -> FloatArray:
        """Guaranteed irradiance (W/m^2) of rows from stops, (S, R); with ``bound``, an
        upper bound of it (exact for wall rows)."""
        stop_idx = np.asarray(stop_idx, dtype=np.int64)
        row_idx = np.asarray(row_idx, dtype=np.int64)
        out = np.zeros((len(stop_idx), len(row_idx)))
        fl = row_idx < self.cells.n_cells
        dl = self.delta_m
        if np.any(fl):
            if bound:
                out[:, fl] = cell_irradiance_bound(
                    self.views, stop_idx, self.cells, row_idx[fl], self.lamp, position_error_m=dl
                )
            else:
                out[:, fl] = cell_irradiance(
                    *self.sight_views(stop_idx), self.cells, row_idx[fl], self.lamp, position_error_m=dl
                )
        if np.any(~fl) and self.walls is not None:
            out[:, ~fl] = wall_irradiance(
                *self.sight_views(stop_idx), self.walls, row_idx[~fl] - self.cells.n_cells, self.lamp,
                position_error_m=dl
            )
        return out


def disc_fits(room: BaseGeometry, xy: FloatArray, delta_m: float) -> BoolArray:
    """Whether the disc of ``delta_m`` around each point lies inside the room with room to
    spare (what :func:`sight.disc_views` needs). Stops in the reachable region keep
    the robot radius clear of walls, which :class:`PlanSettings` keeps above ``delta``;
    this drops what the reachable region's polygonal erosion let slip closer."""
    if delta_m <= 0 or len(xy) == 0:
        return np.ones(len(xy), dtype=bool)
    return sight.view_clearance_m(shapely.boundary(room), xy) > delta_m * (1 + 1e-6) + 1e-6


def _floor(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None,
    *, delta_m: float = 0.0,
) -> _Floor:
    t0 = time.perf_counter()
    m = int(math.floor(COARSE_M / settings.room_eps_m + 1e-9))
    anchor = m * settings.room_eps_m if m >= 2 else None
    cells = grids.room_cells(room, settings.room_eps_m, anchor, settings.room_eps_m)
    coarse = grids.room_cells(room, anchor, anchor, settings.room_eps_m) if anchor is not None else None
    walls = grids.wall_pieces(room, settings.room_eps_m) if settings.walls else None
    stops = grids.stop_points(reachable, settings.eps_m)
    fit = disc_fits(room, stops, delta_m)
    n_too_close = int((~fit).sum())
    stops = stops[fit]
    if len(stops) == 0:
        raise EmptyRoomError(
            f"eps_m = {settings.eps_m}: no stop-lattice point lies in the reachable region ({reachable.area:.3g} m^2)"
        )
    t1 = time.perf_counter()
    _notify(progress, "grids", 1.0)
    boundary = sight.Boundary.from_polygon(room)
    views = sight.build_views(boundary, stops)
    reflex = sight.reflex_vertices(room) if delta_m > 0 else None
    t2 = time.perf_counter()
    _notify(progress, "views", 1.0)
    log.info("grids: %d room cells, %d stops (%.2f s); views %.2f s", cells.n_cells, len(stops), t1 - t0, t2 - t1)
    fl = _Floor(
        room, boundary, cells, walls, stops, views, settings.lamp, t1 - t0, t2 - t1,
        reachable, np.full(len(stops), settings.eps_m), settings.refine_levels,
        np.zeros(len(stops), dtype=bool), set(),
        search_m=settings.search_spacing_m, delta_m=float(delta_m), n_too_close=n_too_close,
        reflex_xy=reflex,
    )
    fl.known.update(fl._key(stops))
    fl.n_lattice = len(stops)
    if coarse is not None:
        cij = coarse.cell_ij
        codes = cij[:, 0] * 1_000_003 + cij[:, 1]
        uniq, fl.coarse_square = np.unique(codes, return_inverse=True)
        fij = cells.cell_ij // m
        fl.fine_square = np.searchsorted(uniq, fij[:, 0] * 1_000_003 + fij[:, 1])
        if not np.array_equal(uniq[np.minimum(fl.fine_square, len(uniq) - 1)], fij[:, 0] * 1_000_003 + fij[:, 1]):
            raise GeometryError("room cells do not nest in their coarse cells")
        fl.coarse = coarse
        fl.n_squares = len(uniq)
    return fl


def _unseen(fl: _Floor, doseable: BoolArray) -> tuple[BaseGeometry, float]:
    bad = np.flatnonzero(~doseable[: fl.cells.n_cells])
    if bad.size == 0:
        return shapely.Polygon(), 0.0
    geom = shapely.union_all(fl.cells.geometries(bad))
    return geom, 100.0 * float(fl.cells.area_m2[bad].sum()) / fl.cells.room_area_m2


# --- methods -------------------------------------------------------------------------


def _plan_grid_lp(
    fl: _Floor, settings: PlanSettings, progress: Progress | None, *, method: str
) -> tuple[DosePlan, BoolArray, _GenResult]:
    """pessimistic (whole cells) or point (cell centres)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(settings.seed)
    r = fl.lamp.dose_j_m2
    if method == "pessimistic":
        rows = _Rows(
            fl.n_rows, lambda s_idx, r_idx: fl.block(s_idx, r_idx) / r,
            np.concatenate([fl.cells.area_m2, np.zeros(fl.n_rows - fl.cells.n_cells)]),
            plan_ratio=fl.plan_dose_ratio,
            bound=lambda s_idx, r_idx: fl.block(s_idx, r_idx, bound=True) / r,
        )
    else:
        centres = fl.cells.centre_xy

        def block(stop_idx: IntArray, row_idx: IntArray) -> FloatArray:
            return point_irradiance(fl.views, stop_idx, centres[row_idx], fl.lamp) / r

        rows = _Rows(fl.cells.n_cells, block, fl.cells.area_m2)
    doseable, witness = _doseable(rows, fl.n_stops, rng, progress)
    t1 = time.perf_counter()
    if not np.any(doseable):
        raise InfeasibleError("no room cell can be dosed from any candidate stop (all shadowed or hidden)")
    start = _start_rows(fl, rows, doseable)
    gen = _generate(
        rows, fl, doseable, witness, start, settings, progress, method,
        refine=method == "pessimistic" and settings.refine_levels > 0,
        search=method == "pessimistic" and fl.search_m is not None,
    )
    n_cells = fl.cells.n_cells
    live = doseable.copy()  # the rows the plan holds to the dose
    costly = np.zeros(rows.n_rows, dtype=bool)
    cap = settings.max_cell_dwell_s if method == "pessimistic" else None
    passes = 0
    while cap is not None:
        binding = gen.lp_rows[(gen.duals > 0) & (gen.lp_rows < n_cells)]
        new = _costly_rows(rows, fl.n_stops, np.flatnonzero(gen.t > 0), binding, cap)
        if new.size == 0:
            break
        passes += 1
        costly[new] = True
        live[new] = False
        if not np.any(live):
            raise InfeasibleError(
                f"no room cell can be dosed within max_cell_dwell_s = {cap:g} s from any candidate stop"
            )
        log.info("%d binding cell(s) need more than %g s from any one stop: left out, planning again", new.size, cap)
        # the stops found so far stay candidates; their columns are cached
        again = gen.lp_rows[live[gen.lp_rows]]
        if again.size == 0:
            again = _start_rows(fl, rows, live)
        gen = _generate(rows, fl, live, witness, again, settings, progress, method, refine=False, search=False)
    # Make every constrained row hold exactly: absorb HiGHS's feasibility tolerance.
    worst = float(gen.dose_ratio[live].min())
    scale = max(1.0, 1.0 / worst) if worst > 0 else 1.0
    t = gen.t * scale
    keep = np.flatnonzero(t > 0)
    costly_idx = np.flatnonzero(costly)
    dosed_anyway = np.zeros(rows.n_rows, dtype=bool)
    if costly_idx.size:
        dosed_anyway[costly_idx] = rows.dose_ratio(t, costly_idx, settings.violation_tol)[costly_idx] >= 1.0
    floor_ok = (live | dosed_anyway)[:n_cells]
    claimed = 100.0 * float(fl.cells.area_m2[floor_ok].sum()) / fl.cells.room_area_m2
    unseen, unseen_pct = _unseen(fl, doseable)
    stats: dict[str, Any] = {
        "n_room_cells": n_cells,
        "n_full_cells": fl.cells.n_full,
        "n_pieces": n_cells - fl.cells.n_full,
        "n_candidate_stops": fl.n_stops,
        "n_grid_stops": fl.n_lattice,
        "n_stops_used": int(keep.size),
        "rows_in_lp": gen.rows_used,
        "rows_doseable": int(doseable.sum()),
        "grid_s": fl.grid_s,
        "views_s": fl.views_s,
        "doseable_s": t1 - t0,
        "lp_s": gen.lp_s,
        "lp_solves": gen.lp_solves,
        "rows_s": gen.rows_s,
        "eval_s": gen.eval_s,
        "columns_evaluated": gen.columns_evaluated or len(fl.fine_cols),
        "exact_pairs": gen.exact_pairs,
        "lp_cold_restarts": gen.cold_restarts,
        "search_s": gen.search_s,
        "search_passes": gen.search_passes,
        "n_search_stops": fl.n_searched,
        "coarse_columns": len(fl.coarse_cols),
        "tolerance_scale": scale,
        "cell_area_error_m2": abs(float(fl.cells.area_m2.sum()) - fl.cells.room_area_m2),
        "position_error_m": fl.delta_m,
        "stops_too_close_for_disc": fl.n_too_close,
        "disc_views": 0 if fl.dviews is None else fl.dviews.n_views,
        "disc_views_s": fl.dviews_s,
    }
    stats["dearest_cells"] = _dearest(fl, gen, rows)
    left_out: BaseGeometry = shapely.Polygon()
    if cap is not None:
        left = costly_idx[~dosed_anyway[costly_idx]]
        if left.size:
            left_out = shapely.union_all(fl.cells.geometries(left))
        stats.update({
            "max_cell_dwell_s": cap,
            "costly_passes": passes,
            "costly_cells": int(costly_idx.size),
            "costly_area_m2": float(fl.cells.area_m2[costly_idx].sum()),
            "costly_dosed_anyway_m2": float(fl.cells.area_m2[costly_idx[dosed_anyway[costly_idx]]].sum()),
            "costly_parts": [p.to_json() for p in area_parts(left_out, reachable=fl.reachable)[:PARTS_LISTED]],
        })
    if fl.walls is not None:
        wall_ok = doseable[n_cells:]
        stats["walls"] = True
        stats["wall_pieces"] = fl.walls.n
        stats["wall_coverage_pct"] = 100.0 * float(fl.walls.length_m[wall_ok].sum()) / float(fl.walls.length_m.sum())
    total = float(t.sum())
    plan = DosePlan(
        method=method,
        stops_xy=fl.stops[keep],
        dwell_s=t[keep],
        total_dwell_s=total,
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=unseen_pct,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=gen.rounds,
        stats=stats,
        left_out=left_out,
    )
    return plan, live, gen


#: Parts of a cell set listed in a plan's stats, largest first.
PARTS_LISTED = 10


def _costly_rows(rows: _Rows, n_stops: int, used: IntArray, cand: IntArray, cap_s: float) -> IntArray:
    """The rows of ``cand`` that no candidate stop alone doses within ``cap_s``: whose exact
    dose ratio per second is below ``1 / cap_s`` from every stop. The stops in use settle
    most rows; the rest are tested against every stop whose upper bound could pass."""
    thr = 1.0 / cap_s
    if cand.size == 0:
        return cand
    ok = np.zeros(len(cand), dtype=bool)
    if used.size:
        ok |= rows.block(used, cand).max(axis=0) >= thr
    rest = np.flatnonzero(~ok)
    if rest.size:
        maybe = rows.upper(np.arange(n_stops), cand[rest]) >= thr
        stops = np.flatnonzero(maybe.any(axis=1))
        step = max(1, PAIR_BLOCK // max(1, rest.size))
        for s0 in range(0, len(stops), step):  # blocks of stops, vectorized over rows
            ok[rest] |= (rows.block(stops[s0 : s0 + step], cand[rest]) >= thr).any(axis=0)
    return cand[~ok]


def _start_rows(fl: _Floor, rows: _Rows, live: BoolArray) -> IntArray:
    """The first rows of a cover LP over the ``live`` rows (:func:`_initial_rows`, or one
    live row when the coarse subgrid holds none)."""
    start = _initial_rows(fl.cells, live, rows.n_rows, fl.room)
    return start if start.size else np.flatnonzero(live)[:1]


def _dearest(fl: _Floor, gen: _GenResult, rows: _Rows, n: int = 3) -> list[dict[str, Any]]:
    """The rows that cost the plan most dwell, by LP duality: with every requirement 1,
    the total dwell is the sum of the duals, so a row's dual is its share of it. A cell
    seen whole only from a few distant stops can force hours on its own; this says where.
    """
    total = float(gen.duals.sum())
    if not total > 0:
        return []
    out: list[dict[str, Any]] = []
    for i in np.argsort(-gen.duals, kind="stable")[:n]:
        if gen.duals[i] <= 0:
            break
        row = int(gen.lp_rows[i])
        maybe = np.flatnonzero(rows.upper(np.arange(fl.n_stops), np.array([row]))[:, 0] > 0)
        seen = rows.doses(maybe, np.array([row]))[:, 0] if maybe.size else np.zeros(0, dtype=bool)
        if row < fl.cells.n_cells:
            x, y = (float(v) for v in fl.cells.centre_xy[row])
            area, kind = float(fl.cells.area_m2[row]), "floor"
        else:
            if fl.walls is None:
                raise RuntimeError("a wall row without wall pieces")
            w = row - fl.cells.n_cells
            x, y = (float(v) for v in 0.5 * (fl.walls.a_xy[w] + fl.walls.b_xy[w]))
            area, kind = 0.0, "wall"
        out.append({
            "x": x, "y": y, "kind": kind, "area_m2": area,
            "dwell_share": float(gen.duals[i]) / total, "dwell_s": float(gen.duals[i]),
            "stops_seeing": int(seen.sum()), "candidate_stops": int(fl.n_stops),
        })
    return out


def _plan_naive(room: Region, reachable: Region, settings: PlanSettings) -> DosePlan:
    lamp = settings.lamp
    p = reachable.representative_point()
    xy = np.array([[p.x, p.y]])
    views = sight.build_views(sight.Boundary.from_polygon(room), xy)
    far = views.farthest_m(0)
    dwell = lamp.dwell_for_dose_s(far)
    vis = shapely.Polygon(views.polygon_ring_xy(0))
    shadow = _circumscribed_disc(xy, lamp.shadow_radius_m, sides=1024)[0]  # never under-counts the shadow
    dosed = shapely.intersection(shapely.difference(vis, shadow), room)
    claimed = 100.0 * dosed.area / room.area
    unseen = shapely.difference(room, dosed)
    return DosePlan(
        method="naive",
        stops_xy=xy,
        dwell_s=np.array([dwell]),
        total_dwell_s=float(dwell),
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=100.0 * unseen.area / room.area,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=0,
        stats={"farthest_visible_m": far, "visible_area_m2": views.polygon_area_m2(0), "position_error_m": 0.0},
    )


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
        plan = _plan_naive(room, reachable, settings)
    elif settings.method in ("pessimistic", "point"):
        delta = settings.position_error_m if settings.method == "pessimistic" else 0.0
        fl = _floor(room, reachable, settings, progress, delta_m=delta)
        plan, _, _ = _plan_grid_lp(fl, settings, progress, method=settings.method)
    elif settings.method == "lower-bound":
        plan = _plan_lower_bound(room, reachable, settings, progress)
    else:
        plan = _plan_bnb(room, reachable, settings, progress)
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


# --- lower bound ---------------------------------------------------------------------


def _lb_points(cells: grids.RoomCells, doseable: BoolArray, spacing_m: float) -> FloatArray:
    """Candidate constraint points of the lower bound: every vertex of the doseable clipped
    pieces (walls and corners, where the binding points are) and the lattice corners of
    doseable full cells on a subgrid of about ``spacing_m``, each moved ``NUDGE_M`` towards
    its cell's centre (so it is strictly inside a doseable cell)."""
    n_full = cells.n_full
    k = max(1, int(round(spacing_m / cells.spacing_m)))
    full = np.flatnonzero(doseable[:n_full])
    ij = cells.full_ij[full]
    sub = full[(ij[:, 0] % k == 0) & (ij[:, 1] % k == 0)]
    pts_f = cells.lattice_xy[cells.full_corners[sub]].reshape(-1, 2)
    cen_f = np.repeat(cells.centre_xy[sub], 4, axis=0)
    pieces = np.flatnonzero(doseable[n_full:]) + n_full
    verts, nv = cells.vertices(pieces)
    valid = np.arange(verts.shape[1])[None, :] < nv[:, None]
    pts_p = verts[valid]
    cen_p = np.repeat(cells.centre_xy[pieces], nv, axis=0)
    pts = np.concatenate([pts_f, pts_p])
    cen = np.concatenate([cen_f, cen_p])
    d = cen - pts
    n = np.hypot(d[:, 0], d[:, 1])
    n[n == 0] = 1.0
    moved = pts + d / n[:, None] * NUDGE_M
    _, first = np.unique(np.round(pts / 1e-9).astype(np.int64), axis=0, return_index=True)
    out: FloatArray = moved[np.sort(first)]
    return out


@dataclass
class _RowViews:
    """Radial views of the lower bound's constraint points (appended round by round)."""

    boundary: sight.Boundary
    views: sight.ViewSet | None = None

    def add(self, pts: FloatArray) -> None:
        v = sight.build_views(self.boundary, pts)
        self.views = v if self.views is None else self.views.concat(v)


def _plan_lower_bound(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None
) -> DosePlan:
    """Row generation over room points, column generation and refinement over stop cells."""
    t0 = time.perf_counter()
    lamp = settings.lamp
    delta = settings.position_error_m
    fl = _floor(room, reachable, dataclasses.replace(settings, walls=False), progress, delta_m=delta)
    # The pessimistic plan's binding cells show where the hard points are: their vertices
    # are the first rows. (Any set of room points gives a valid bound.)
    pess, doseable, gen = _plan_grid_lp(fl, dataclasses.replace(settings, walls=False), progress, method="pessimistic")
    t_dose = time.perf_counter()
    pts = _lb_points(fl.cells, doseable, 0.1)
    binding = np.zeros(fl.cells.n_cells, dtype=bool)
    binding[gen.lp_rows[gen.duals > 0]] = True
    first_pts = _lb_points(fl.cells, binding, fl.cells.spacing_m)
    pts = np.concatenate([first_pts, pts])
    regions = grids.stop_cells(reachable, settings.lb_eps_m)
    finest_half = settings.lb_min_eps_m / 2 * (1 + 1e-9)
    rv = _RowViews(fl.boundary)
    start = np.arange(len(first_pts))
    deadline = t0 + settings.lb_time_budget_s  # checked after each round's pricing converges
    converged = False
    out_of_time = False
    in_rows = np.zeros(len(pts), dtype=bool)
    row_ids = np.zeros(0, dtype=np.int64)
    a_all = np.zeros((0, regions.n))
    col_in = np.zeros(regions.n, dtype=bool)
    # Approximate columns for row generation: from each used cell's centroid, exact distances.
    approx_cache: dict[tuple[int, int, int], FloatArray] = {}
    cviews: sight.ViewSet | None = None
    model = CoverLP()
    lp_cols = np.zeros(0, dtype=np.int64)  # the model's columns (stop cells), in its order
    r = lamp.dose_j_m2
    new = start
    lp_s = 0.0
    solves = 0
    best_bound = 0.0
    rounds = 0
    lp: LPResult | None = None
    for rounds in range(1, settings.max_rounds + 1):
        rv.add(pts[new])
        if rv.views is None:
            raise RuntimeError("no row views after adding rows")
        vi = np.arange(len(row_ids), len(row_ids) + len(new))
        blk = region_irradiance(rv.views, vi, regions, np.arange(regions.n), lamp, position_error_m=delta) / r
        a_all = np.vstack([a_all, blk])
        row_ids = np.concatenate([row_ids, new])
        in_rows[new] = True
        model.add_rows(np.where(lp_cols >= 0, blk[:, np.maximum(lp_cols, 0)], 0.0))  # retired: 0
        enter = _greedy_cover(blk, col_in)
        while True:
            col_in[enter] = True
            model.add_cols(a_all[:, enter])
            lp_cols = np.concatenate([lp_cols, enter])
            lp = model.solve()
            solves += 1
            lp_s += lp.solve_s
            sel = lp_cols[lp_cols >= 0]
            lp = dataclasses.replace(lp, t=lp.t[lp_cols >= 0])  # the live cells' dwell, in sel's order
            reduced = 1.0 - lp.duals @ a_all
            enter = np.flatnonzero((reduced < -1e-9) & ~col_in)
            if enter.size:
                enter = enter[np.argsort(reduced[enter])[:500]]
                continue
            best_bound = max(best_bound, lp.objective)  # optimal over every cell of the cover
            if time.perf_counter() > deadline:
                out_of_time = True  # this bound is valid; the cells are not refined further
                break
            t_sel = np.zeros(regions.n)
            t_sel[sel] = lp.t
            split = np.flatnonzero((t_sel > 0) & (regions.half_m > finest_half))
            if split.size == 0:
                break
            keep = np.ones(regions.n, dtype=bool)
            keep[split] = False
            regions, children = regions.refine(split, reachable)
            a_all = np.hstack(
                [a_all[:, keep], region_irradiance(
                    rv.views, np.arange(len(row_ids)), regions, children, lamp, position_error_m=delta
                ) / r]
            )
            # The split cells leave the LP, fixed at zero rather than deleted (HiGHS cannot
            # warm-start after basic columns are deleted); the others are renumbered.
            live = lp_cols >= 0
            gone = live & ~keep[np.maximum(lp_cols, 0)]
            model.retire_cols(np.flatnonzero(gone))
            renumber = np.cumsum(keep) - 1
            lp_cols = np.where(live & ~gone, renumber[np.maximum(lp_cols, 0)], -1)
            col_in = np.concatenate([col_in[keep], np.zeros(children.size, dtype=bool)])
            # The children replace their parents: price them in, starting from a cover.
            sub = a_all[:, children]
            cover = _greedy_cover(sub, np.zeros(children.size, dtype=bool))
            rc = 1.0 - lp.duals @ sub
            enter = children[np.union1d(cover, np.flatnonzero(rc < -1e-9))]
        if lp is None:
            raise RuntimeError("no LP solved (max_rounds >= 1 solves one)")
        if out_of_time:
            break  # the deadline passed inside the round: no row generation for a next one
        t_reg = np.zeros(regions.n)
        t_reg[sel] = lp.t
        active = np.flatnonzero(t_reg > 0)
        # Row generation: approximate dose (never above the optimistic one) at every candidate.
        keys = [_region_key(regions, int(g)) for g in active]
        missing = [(g, k) for g, k in zip(active, keys, strict=True) if k not in approx_cache]
        if missing:
            cent = shapely.get_coordinates(
                shapely.centroid(regions.geometries(np.array([g for g, _ in missing])))
            )
            v = sight.build_views(fl.boundary, cent)
            cviews = v if cviews is None else cviews.concat(v)
            base = cviews.n_views - len(missing)
            for j, (g, k) in enumerate(missing):  # loop over used cells, vectorized over points
                approx_cache[k] = _approx_column(cviews, base + j, regions, int(g), pts, lamp, delta) / r
        dose = np.zeros(len(pts))
        for g, k in zip(active, keys, strict=True):
            dose += t_reg[g] * approx_cache[k]
        short = np.flatnonzero((dose < 1.0 - settings.violation_tol) & ~in_rows)
        converged = short.size == 0
        log.info(
            "lower-bound round %d: %d rows, %d stop cells (%d priced in, %d used), bound %.1f s, %d points short",
            rounds, len(row_ids), regions.n, int(col_in.sum()), len(active), lp.objective, len(short),
        )
        _notify(progress, "lower-bound", 1.0 - len(short) / max(1, len(pts)))
        if converged or time.perf_counter() > deadline:
            out_of_time = not converged
            break  # every round's bound is valid; more rows only tighten it
        new = short[np.argsort(dose[short], kind="stable")[: settings.rows_per_round]]
    if lp is None:
        raise RuntimeError("no LP solved (max_rounds >= 1 solves one)")
    t_reg = np.zeros(regions.n)
    t_reg[sel] = lp.t
    used = np.flatnonzero(t_reg > 0)
    cent = shapely.get_coordinates(shapely.centroid(regions.geometries(used)))
    claimed = 100.0 * float(fl.cells.area_m2[doseable].sum()) / fl.cells.room_area_m2
    unseen, unseen_pct = _unseen(fl, doseable)
    return DosePlan(
        method="lower-bound",
        stops_xy=cent,
        dwell_s=t_reg[used],
        total_dwell_s=best_bound,
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=unseen_pct,
        is_bound=True,
        lower_bound_s=best_bound,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=rounds,
        stats={
            "n_candidate_points": len(pts),
            "rows_in_lp": len(row_ids),
            "n_stop_cells": regions.n,
            "finest_stop_cell_m": float(2 * regions.half_m.min()),
            "stop_cells_used": int(used.size),
            "used_cell_sizes_m": sorted({round(float(2 * h), 6) for h in regions.half_m[used]}),
            "lp_s": lp_s,
            "lp_solves": solves,
            "lp_cold_restarts": model.cold_restarts,
            "pessimistic_s": t_dose - t0,
            "pessimistic_dwell_s": pess.total_dwell_s,
            "row_generation_converged": converged,
            "stopped_at_time_budget": out_of_time,
            "position_error_m": delta,
        },
    )


def _region_key(regions: grids.StopCells, g: int) -> tuple[int, int, int]:
    c = regions.centre_xy[g]
    h = regions.half_m[g]
    return (int(round(c[0] / 1e-6)), int(round(c[1] / 1e-6)), int(round(h / 1e-6)))


def _approx_column(
    views: sight.ViewSet, view: int, regions: grids.StopCells, g: int, pts: FloatArray, lamp: LampModel,
    delta_m: float = 0.0,
) -> FloatArray:
    """A lower estimate of cell ``g``'s optimistic irradiance at ``pts``: sight from the
    cell's centroid (a point of the cell), distances to the whole cell (and the position
    error, as in :func:`region_irradiance`)."""
    n = len(pts)
    verts = np.broadcast_to(regions.verts[g], (n,) + regions.verts.shape[1:])
    nv = np.full(n, regions.nv[g])
    dmin, dmax = sight.polygon_distances(pts[:, 0], pts[:, 1], verts, nv)
    vis = sight.points_visible(views, view, pts[:, 0], pts[:, 1], strict=False)
    rs = lamp.shadow_radius_m + delta_m
    e = lamp.floor_irradiance_w_m2(np.maximum(dmin, rs) + delta_m)
    return np.where(vis & (dmax >= rs), e, 0.0)


# --- branch and bound ----------------------------------------------------------------


def _circumscribed_disc(xy: FloatArray, radius_m: float, sides: int = 64) -> NDArray[np.object_]:
    """Regular polygons containing the discs of ``radius_m`` around each point."""
    ang = (np.arange(sides) + 0.5) * 2 * math.pi / sides
    rr = radius_m / math.cos(math.pi / sides)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) * rr
    pts = xy[:, None, :] + ring[None]
    discs: NDArray[np.object_] = shapely.polygons(pts)
    return discs


def _split_longest(tri: FloatArray) -> FloatArray:
    """Halve each triangle (T, 3, 2) across its longest edge: (2T, 3, 2)."""
    e = np.roll(tri, -1, axis=1) - tri  # edge j: v_j -> v_{j+1}
    j = np.hypot(e[:, :, 0], e[:, :, 1]).argmax(axis=1)
    r = np.arange(len(tri))
    a = tri[r, j]
    b = tri[r, (j + 1) % 3]
    c = tri[r, (j + 2) % 3]
    m = 0.5 * (a + b)
    return np.concatenate([np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])


def _bnb_bounds(
    views: sight.ViewSet, t_s: FloatArray, tri: FloatArray, lamp: LampModel
) -> tuple[FloatArray, FloatArray]:
    """Per triangle: a certified lower bound on the dose (J/m^2) of every point, and the
    dose at its centroid (an upper bound on the minimum)."""
    n = len(tri)
    lb = np.zeros(n)
    cent = tri.mean(axis=1)
    nv = np.full(n, 3, dtype=np.int64)
    step = max(1, PAIR_BLOCK // max(1, n))
    for s0 in range(0, views.n_views, step):
        vv = np.arange(s0, min(views.n_views, s0 + step))
        pv = np.repeat(vv, n)
        pc = np.tile(np.arange(n), len(vv))
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        dmin, dmax = sight.polygon_distances(ox, oy, tri[pc], nv[pc])
        cand = np.flatnonzero(dmin >= lamp.shadow_radius_m)
        ok = sight.cells_visible(views, pv[cand], tri[pc[cand]], nv[pc[cand]], ray=True)
        good = cand[ok]
        np.add.at(lb, pc[good], t_s[pv[good]] * lamp.floor_irradiance_w_m2(dmax[good]))
    ub = t_s @ point_irradiance(views, np.arange(views.n_views), cent, lamp)
    return lb, ub


def _plan_bnb(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None
) -> DosePlan:
    """The point plan, scaled so that the certified dimmest point of its dosed region gets the dose."""
    lamp = settings.lamp
    fl = _floor(room, reachable, settings, progress)
    point_plan, _, _ = _plan_grid_lp(fl, settings, progress, method="point")
    xy, t_s = point_plan.stops_xy, point_plan.dwell_s
    views = sight.build_views(fl.boundary, xy)
    vis = np.array([shapely.Polygon(views.polygon_ring_xy(i)) for i in range(views.n_views)], dtype=object)
    lit = shapely.difference(vis, _circumscribed_disc(xy, lamp.shadow_radius_m))
    region = shapely.intersection(shapely.union_all(lit), room)
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(region))
    tris = tris[shapely.area(tris) > 0]
    tri = shapely.get_coordinates(shapely.get_exterior_ring(tris)).reshape(-1, 4, 2)[:, :3]
    closed_lb: list[FloatArray] = []
    evaluated = 0
    ub = math.inf
    gap = math.inf
    lb_min = 0.0
    iterations = 0
    while tri.size:
        iterations += 1
        lb, cen = _bnb_bounds(views, t_s, tri, lamp)
        evaluated += len(tri)
        ub = min(ub, float(cen.min()))
        lb_open = float(lb.min())
        lb_min = min([lb_open] + [float(c.min()) for c in closed_lb if c.size])
        gap = (ub - lb_min) / ub if ub > 0 else math.inf
        _notify(progress, "bnb", min(1.0, evaluated / settings.bnb_max_triangles))
        log.info("bnb iteration %d: %d triangles, min dose in [%.2f, %.2f] J/m^2", iterations, len(tri), lb_min, ub)
        if gap <= settings.bnb_gap or evaluated >= settings.bnb_max_triangles:
            break
        split = lb < ub * (1 - settings.bnb_gap)
        closed_lb.append(lb[~split])
        order = np.argsort(lb[split], kind="stable")
        cap = max(1, min(len(order), (settings.bnb_max_triangles - evaluated) // 2))
        todo = tri[split][order[:cap]]
        rest = tri[split][order[cap:]]
        if rest.size:
            closed_lb.append(lb[split][order[cap:]])
        tri = _split_longest(todo)
    if lb_min <= 0:
        raise InfeasibleError("bnb: the certified minimum dose of the dosed region is zero")
    scale = lamp.dose_j_m2 / lb_min
    dwell = t_s * scale
    claimed = 100.0 * region.area / room.area
    unseen = shapely.difference(room, region)
    return DosePlan(
        method="bnb",
        stops_xy=xy,
        dwell_s=dwell,
        total_dwell_s=float(dwell.sum()),
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=100.0 * unseen.area / room.area,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=iterations,
        stats={
            "point_plan_dwell_s": point_plan.total_dwell_s,
            "certified_min_dose_j_m2": lb_min,
            "sampled_min_dose_j_m2": ub,
            "relative_gap": gap,
            "triangles_evaluated": evaluated,
            "scale": scale,
            "position_error_m": 0.0,
        },
    )
