"""The cover LP ``minimize sum t  s.t.  A t >= 1, t >= 0`` in HiGHS (through highspy):
one model kept and re-solved from its last basis while constraint and column generation
change it (:class:`CoverLP`), a one-shot solve (:func:`solve_cover_lp`), the solver's
errors, and stopping a solve on a signal (:mod:`planning.interrupt`).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import highspy
import numpy as np
import scipy.sparse
from numpy.typing import NDArray

from planning import interrupt
from planning.errors import PlanningError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
#: LP rows or columns, dense or sparse
Matrix = FloatArray | scipy.sparse.csr_matrix | scipy.sparse.csc_matrix


class SolverError(PlanningError):
    """HiGHS did not return an optimal solution; carries its ``status`` and ``message``."""

    def __init__(self, what: str, *, status: int | None = None, message: str = "") -> None:
        self.status = status
        self.message = message
        text = f"{what}: HiGHS status {status}: {message}" if status is not None else what
        super().__init__(" ".join(text.split()))


class InfeasibleError(SolverError):
    """The dose cannot be delivered: the LP is infeasible, or no room element can be dosed."""


@dataclass(frozen=True)
class LPResult:
    t: FloatArray
    duals: FloatArray
    objective: float
    solve_s: float


def solve_cover_lp(a_rows: Matrix, required: float = 1.0) -> LPResult:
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


def _distinct_indices(idx: IntArray, n: int, what: str) -> NDArray[np.int32]:
    """``idx`` sorted, as HiGHS's delete calls take them; a repeated index or one
    outside ``[0, n)`` is refused (HiGHS would refuse the whole call)."""
    out = np.sort(np.asarray(idx, dtype=np.int64).reshape(-1))
    if out.size and (out[0] < 0 or out[-1] >= n or np.any(out[1:] == out[:-1])):
        raise ValueError(f"{what}: indices must be distinct and in [0, {n})")
    return out.astype(np.int32)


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
        #: simplex iterations over every solve (a warm re-solve takes few)
        self.iterations = 0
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

    def add_rows(self, block: Matrix) -> None:
        """Rows ``block`` (new rows x current columns), each ``>= 1``."""
        n = block.shape[0]
        if n == 0:
            return
        self.h.addRows(n, np.ones(n), np.full(n, highspy.kHighsInf), *_highs_sparse(scipy.sparse.csr_matrix(block)))
        self.n_rows += n

    def add_cols(self, block: Matrix) -> None:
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

    def basic_cols(self) -> BoolArray:
        """Which columns are basic in the last solve's basis."""
        status = self.h.getBasis().col_status
        return np.fromiter((c == highspy.HighsBasisStatus.kBasic for c in status), dtype=bool, count=len(status))

    def delete_cols(self, idx: IntArray) -> None:
        """Delete columns ``idx``, which must be nonbasic (:meth:`basic_cols`): HiGHS keeps
        the basis then, and the next solve starts from it (deleting a basic column would
        throw the basis away)."""
        cols = _distinct_indices(idx, self.n_cols, "delete_cols")
        if cols.size == 0:
            return
        if self.basic_cols()[cols].any():
            raise ValueError("delete_cols: a basic column would discard the basis")
        if self.h.deleteCols(len(cols), cols) != highspy.HighsStatus.kOk:
            raise SolverError("cover LP: HiGHS refused to delete columns")
        self.n_cols -= len(cols)

    def delete_rows(self, idx: IntArray) -> None:
        rows = _distinct_indices(idx, self.n_rows, "delete_rows")
        if rows.size == 0:
            return
        if self.h.deleteRows(len(rows), rows) != highspy.HighsStatus.kOk:
            raise SolverError("cover LP: HiGHS refused to delete rows")
        self.n_rows -= len(rows)

    def solve(self) -> LPResult:
        """Solve from the last basis. Raises :class:`InfeasibleError` when HiGHS proves
        infeasibility and :class:`SolverError` on any other non-optimal outcome."""
        if self.n_rows == 0 or self.n_cols == 0:
            raise InfeasibleError(f"cover LP with {self.n_rows} rows and {self.n_cols} columns")
        t0 = time.perf_counter()
        self._run()
        self.iterations += int(self.h.getInfo().simplex_iteration_count)
        status = self.h.getModelStatus()
        if status not in (highspy.HighsModelStatus.kOptimal, highspy.HighsModelStatus.kInfeasible):
            # A basis HiGHS could not use (seen when basic columns had been deleted, which
            # retire_cols now avoids): once more from scratch before giving up.
            log.debug(
                "cover LP: HiGHS %s from the last basis; solving from scratch", self.h.modelStatusToString(status)
            )
            self.h.clearSolver()
            self._run()
            self.iterations += int(self.h.getInfo().simplex_iteration_count)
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
