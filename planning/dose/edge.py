"""The plan's claim at the edge of the floor no stop can dose (:func:`edge_claim`).

A pessimistic row is a whole room cell: a stop doses it only if the whole disc of the
position error sees the whole cell. A cell that the edge of a shadow or of a nook runs
through is therefore *not doseable* even when most of it is in plain sight, and a plan
of a scanned room (a long ragged edge of nooks and specks) under-claims by about the
area of that band: one cell wide (2.5 cm), about a point of the free area on the
``hri_lab`` scan, where the independent as-stopped audit finds the samples dosed.

:func:`edge_claim` takes the plan as it is (its stops and dwell do not change) and
splits each not-doseable cell next to a claimed one into :data:`EDGE_SPLIT` x
:data:`EDGE_SPLIT` sub-cells, clipped to the cell (:func:`planning.dose.grids.split_cells`).
A sub-cell is claimed when the plan's guaranteed dose on it reaches the dose with no
tolerance, by the same robust bound as the rows'
(:func:`planning.dose.irradiance.cell_irradiance`: worst distance, incidence and shadow
over the whole disc and the whole sub-cell, sight from the whole disc to the whole
sub-cell). So what the claim gains is guaranteed exactly as the rows are; the rest of
the band stays not doseable.
The split repeats on the not-claimed sub-cells next to claimed ones, :data:`EDGE_LEVELS`
times in all, which follows an edge that is not parallel to the cells. On the ``hri_lab``
and ``tenbenham`` scans this brings the claim to 0.18 and 0.21 points below the as-stopped
audit with its default 2 cm samples (from 1.09 and 0.96 with whole cells), and to 0.17 and
0.19 with 1 cm samples: the finer audit finds the edge band 0.01-0.02 points wider.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose import cell_sight, grids
from planning.dose.floor import COLUMN_BATCH, Floor
from planning.dose.irradiance import cell_irradiance

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Sub-cells per side of a split cell.
EDGE_SPLIT = 2
#: Times the split is applied (2 x 2 five times: 2.5 cm cells down to 0.8 mm at the edge). The
#: fifth level gains 0.015 and 0.010 points on the ``hri_lab`` and ``tenbenham`` scans and
#: doubles the edge claim's time (1.6 s -> 3.2 s and 1.5 s -> 2.9 s).
EDGE_LEVELS = 5


@dataclass(frozen=True)
class EdgeClaim:
    """What :func:`edge_claim` adds to a plan's claim."""

    #: the claimed sub-cells (a union; empty when none)
    claimed: BaseGeometry
    area_m2: float
    #: cells split at the first level, sub-cells tested in all
    cells_split: int
    subcells_tested: int
    seconds: float


def _neighbours_of(ij: IntArray, of_ij: IntArray) -> BoolArray:
    """Which of the squares ``ij`` share a side or a corner with one of ``of_ij`` (or are one)."""
    if len(ij) == 0 or len(of_ij) == 0:
        return np.zeros(len(ij), dtype=bool)
    width = int(max(ij[:, 1].max(), of_ij[:, 1].max())) + 3
    codes = np.unique((of_ij[:, 0] + 1) * width + of_ij[:, 1] + 1)
    out = np.zeros(len(ij), dtype=bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            out |= np.isin((ij[:, 0] + 1 + di) * width + ij[:, 1] + 1 + dj, codes)
    return out


def _plan_dose_ratio(
    fl: Floor, t: FloatArray, active: IntArray, cells: grids.RoomCells, seen: BoolArray, anc: IntArray
) -> FloatArray:
    """The plan's guaranteed dose / r on every one of ``cells`` (exact robust bound).

    ``seen[s, a]``: whether some point of ancestor cell ``a`` is visible from the centre of
    stop ``active[s]``; ``anc``: each cell's ancestor. A stop whose whole disc sees a whole
    sub-cell sees its ancestor from its centre, so each batch of stops is evaluated only on
    the cells whose ancestor one of them sees; the other entries are 0."""
    r = fl.lamp.dose_j_m2
    dose = np.zeros(cells.n_cells)
    for b0 in range(0, active.size, COLUMN_BATCH):
        batch = active[b0 : b0 + COLUMN_BATCH]
        seen_by_batch: BoolArray = np.any(seen[b0 : b0 + COLUMN_BATCH], axis=0)
        cols = np.flatnonzero(seen_by_batch[anc])
        if cols.size == 0:
            continue
        e = cell_irradiance(*fl.sight_views(batch), cells, cols, fl.lamp, position_error_m=fl.delta_m)
        dose[cols] += t[batch] @ e / r
    return dose


def _seen_from_centres(fl: Floor, active: IntArray, idx: IntArray) -> BoolArray:
    """(S, P): whether some point of room cell ``idx[p]`` is visible from the centre of stop
    ``active[s]`` (lenient: never denies sight that exists)."""
    verts, nv = fl.cells.vertices(idx)
    p_n = len(idx)
    out = np.zeros((len(active), p_n), dtype=bool)
    for b0 in range(0, len(active), COLUMN_BATCH):
        batch = active[b0 : b0 + COLUMN_BATCH]
        s_n = len(batch)
        flat = cell_sight.regions_seen(fl.views, np.repeat(batch, p_n), np.tile(verts, (s_n, 1, 1)), np.tile(nv, s_n))
        out[b0 : b0 + s_n] = flat.reshape(s_n, p_n)
    return out


def edge_claim(fl: Floor, t: FloatArray, claimed: BoolArray, doseable: BoolArray) -> EdgeClaim:
    """The sub-cells of the not-doseable room cells next to ``claimed`` ones that the plan
    ``t`` (dwell per candidate stop) doses, by the rows' robust bound (module docstring).

    ``claimed`` and ``doseable`` are over the room cells (the first ``fl.cells.n_cells``
    rows). Cells that are doseable but not claimed (left out by ``max_cell_dwell_s``) are
    not split: their claim is the caller's."""
    t0 = time.perf_counter()
    n = fl.cells.n_cells
    active = np.flatnonzero(t > 0)
    ij = fl.cells.cell_ij
    parent = np.flatnonzero(~doseable[:n] & _neighbours_of(ij, ij[claimed[:n]]))
    none = EdgeClaim(shapely.Polygon(), 0.0, 0, 0, 0.0)
    if parent.size == 0 or active.size == 0:
        return none
    seen = _seen_from_centres(fl, active, parent)
    cells, split = fl.cells, parent
    anc = np.arange(parent.size)  # each cell's ancestor among the parents
    got: list[BaseGeometry] = []
    tested = 0
    for _ in range(EDGE_LEVELS):
        sub, of = grids.split_cells(cells, split, EDGE_SPLIT)
        if sub.n_cells == 0:
            break
        anc = anc[of]
        tested += sub.n_cells
        ok = _plan_dose_ratio(fl, t, active, sub, seen, anc) >= 1.0
        if np.any(ok):
            got.append(shapely.union_all(sub.geometries(np.flatnonzero(ok))))
        # next level: the sub-cells not claimed next to claimed ones
        sij = sub.cell_ij
        split = np.flatnonzero(~ok & _neighbours_of(sij, sij[ok]))
        if split.size == 0:
            break
        cells, anc = sub, anc[split]
    claimed_geom = shapely.union_all(got) if got else shapely.Polygon()
    area = float(claimed_geom.area)
    out = EdgeClaim(claimed_geom, area, int(parent.size), tested, time.perf_counter() - t0)
    log.info("edge claim: %d cells split, %d sub-cells tested, %.4f m^2 claimed (%.2f s)",
             out.cells_split, out.subcells_tested, out.area_m2, out.seconds)
    return out

