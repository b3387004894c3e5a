"""The ``lower-bound`` method: a bound on the dwell of every plan, not a plan.

Each candidate stop stands for a whole stop cell, dosing a room point as if from the
cell's nearest point (:func:`planning.dose.irradiance.region_irradiance`); the LP's
optimum over such cells bounds every plan from below. Row generation over room points
(the vertices of the cells the pessimistic plan doses), column generation over the stop
cells and refinement of the cells the LP uses (:class:`LowerBound`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from planning.dose import cell_sight, grids, sight
from planning.dose.cover_lp import CoverLP, LPResult
from planning.dose.floor import NUDGE_M, Floor, build_floor, unseen_cells
from planning.dose.irradiance import region_irradiance
from planning.dose.lamp import LampModel
from planning.dose.methods import plan_grid_lp
from planning.dose.plan_types import DosePlan, PlanSettings, Progress, Region, notify

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: A stop cell enters the LP when its reduced cost is below minus this.
PRICING_TOL = 1e-9
#: Stop cells priced in at most per solve.
ENTER_MAX = 500
#: Delete the split cells' columns from the LP once they are no longer basic
#: (:meth:`LowerBound._purge_retired`).
PURGE_RETIRED = True


def plan_lower_bound(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None
) -> DosePlan:
    """Row generation over room points, column generation and refinement over stop cells."""
    t0 = time.perf_counter()
    delta = settings.position_error_m
    fl = build_floor(room, reachable, dataclasses.replace(settings, walls=False), progress, delta_m=delta)
    # The pessimistic plan's binding cells show where the hard points are: their vertices
    # are the first rows. (Any set of room points gives a valid bound.)
    pess, doseable, gen = plan_grid_lp(fl, dataclasses.replace(settings, walls=False), progress, method="pessimistic")
    t_dose = time.perf_counter()
    pts = _lb_points(fl.cells, doseable, 0.1)
    binding = np.zeros(fl.cells.n_cells, dtype=bool)
    binding[gen.lp_rows[gen.duals > 0]] = True
    first_pts = _lb_points(fl.cells, binding, fl.cells.spacing_m)
    pts = np.concatenate([first_pts, pts])
    bound = LowerBound(fl, reachable, settings, pts, progress, deadline=t0 + settings.lb_time_budget_s)
    lp = bound.run(np.arange(len(first_pts)))
    return bound.plan(lp, doseable, pess, t_dose - t0)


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


    def current(self) -> sight.ViewSet:
        """The views so far (after the first :meth:`add`)."""
        if self.views is None:
            raise RuntimeError("no row views after adding rows")
        return self.views


class LowerBound:
    """One run of the lower bound's generation: the LP over stop cells, its rows (room
    points) and columns, and the counters, shared by the steps of a round."""

    def __init__(
        self, fl: Floor, reachable: Region, settings: PlanSettings, pts: FloatArray, progress: Progress | None,
        *, deadline: float,
    ) -> None:
        self.fl = fl
        self.reachable = reachable
        self.settings = settings
        self.lamp = settings.lamp
        self.delta = settings.position_error_m
        self.r = self.lamp.dose_j_m2
        #: the candidate constraint points
        self.pts = pts
        self.progress = progress
        #: checked after each round's pricing converges
        self.deadline = deadline
        self.regions = grids.stop_cells(reachable, settings.lb_eps_m)
        self.finest_half = settings.lb_min_eps_m / 2 * (1 + 1e-9)
        self.rv = _RowViews(fl.boundary)
        self.converged = False
        self.out_of_time = False
        self.in_rows: BoolArray = np.zeros(len(pts), dtype=bool)
        self.row_ids: IntArray = np.zeros(0, dtype=np.int64)
        self.a_all: FloatArray = np.zeros((0, self.regions.n))
        self.col_in: BoolArray = np.zeros(self.regions.n, dtype=bool)
        # Approximate columns for row generation: from each used cell's centroid, exact distances.
        self.approx_cache: dict[tuple[int, int, int], FloatArray] = {}
        self.cviews: sight.ViewSet | None = None
        self.model = CoverLP()
        #: the model's columns (stop cells), in its order; -1: retired (split)
        self.lp_cols: IntArray = np.zeros(0, dtype=np.int64)
        #: the live columns of the last solve (stop cells)
        self.sel: IntArray = np.zeros(0, dtype=np.int64)
        self.lp_s = 0.0
        self.solves = 0
        self.best_bound = 0.0
        self.rounds = 0
        self.lp: LPResult | None = None

    def run(self, new: IntArray) -> LPResult:
        """Rounds from the rows ``new`` (indices into the points) until no point is short,
        the rounds run out or the deadline passes; the last LP."""
        for rnd in range(1, self.settings.max_rounds + 1):
            self.rounds = rnd
            lp = self._solve(self._add_rows(new))
            if self.out_of_time:
                break  # the deadline passed inside the round: no row generation for a next one
            t_reg = np.zeros(self.regions.n)
            t_reg[self.sel] = lp.t
            active = np.flatnonzero(t_reg > 0)
            # Row generation: approximate dose (never above the optimistic one) at every candidate.
            dose = self._approx_dose(t_reg, active)
            short = np.flatnonzero((dose < 1.0 - self.settings.violation_tol) & ~self.in_rows)
            self.converged = short.size == 0
            log.info(
                "lower-bound round %d: %d rows, %d stop cells (%d priced in, %d used), bound %.1f s, %d points short",
                rnd, len(self.row_ids), self.regions.n, int(self.col_in.sum()), len(active), lp.objective, len(short),
            )
            notify(self.progress, "lower-bound", 1.0 - len(short) / max(1, len(self.pts)))
            if self.converged or time.perf_counter() > self.deadline:
                self.out_of_time = not self.converged
                break  # every round's bound is valid; more rows only tighten it
            new = short[np.argsort(dose[short], kind="stable")[: self.settings.rows_per_round]]
        if self.lp is None:
            raise RuntimeError("no LP solved (max_rounds >= 1 solves one)")
        return self.lp

    def _add_rows(self, new: IntArray) -> IntArray:
        """The points ``new`` as rows of the LP; returns stop cells that cover them."""
        self.rv.add(self.pts[new])
        vi = np.arange(len(self.row_ids), len(self.row_ids) + len(new))
        blk = region_irradiance(
            self.rv.current(), vi, self.regions, np.arange(self.regions.n), self.lamp, position_error_m=self.delta
        ) / self.r
        self.a_all = np.vstack([self.a_all, blk])
        self.row_ids = np.concatenate([self.row_ids, new])
        self.in_rows[new] = True
        self.model.add_rows(np.where(self.lp_cols >= 0, blk[:, np.maximum(self.lp_cols, 0)], 0.0))  # retired: 0
        return _greedy_cover(blk, self.col_in)

    def _solve(self, enter: IntArray) -> LPResult:
        """Column generation, then refinement of the cells in use, until no cell prices in
        and none is left to split (or the deadline passes); the last LP."""
        while True:
            lp = self._solve_with(enter)
            reduced = 1.0 - lp.duals @ self.a_all
            enter = np.flatnonzero((reduced < -PRICING_TOL) & ~self.col_in)
            if enter.size:
                enter = enter[np.argsort(reduced[enter])[:ENTER_MAX]]
                continue
            self.best_bound = max(self.best_bound, lp.objective)  # optimal over every cell of the cover
            if time.perf_counter() > self.deadline:
                self.out_of_time = True  # this bound is valid; the cells are not refined further
                return lp
            children = self._split_used(lp)
            if children is None:
                return lp
            enter = children

    def _solve_with(self, enter: IntArray) -> LPResult:
        """The cells ``enter`` into the LP, then solve; the LP with the live cells' dwell
        (in :attr:`sel`'s order)."""
        if PURGE_RETIRED and self.lp is not None:
            self._purge_retired()
        self.col_in[enter] = True
        self.model.add_cols(self.a_all[:, enter])
        self.lp_cols = np.concatenate([self.lp_cols, enter])
        lp = self.model.solve()
        self.solves += 1
        self.lp_s += lp.solve_s
        self.sel = self.lp_cols[self.lp_cols >= 0]
        self.lp = dataclasses.replace(lp, t=lp.t[self.lp_cols >= 0])  # the live cells' dwell, in sel's order
        return self.lp

    def _purge_retired(self) -> None:
        """Delete from the LP the retired columns (split cells, fixed at zero) that the
        last solve's basis no longer holds.

        Why: a split retires the cells in use, which are basic, so they stay in the model
        until a solve has moved them out of the basis; kept for good, they made up about
        40 % of the HRI Lab bound's columns, and each simplex iteration pays for every
        column. Deleting nonbasic columns keeps the basis (the next solve is as warm): the
        solves and the bound are the same as without it (on the HRI Lab polygon, delta
        0.15, a 240 s budget: the same 38 solves and objectives, 3,056 columns at the
        end instead of 5,093, the LP's time 60 s instead of 72 s, one run each)."""
        retired = self.lp_cols < 0
        if not retired.any():
            return
        gone = retired & ~self.model.basic_cols()
        if gone.any():
            self.model.delete_cols(np.flatnonzero(gone))
            self.lp_cols = self.lp_cols[~gone]

    def _split_used(self, lp: LPResult) -> IntArray | None:
        """Split the cells the LP uses that are above the finest size; returns the children
        to price in (None: none to split)."""
        t_sel = np.zeros(self.regions.n)
        t_sel[self.sel] = lp.t
        split = np.flatnonzero((t_sel > 0) & (self.regions.half_m > self.finest_half))
        if split.size == 0:
            return None
        keep = np.ones(self.regions.n, dtype=bool)
        keep[split] = False
        self.regions, children = self.regions.refine(split, self.reachable)
        self.a_all = np.hstack(
            [self.a_all[:, keep], region_irradiance(
                self.rv.current(), np.arange(len(self.row_ids)), self.regions, children, self.lamp,
                position_error_m=self.delta,
            ) / self.r]
        )
        # The split cells leave the LP, fixed at zero: they are basic now, and HiGHS cannot
        # warm-start after basic columns are deleted (_purge_retired deletes them once a
        # solve has made them nonbasic); the others are renumbered.
        live = self.lp_cols >= 0
        gone = live & ~keep[np.maximum(self.lp_cols, 0)]
        self.model.retire_cols(np.flatnonzero(gone))
        renumber = np.cumsum(keep) - 1
        self.lp_cols = np.where(live & ~gone, renumber[np.maximum(self.lp_cols, 0)], -1)
        self.col_in = np.concatenate([self.col_in[keep], np.zeros(children.size, dtype=bool)])
        # The children replace their parents: price them in, starting from a cover.
        sub = self.a_all[:, children]
        cover = _greedy_cover(sub, np.zeros(children.size, dtype=bool))
        rc = 1.0 - lp.duals @ sub
        out: IntArray = children[np.union1d(cover, np.flatnonzero(rc < -PRICING_TOL))]
        return out

    def _approx_dose(self, t_reg: FloatArray, active: IntArray) -> FloatArray:
        """The approximate dose / r at every point under the dwell ``t_reg`` of the cells
        ``active`` (columns cached per cell)."""
        regions = self.regions
        keys = [_region_key(regions, int(g)) for g in active]
        missing = [(g, k) for g, k in zip(active, keys, strict=True) if k not in self.approx_cache]
        if missing:
            cent = shapely.get_coordinates(
                shapely.centroid(regions.geometries(np.array([g for g, _ in missing])))
            )
            v = sight.build_views(self.fl.boundary, cent)
            cviews = v if self.cviews is None else self.cviews.concat(v)
            self.cviews = cviews
            base = cviews.n_views - len(missing)
            for j, (g, k) in enumerate(missing):  # loop over used cells, vectorized over points
                self.approx_cache[k] = _approx_column(
                    cviews, base + j, regions, int(g), self.pts, self.lamp, self.delta
                ) / self.r
        dose = np.zeros(len(self.pts))
        for g, k in zip(active, keys, strict=True):
            dose += t_reg[g] * self.approx_cache[k]
        return dose

    def plan(self, lp: LPResult, doseable: BoolArray, pess: DosePlan, pessimistic_s: float) -> DosePlan:
        """The bound as a :class:`DosePlan` (stops at the used cells' centroids)."""
        fl, regions = self.fl, self.regions
        t_reg = np.zeros(regions.n)
        t_reg[self.sel] = lp.t
        used = np.flatnonzero(t_reg > 0)
        cent = shapely.get_coordinates(shapely.centroid(regions.geometries(used)))
        claimed = 100.0 * float(fl.cells.area_m2[doseable].sum()) / fl.cells.room_area_m2
        unseen, unseen_pct = unseen_cells(fl, doseable)
        return DosePlan(
            method="lower-bound",
            stops_xy=cent,
            dwell_s=t_reg[used],
            total_dwell_s=self.best_bound,
            claimed_coverage_pct=claimed,
            unseen=unseen,
            unseen_pct=unseen_pct,
            is_bound=True,
            lower_bound_s=self.best_bound,
            solve_s=0.0,
            eps_m=self.settings.eps_m,
            room_eps_m=self.settings.room_eps_m,
            iterations=self.rounds,
            stats={
                "n_candidate_points": len(self.pts),
                "rows_in_lp": len(self.row_ids),
                "n_stop_cells": regions.n,
                "finest_stop_cell_m": float(2 * regions.half_m.min()),
                "stop_cells_used": int(used.size),
                "used_cell_sizes_m": sorted({round(float(2 * h), 6) for h in regions.half_m[used]}),
                "lp_s": self.lp_s,
                "lp_solves": self.solves,
                "lp_cold_restarts": self.model.cold_restarts,
                "lp_columns": self.model.n_cols,
                "lp_iterations": self.model.iterations,
                "pessimistic_s": pessimistic_s,
                "pessimistic_dwell_s": pess.total_dwell_s,
                "row_generation_converged": self.converged,
                "stopped_at_time_budget": self.out_of_time,
                "position_error_m": self.delta,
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
    dmin, dmax = cell_sight.polygon_distances(pts[:, 0], pts[:, 1], verts, nv)
    vis = sight.points_visible(views, view, pts[:, 0], pts[:, 1], strict=False)
    rs = lamp.shadow_radius_m + delta_m
    e = lamp.floor_irradiance_w_m2(np.maximum(dmin, rs) + delta_m)
    return np.where(vis & (dmax >= rs), e, 0.0)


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
