"""Constraint and column generation for the floor LP (pessimistic and point methods).

:func:`generate` runs a :class:`Generation`: rounds of constraint generation over the
doseable rows (add the rows the plan leaves short, drop those met with a margin) with,
inside each round, column generation over the candidate stops (priced with cheap upper
bounds first, exact columns only for those that may enter), and, once the rows have
converged, the search for better stops (:meth:`planning.dose.floor.Floor.search`) or
refinement next to the stops in use. :class:`Rows` is the LP's rows and their
irradiance; :func:`doseable_rows` finds the rows some stop doses, each with a witness.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose import grids
from planning.dose.cover_lp import CoverLP, LPResult, SolverError
from planning.dose.floor import Floor
from planning.dose.irradiance import PAIR_BLOCK
from planning.dose.plan_types import PlanSettings, Progress, notify

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: LP rows exceeding the dose by this share (and without dual weight) leave the LP.
DROP_SLACK = 0.02
#: The search for better stops ends when a pass lowers the dwell by less than this share.
SEARCH_MIN_GAIN = 1e-3
#: A stop enters the LP when its reduced cost is below minus this.
PRICING_TOL = 1e-9
#: An LP whose rows are dosed (by the pricing bounds) from at least this share of the
#: candidate stops is *dense*: an open room, where every stop sees most of the floor.
DENSE_ROWS = 0.6
#: A dense LP takes at most one new room-cell row per square of this side (m) each round,
#: the least dosed of the square's short rows.
SPREAD_M = 0.3
#: In an open room (a dense LP from its first rows) only every ``OPEN_STRIDE``-th lattice
#: point in each direction is priced, and candidates are added along the reachable
#: region's boundary every ``OPEN_RING_SHARE`` of the lattice spacing
#: (:meth:`Generation._open_room`).
OPEN_STRIDE = 2
OPEN_RING_SHARE = 0.5
#: An open room's search ends once its candidates times the LP's rows (when it starts)
#: reach this: each one prices into every row of a dense LP.
OPEN_SEARCH_PAIRS = 150_000


def ring_spacing_m(eps_m: float, delta_m: float) -> float:
    """Spacing of an open room's ring candidates: ``OPEN_RING_SHARE`` of the lattice
    spacing, but no closer than the position error (stops closer than that are the same
    stop to a robot that arrives within its tolerance: it would not move between them)."""
    return max(eps_m * OPEN_RING_SHARE, delta_m)


@dataclass
class Rows:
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


def doseable_rows(
    rows: Rows, n_stops: int, rng: np.random.Generator, progress: Progress | None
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
        notify(progress, "doseable", pos / n_stops)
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


def start_rows(fl: Floor, rows: Rows, live: BoolArray) -> IntArray:
    """The first rows of a cover LP over the ``live`` rows (:func:`_initial_rows`, or one
    live row when the coarse subgrid holds none)."""
    start = _initial_rows(fl.cells, live, rows.n_rows, fl.room)
    return start if start.size else np.flatnonzero(live)[:1]


@dataclass
class GenResult:
    """A plan from :func:`generate` and how it was obtained."""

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
    open_room: bool = False  # the candidates were thinned (Generation._open_room)
    #: the candidates the LP could take: all but the lattice points an open room leaves out
    #: (unless one entered as a witness); the plan is the LP's optimum over these
    priced: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))


def generate(
    rows: Rows,
    stops: Floor,
    doseable: BoolArray,
    witness: IntArray,
    start: IntArray,
    settings: PlanSettings,
    progress: Progress | None,
    stage: str,
    *,
    refine: bool,
    search: bool = False,
) -> GenResult:
    """Constraint generation over the doseable rows, from the rows ``start`` (see
    :mod:`planning.dose.planner`).

    Inside each round, column generation: the LP holds only the stops priced in so far;
    a stop enters when its reduced cost ``1 - y . A[:, u]`` is negative under the duals
    ``y``. Pricing is done first with cheap upper bounds of the entries (``rows.upper``:
    ``y >= 0``, so a stop whose bounded reduced cost is not negative cannot enter); only
    stops that pass get exact columns. Every new row starts covered by its witness stop,
    so each LP is feasible. With ``refine``, once no stop prices in, the stops the plan
    uses get candidate neighbours on a lattice of half their spacing (down to
    ``eps_m / 2**refine_levels``), which are priced in the same way. With ``search``,
    once no row is violated, passes of the search for better stops, until a pass gains
    less than ``SEARCH_MIN_GAIN`` (in an open room also until its budget of candidates is
    spent; see :meth:`Generation._open_room`, which also thins the candidates there).
    """
    return Generation(
        rows, stops, doseable, witness, start, settings, progress, stage, refine=refine, search=search
    ).run()


class Generation:
    """One run of :func:`generate`: the LP, its rows and columns, the pricing matrix and
    the counters, shared by the steps of a round (each a method)."""

    def __init__(
        self,
        rows: Rows,
        stops: Floor,
        doseable: BoolArray,
        witness: IntArray,
        start: IntArray,
        settings: PlanSettings,
        progress: Progress | None,
        stage: str,
        *,
        refine: bool,
        search: bool,
    ) -> None:
        self.rows = rows
        self.stops = stops
        self.witness = witness
        self.settings = settings
        self.progress = progress
        self.stage = stage
        self.refine = refine
        self.search = search
        #: the rows that must be met (the doseable ones)
        self.cand: IntArray = np.flatnonzero(doseable)
        #: each room cell's lattice square (for :meth:`_select`)
        self.cell_ij: IntArray = stops.cells.cell_ij
        #: the rows to add at the next round's start
        self.new: IntArray = np.asarray(start, dtype=np.int64)
        #: which rows are in the LP, and the LP's rows in its order
        self.in_lp: BoolArray = np.zeros(rows.n_rows, dtype=bool)
        self.lp_rows: IntArray = np.zeros(0, dtype=np.int64)
        # Pricing matrix, (LP rows, every stop): stop s's entries are exact in its first
        # ex_len[s] rows and upper bounds below (rows are appended, so the exact part is a
        # prefix). Every entry bounds the exact one from above, so a stop whose reduced cost
        # under it is not negative cannot enter; the LP's own columns are exact throughout.
        self.a_pr: FloatArray = np.zeros((0, stops.n_stops))
        self.ex_len: IntArray = np.zeros(stops.n_stops, dtype=np.int64)
        #: which stops are columns of the LP
        self.col_in: BoolArray = np.zeros(stops.n_stops, dtype=bool)
        #: candidates never priced (lattice points an open room does without)
        self.dormant: BoolArray = np.zeros(stops.n_stops, dtype=bool)
        #: whether the first rows made the LP dense (None: not decided yet)
        self.open_room: bool | None = None
        #: an open room's search ends when the floor holds this many search candidates
        #: (set when it starts, from OPEN_SEARCH_PAIRS)
        self.search_budget: int | None = None
        self.model = CoverLP()
        #: the model's columns (stops), in its order
        self.lp_cols: IntArray = np.zeros(0, dtype=np.int64)
        self.lp_s = self.eval_s = self.rows_s = self.search_s = 0.0
        self.solves = self.exact_pairs = self.search_passes = 0
        # The search lattice is consulted once the rows have converged, pass after pass,
        # until a pass gains less than SEARCH_MIN_GAIN of the dwell or rows must be added.
        self.searching = self.search_over = False
        #: the LP objective when the last search pass started
        self.search_ref: float | None = None
        #: the plan that met every row before the search (kept in case the rounds run out)
        self.before_search: GenResult | None = None

    def run(self) -> GenResult:
        """Rounds until no row is violated (and the search, if any, is over)."""
        rnd = 0
        # The round that starts the search adds no row: it does not count against max_rounds.
        while rnd < self.settings.max_rounds + int(self.searching or self.search_over):
            rnd += 1
            if self.searching and self.new.size:
                # New rows change the duals the search's gains were measured against: the
                # search is over (it ran on the rows that first converged).
                self.searching, self.search_over = False, True
            lp = self._solve(self._add_rows())
            t = np.zeros(self.stops.n_stops)
            t[self.lp_cols] = lp.t
            dose, short = self._violated(t, lp, rnd)
            if short.size == 0:
                result = GenResult(
                    t, dose, rnd, len(self.lp_rows), self.lp_s, self.eval_s, lp.objective, self.rows_s, self.solves,
                    self.rows.columns(), self.lp_rows, lp.duals, self.exact_pairs, self.model.cold_restarts,
                    self.search_s, self.search_passes, bool(self.open_room), ~self.dormant | self.col_in,
                )
                if not self.search or self.searching or self.search_over:
                    return result
                # The duals now point at the rows that really bind: look for better stops.
                # This plan meets every row; it is kept in case the rounds run out.
                self.before_search = result
                self.searching = True
                self.new = np.zeros(0, dtype=np.int64)
                continue
            self.new = self._select(short, dose)
            self._drop_slack_rows(lp)
        return self._out_of_rounds()

    def _select(self, short: IntArray, dose: FloatArray) -> IntArray:
        """The short rows to add next: the ``rows_per_round`` with the least dose; in a
        dense LP (:meth:`_dense`) only the least dosed room cell of each ``SPREAD_M``
        square is a candidate (wall rows all are).

        Why: in an open room every row has an entry for nearly every stop, so the LP's
        time grows with its rows, and the dose of a plan varies slowly over the floor:
        the short cells of one square are met by the same stops, and the least dosed
        of them stands for the rest (those still short come back in a later round; the
        plan is only returned once none is). On the empty 52.6 m^2 rectangle (position
        error 0.15 m) the rows converge with 1,305 rows in the LP instead of 5,916, the same
        dwell, in 18 rounds instead of 10. Where walls cut sight (the HRI Lab: about 30 %
        of the stops dose a row) every short row is a candidate, as before."""
        n = self.stops.cells.n_cells
        if self._dense():
            cell = short[short < n]
            k = max(1, int(round(SPREAD_M / self.stops.cells.spacing_m)))
            ij = self.cell_ij[cell] // k
            ij = ij - ij.min(axis=0, initial=0)
            code = ij[:, 0] * (int(ij[:, 1].max(initial=0)) + 1) + ij[:, 1]
            order = np.argsort(dose[cell], kind="stable")
            _, first = np.unique(code[order], return_index=True)  # the least dosed of each square
            short = np.concatenate([cell[order[first]], short[short >= n]])
        order = np.argsort(dose[short], kind="stable")
        out: IntArray = short[order[: self.settings.rows_per_round]]
        return out

    def _dense(self) -> bool:
        """Whether the LP's rows so far are dosed, by the pricing bounds, from at least
        ``DENSE_ROWS`` of the candidate stops on average."""
        if self.a_pr.size == 0:
            return False
        return float(np.count_nonzero(self.a_pr)) >= DENSE_ROWS * self.a_pr.size

    def _add_rows(self) -> IntArray:
        """The new rows into the LP (in the pricing matrix: bounds, exact for the LP's
        columns); returns the witnesses of those no stop of the LP doses, made exact."""
        new = self.new
        t1 = time.perf_counter()
        block = self.rows.upper(np.arange(self.stops.n_stops), new).T  # (new rows, all stops), per unit dose
        if self.lp_cols.size:  # the LP's columns stay exact
            block[:, self.lp_cols] = self.rows.block(self.lp_cols, new).T
            self.exact_pairs += self.lp_cols.size * new.size
        self.rows_s += time.perf_counter() - t1
        self.a_pr = np.vstack([self.a_pr, block])
        self.lp_rows = np.concatenate([self.lp_rows, new])
        self.in_lp[new] = True
        self.ex_len[self.lp_cols] = len(self.lp_rows)
        self.model.add_rows(block[:, self.lp_cols])
        # every row can be met: rows no stop of the LP doses get their witness
        open_rows = ~(block[:, self.col_in] > 0).any(axis=1)
        if self.open_room is None:
            self._open_room()
        enter = np.unique(self.witness[new[open_rows]])
        self._exact(enter)
        return enter

    def _open_room(self) -> None:
        """Decide, from the first rows, whether the room is open (:meth:`_dense`); if so,
        thin the candidates: the lattice at ``OPEN_STRIDE`` times its spacing and a ring
        of candidates along the reachable region's boundary (:func:`ring_spacing_m`); the
        search after the rows converge proposes at most ``OPEN_SEARCH_PAIRS`` / (LP rows)
        candidates.

        Why: in an open room every stop doses nearly every row, so the LP's time grows
        fast with the candidates. On the empty 52.6 m^2 rectangle (position error 0.15 m,
        this machine): the 0.2 m lattice (1,040 stops) converges in 66 s at 7,885 s of
        dwell, and the search after it, which adds some 2,000 candidates, had not ended
        after 20 min (at 7,678 s); the 0.4 m lattice alone takes 3.3 s for 8,350 s. What
        the coarse lattice loses is at the walls: it reaches the boundary of the reachable
        region only where it happens to fall, and the cells along the walls and in the
        corners are the dearest. With the ring (0.15 m) the 0.4 m lattice gives 7,957 s in
        about 12 s, and with the bounded search (240 candidates) 7,885 s in 27 s. Where a
        few nooks carry the dwell the search is what matters (the synthetic noisy room:
        20,621 s without it, 16,098 s with it, 15,911 s with a budget of 250,000; the
        l-shaped room then took 62 s instead of 19 s). The witnesses of new rows may still be any
        candidate, so every LP stays feasible; every row is still met (the guarantee and
        the audit are unchanged); ``settings.open_room = False`` plans such a room like
        any other."""
        if self.stops.open_room is None:  # once per floor (a later generation on it keeps it)
            self.stops.open_room = self.settings.open_room and self._dense()
        self.open_room = self.stops.open_room
        if not self.open_room:
            return
        self.dormant = ~self.stops.coarse_lattice(OPEN_STRIDE)
        self.dormant[self.stops.n_lattice :] = False
        ring_m = ring_spacing_m(self.stops.lattice_m, self.stops.delta_m)
        born = self.stops.add_ring(ring_m, np.flatnonzero(~self.dormant))
        if born.size:
            self._grow(born)
        log.info(
            "%s: an open room (dense LP): %d of %d lattice stops priced, %d along the boundary",
            self.stage, int(np.count_nonzero(~self.dormant[: self.stops.n_lattice])), self.stops.n_lattice, born.size,
        )

    def _solve(self, enter: IntArray) -> LPResult:
        """Column generation: the stops ``enter`` into the LP, solve, price, until no stop
        enters (the search's and refinement's new candidates priced too); the last LP."""
        while True:
            self.col_in[enter] = True
            self.model.add_cols(self.a_pr[:, enter])
            self.lp_cols = np.concatenate([self.lp_cols, enter])
            lp = self.model.solve()
            self.solves += 1
            self.lp_s += lp.solve_s
            enter = self._entering(lp)
            if enter.size == 0 and self.searching:
                enter = self._search_pass(lp)
            if enter.size == 0 and self.refine:
                enter = self._refine_pass(lp)
            if enter.size == 0:
                return lp

    def _search_pass(self, lp: LPResult) -> IntArray:
        """A pass of the search for better stops (or its end, when the last one gained too
        little); returns the new candidates that enter."""
        if self.search_ref is not None and self.search_ref - lp.objective < SEARCH_MIN_GAIN * self.search_ref:
            self.searching, self.search_over = False, True
            return np.zeros(0, dtype=np.int64)
        self.search_ref = lp.objective
        batch = self.settings.search_batch
        if self.open_room:  # the search's candidates price into a dense LP: at most a budget of them
            if self.search_budget is None:
                self.search_budget = self.stops.n_searched + OPEN_SEARCH_PAIRS // max(1, len(self.lp_rows))
            batch = min(batch, self.search_budget - self.stops.n_searched)
            if batch <= 0:
                self.searching, self.search_over = False, True
                return np.zeros(0, dtype=np.int64)
        t1 = time.perf_counter()
        born = self.stops.search(self.lp_rows, lp.duals, batch)
        self.search_s += time.perf_counter() - t1
        self.search_passes += 1
        if born.size == 0:
            return np.zeros(0, dtype=np.int64)
        self._grow(born)
        return self._entering(lp)

    def _refine_pass(self, lp: LPResult) -> IntArray:
        """Neighbours at half their spacing for the stops in use; returns those that enter."""
        t_sel = np.zeros(self.stops.n_stops)
        t_sel[self.lp_cols] = lp.t
        born = self.stops.refine(np.flatnonzero(t_sel > 0))
        if born.size == 0:
            return np.zeros(0, dtype=np.int64)
        self._grow(born)
        return self._entering(lp)

    def _exact(self, cols: IntArray) -> None:
        """Make the columns ``cols`` exact in every LP row."""
        n_lp = len(self.lp_rows)
        cols = cols[self.ex_len[cols] < n_lp]
        if cols.size == 0:
            return
        t1 = time.perf_counter()
        for k in np.unique(self.ex_len[cols]):  # one block per exact-prefix length (one per round)
            part = cols[self.ex_len[cols] == k]
            self.a_pr[k:, part] = self.rows.block(part, self.lp_rows[k:]).T
            self.exact_pairs += part.size * (n_lp - int(k))
        self.ex_len[cols] = n_lp
        self.rows_s += time.perf_counter() - t1

    def _grow(self, born: IntArray) -> None:
        """New candidate stops ``born`` (the last ones): bounds in every LP row."""
        t1 = time.perf_counter()
        self.a_pr = np.hstack([self.a_pr, self.rows.upper(born, self.lp_rows).T])
        self.rows_s += time.perf_counter() - t1
        self.ex_len = np.concatenate([self.ex_len, np.zeros(born.size, dtype=np.int64)])
        self.col_in = np.concatenate([self.col_in, np.zeros(born.size, dtype=bool)])
        self.dormant = np.concatenate([self.dormant, np.zeros(born.size, dtype=bool)])

    def _entering(self, lp: LPResult) -> IntArray:
        """Stops outside the LP with a negative exact reduced cost (exact columns are
        computed for the most promising first, as many as needed)."""
        red_pr = 1.0 - lp.duals @ self.a_pr
        maybe = np.flatnonzero((red_pr < -PRICING_TOL) & ~self.col_in & ~self.dormant)
        maybe = maybe[np.argsort(red_pr[maybe], kind="stable")]
        batch = max(100, self.stops.n_stops // 5)
        for b0 in range(0, maybe.size, batch):
            part = maybe[b0 : b0 + batch]
            self._exact(part)
            red = 1.0 - lp.duals @ self.a_pr[:, part]
            enter = part[red < -PRICING_TOL]
            if enter.size:
                return enter
        return np.zeros(0, dtype=np.int64)

    def _violated(self, t: FloatArray, lp: LPResult, rnd: int) -> tuple[FloatArray, IntArray]:
        """The dose ratio of every row under the plan ``t`` and the rows it leaves short
        that are not in the LP (logged and reported as the round's progress)."""
        cand = self.cand
        tol = self.settings.violation_tol
        t1 = time.perf_counter()
        dose = self.rows.dose_ratio(t, cand, tol)
        self.eval_s += time.perf_counter() - t1
        short = cand[dose[cand] < 1.0 - tol]
        short = short[~self.in_lp[short]]
        log.info(
            "%s round %d: %d rows, %d/%d stops priced in (%d exact), %d used, %.1f s dwell, %d rows short",
            self.stage, rnd, int(self.in_lp.sum()), int(self.col_in.sum()), self.stops.n_stops,
            int(np.sum(self.ex_len == len(self.lp_rows))), int(np.count_nonzero(t > 0)), lp.objective, len(short),
        )
        notify(self.progress, self.stage, 1.0 - len(short) / max(1, len(cand)))
        return dose, short

    def _drop_slack_rows(self, lp: LPResult) -> None:
        """Keep the LP small: rows met with a margin and without dual weight leave it (they
        are still checked every round and come back if ever violated)."""
        slack = self.a_pr[:, self.lp_cols] @ lp.t
        drop = (slack > 1.0 + DROP_SLACK) & (lp.duals <= 0)
        if np.any(drop):
            self.in_lp[self.lp_rows[drop]] = False
            self.model.delete_rows(np.flatnonzero(drop))
            kept_before = np.concatenate([[0], np.cumsum(~drop)])
            self.ex_len = kept_before[self.ex_len]  # exact prefixes lose their dropped rows
            self.a_pr, self.lp_rows = self.a_pr[~drop], self.lp_rows[~drop]

    def _out_of_rounds(self) -> GenResult:
        """max_rounds are spent: the plan from before the search if there is one, else
        :class:`SolverError`."""
        settings, before_search = self.settings, self.before_search
        if before_search is not None:
            log.warning(
                "%s: the rows added after the search did not converge in max_rounds = %d rounds; "
                "keeping the plan from before the search (%.1f s)",
                self.stage, settings.max_rounds, before_search.lp_objective,
            )
            return dataclasses.replace(before_search, search_s=self.search_s, search_passes=self.search_passes)
        raise SolverError(
            f"{self.stage}: constraint generation did not converge in max_rounds = {settings.max_rounds} rounds"
        )
