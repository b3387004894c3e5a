"""The audit refined where the dose crosses the threshold (:func:`refine_dose_edges`).

The audit weighs each sample by its whole cell (:mod:`planning.dose.audit`), so along the
line where the delivered dose crosses the threshold every cell counts as wholly dosed or
wholly short by its one point: at 2 cm, about a centimetre of error either side of the
line. Where that line runs beside the plan's own claim (the edge of the floor no stop can
dose, which a scanned room has along 80-90 m of ragged outline) the errors do not
cancel: a cell whose point lies just past the claim's edge, in the band the lamp still
reaches, counts 4 cm^2 dosed where a few mm^2 are. On the ``tenbenham`` scan that was
0.15 of the 0.21 points by which the 2 cm as-stopped audit exceeded the claim.

So the cells whose samples disagree, among themselves or with a neighbouring cell (one
dosed, one short), are cut into four, each sampled as the audit samples (the centre of a
whole square, ``shapely.point_on_surface`` of each piece of a square the room's boundary
crosses, weighed by its area), and dosed by the same rule as the audit's; this repeats on
the new cells ``levels`` times (2: 2 cm cells down to 5 mm along the dose edge). Where the
whole floor is dosed nothing is refined. Nothing here knows the plan: the cells to refine
come from the audit's own dose.

From the second level on, the new cells are compared with each other only: where the
edge leaves the refined band (a quarter of the other kind beside a cell that was not
cut, because it agreed with the whole cell next to it) that cell stays as it is. The
error this leaves is bounded by those cells' area and has no sign.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray

from planning.dose.audit import DOSE_REL_TOL, RasterTransform, RoomSamples, check_edge_levels

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Times the audit's cells along the dose edge are cut in four by default.
DEFAULT_EDGE_LEVELS = 2


@dataclass(frozen=True, eq=False)
class EdgeRefinement:
    """The audit's samples after refinement (:attr:`samples`, their weights summing to the
    room's area) and their dose.

    :attr:`samples` is a :class:`~planning.dose.audit.RoomSamples` on the audit's own
    raster and spacing: the whole cells not cut come first, as they were (dosed by scan
    conversion); every other sample (a clipped piece not cut, a quarter) after them, with
    its geometry in ``pieces``, dosed by ``contains_xy``, and ``row`` / ``col`` the audit
    cell it lies in. So every figure of the audit (coverage, the under-dosed outline, the
    raster) and any other dose at the same samples comes from it unchanged."""

    samples: RoomSamples
    dose_j_m2: FloatArray = field(repr=False)
    #: cells cut in four at each level
    cells_refined: tuple[int, ...]
    #: the finest cell size sampled (m; the audit's spacing when nothing was refined)
    finest_spacing_m: float


def refine_dose_edges(
    samples: RoomSamples, dose_j_m2: FloatArray, threshold_j_m2: float,
    dose_of: Callable[[RoomSamples], FloatArray], *, levels: int = DEFAULT_EDGE_LEVELS,
) -> EdgeRefinement:
    """The samples of ``samples`` with dose ``dose_j_m2``, the cells along the dose edge
    cut ``levels`` times (module docstring). ``dose_of`` doses new samples by the
    audit's rule (they are all given as pieces: ``n_interior = 0``)."""
    levels = check_edge_levels(levels)
    dose = np.asarray(dose_j_m2, dtype=np.float64)
    if levels == 0:
        return EdgeRefinement(samples, dose, (), samples.spacing_m)
    kept: list[tuple[RoomSamples, BoolArray, FloatArray, int]] = []  # (level's samples, kept, dose, level)
    refined: list[int] = []
    cur = samples
    for level in range(levels):
        cut = _edge_samples(cur, dose >= threshold_j_m2 * (1.0 - DOSE_REL_TOL))
        kept.append((cur, ~cut, dose, level))
        cells = np.unique(np.stack([cur.row[cut], cur.col[cut]], axis=1), axis=0)
        refined.append(len(cells))
        if not len(cells):
            break
        cur = _children(cur, cells, _whole_cells(cur, cells))
        dose = np.asarray(dose_of(cur), dtype=np.float64) if cur.n_samples else np.zeros(0)
    else:
        kept.append((cur, np.ones(cur.n_samples, dtype=bool), dose, levels))
    finest = samples.spacing_m / 2 ** sum(1 for n in refined if n)
    leaves, leaf_dose = _leaves(samples, kept)
    return EdgeRefinement(leaves, leaf_dose, tuple(refined), finest)


def _leaves(
    base: RoomSamples, kept: list[tuple[RoomSamples, BoolArray, FloatArray, int]]
) -> tuple[RoomSamples, FloatArray]:
    """The kept samples of every level as one :class:`RoomSamples` on ``base``'s raster
    (see :class:`EdgeRefinement`), and their dose."""
    b, b_keep, b_dose, _ = kept[0]
    whole = b_keep & ~b.is_boundary
    whole[b.n_interior :] = False  # interior cells come first in an audit's samples
    rest: list[tuple[RoomSamples, BoolArray, FloatArray, int]] = [(b, b_keep & ~whole, b_dose, 0), *kept[1:]]
    xy = [b.xy[whole]] + [s.xy[k] for s, k, _, _ in rest]
    area = [b.area_m2[whole]] + [s.area_m2[k] for s, k, _, _ in rest]
    dose = [b_dose[whole]] + [d[k] for _, k, d, _ in rest]
    row = [b.row[whole]] + [s.row[k] >> lv for s, k, _, lv in rest]
    col = [b.col[whole]] + [s.col[k] >> lv for s, k, _, lv in rest]
    pieces = [b.pieces[whole]] + [s.pieces[k] for s, k, _, _ in rest]  # every sample after the whole cells has one
    n_int = int(np.count_nonzero(whole))
    n = n_int + sum(int(np.count_nonzero(k)) for _, k, _, _ in rest)
    is_boundary = np.ones(n, dtype=bool)
    is_boundary[:n_int] = False
    grid_flat = np.zeros(n, dtype=np.int64)
    grid_flat[:n_int] = b.grid_flat[whole]
    leaves = RoomSamples(
        room=base.room, spacing_m=base.spacing_m, xy=np.concatenate(xy), area_m2=np.concatenate(area),
        row=np.concatenate(row).astype(np.int64), col=np.concatenate(col).astype(np.int64), is_boundary=is_boundary,
        pieces=np.concatenate(pieces), transform=base.transform, n_interior=n_int, grid_flat=grid_flat,
    )
    return leaves, np.concatenate(dose)


def _edge_samples(samples: RoomSamples, dosed: BoolArray) -> BoolArray:
    """The samples of cells whose samples disagree, or that have a 4-neighbour cell
    (with samples) of the other kind. Sparse over the cells that have samples (memory
    grows with the samples, not with the raster, which doubles in size each level)."""
    if samples.n_samples == 0:
        return np.zeros(0, dtype=bool)
    width = np.int64(samples.transform.n_cols + 2)
    key = (samples.row + 1) * width + (samples.col + 1)  # a margin: neighbour keys never wrap
    order = np.argsort(key, kind="stable")
    cells, first = np.unique(key[order], return_index=True)
    bits = np.where(dosed, 1, 2).astype(np.uint8)[order]
    status = np.bitwise_or.reduceat(bits, first)
    edge = status == 3
    for step in (-width, width, np.int64(-1), np.int64(1)):
        nb = cells + step
        at = np.minimum(np.searchsorted(cells, nb), len(cells) - 1)
        found = cells[at] == nb
        edge |= found & (status[at] != status)
    out: BoolArray = edge[np.searchsorted(cells, key)]
    return out


def _whole_cells(samples: RoomSamples, cells: IntArray) -> BoolArray:
    """Which ``cells`` (row, col) lie wholly in the room: sampled by one point that is
    not a piece of a clipped cell."""
    key = samples.row * (samples.transform.n_cols + 1) + samples.col
    ckey = cells[:, 0] * (samples.transform.n_cols + 1) + cells[:, 1]
    piece_keys = np.unique(key[samples.is_boundary])
    return ~np.isin(ckey, piece_keys)


def _children(samples: RoomSamples, cells: IntArray, whole: BoolArray) -> RoomSamples:
    """The samples of the quarters of ``cells`` (rows and columns of ``samples``' raster),
    at half its spacing: a whole cell's quarters by their centres, a clipped cell's by
    the pieces of each quarter in the room."""
    t = samples.transform
    s2 = t.spacing_m / 2
    t2 = RasterTransform(x0_m=t.x0_m, y_top_m=t.y_top_m, spacing_m=s2, n_rows=2 * t.n_rows, n_cols=2 * t.n_cols)
    q = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=np.int64)
    kids = (2 * cells[:, None, :] + q[None, :, :]).reshape(-1, 2)  # (row, col) in t2
    kid_whole = np.repeat(whole, 4)
    x_lo = t2.x0_m + kids[:, 1] * s2
    y_hi = t2.y_top_m - kids[:, 0] * s2
    # whole quarters: their centres
    w = np.flatnonzero(kid_whole)
    xy_w = np.stack([x_lo[w] + s2 / 2, y_hi[w] - s2 / 2], axis=1)
    # quarters of clipped cells: their pieces in the room
    c = np.flatnonzero(~kid_whole)
    boxes = shapely.box(x_lo[c], y_hi[c] - s2, x_lo[c] + s2, y_hi[c])
    clipped = shapely.intersection(boxes, samples.room)
    parts, part_of = shapely.get_parts(clipped, return_index=True)
    poly = shapely.get_type_id(parts) == 3
    parts, part_of = parts[poly], part_of[poly]
    part_area = shapely.area(parts)
    ok = part_area > 0
    parts, part_of, part_area = parts[ok], part_of[ok], part_area[ok]
    rep = shapely.get_coordinates(shapely.point_on_surface(parts)).reshape(-1, 2)
    n_w = len(w)
    xy = np.concatenate([xy_w, rep])
    area = np.concatenate([np.full(n_w, s2 * s2), part_area])
    rc = np.concatenate([kids[w], kids[c][part_of]])
    pieces = np.empty(len(area), dtype=object)
    pieces[:n_w] = shapely.box(xy_w[:, 0] - s2 / 2, xy_w[:, 1] - s2 / 2, xy_w[:, 0] + s2 / 2, xy_w[:, 1] + s2 / 2)
    pieces[n_w:] = parts
    is_boundary = np.zeros(len(area), dtype=bool)
    is_boundary[n_w:] = True
    # every new sample is dosed as a piece is (contains_xy): n_interior = 0
    return RoomSamples(
        room=samples.room, spacing_m=s2, xy=xy, area_m2=area, row=rc[:, 0], col=rc[:, 1],
        is_boundary=is_boundary, pieces=pieces, transform=t2, n_interior=0,
        grid_flat=np.zeros(len(area), dtype=np.int64),
    )
