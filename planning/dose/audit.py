"""Independent dose audit of a plan: dense sampling, exact visibility, delivered dose.

This module shares nothing with the LP planner but the lamp model's constants and
irradiance formula (:mod:`planning.dose.lamp`): its own grid, its own exact visibility
(:mod:`planning.dose.vispoly`), its own accumulation. A plan's coverage claim is checked
here, not trusted.

What is measured, precisely:

* The room's bounding box is cut into square cells of ``spacing_m`` aligned to
  multiples of the spacing (so two audits of one room at one spacing use the same
  cells). Cells the room boundary does not cross are wholly inside or wholly outside
  the room (decided by their centre). Cells the boundary crosses are clipped to the
  room; each connected piece of a clipped cell is a separate sample.
* Each interior cell is represented by its centre, with weight ``spacing_m**2``; each
  clipped piece by ``shapely.point_on_surface`` of the piece (a point strictly inside
  it), with weight = the piece's area. The weights sum to the room's area.
* The dose at a sample is ``sum_u dwell_u * E(d_u)`` over stops ``u`` with positive
  dwell whose exact visibility polygon contains the sample, ``E`` the lamp's floor
  irradiance (zero closer than the shadow radius). Containment is decided by exact
  scan conversion of the polygon for the cell centres (one pass over the polygon's
  edges and a running parity per grid row) and by ``shapely.contains_xy`` for the
  clipped pieces' points; a sample exactly on a shadow line may fall either way.
* ``coverage_pct`` is the area share of samples whose dose is at least the threshold
  (within a relative 1e-9). It is the coverage *of the sampled points*: the dose is
  evaluated at one point per cell, so the figure carries a discretisation error of
  at most the area of the cells that the dose contour crosses (in practice far less,
  the errors on either side of the contour cancel). Walls are not audited, only the
  floor.
* With ``edge_levels`` (:mod:`planning.dose.audit_edges`) the cells along that contour
  are cut in four, sampled and dosed the same way, ``edge_levels`` times; the samples
  of the result (``samples``, ``samples_xy``, ``dose_j_m2``, ``sample_area_m2``) are
  then the cells not cut and the pieces cut from the others, and every figure is taken
  over them (the raster still has one value per ``spacing_m`` cell: its least).
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planning.dose.lamp import LampModel
from planning.dose.vispoly import visibility_polygon
from planning.errors import InputError

if TYPE_CHECKING:
    from planning.dose.audit_edges import EdgeRefinement

log = logging.getLogger(__name__)

K = TypeVar("K")

#: Samples within this relative margin below the threshold still count as dosed.
DOSE_REL_TOL = 1e-9
#: Samples smaller than this (m^2) are left out of the minimum dose ratio (slivers).
MIN_RATIO_AREA_M2 = 1e-9
#: Refuse grids with more cells than this (memory: ~100 bytes per cell).
MAX_CELLS = 30_000_000
#: At most this many refinements of the cells along the dose edge (2 cm -> 0.3 mm).
MAX_EDGE_LEVELS = 6


@dataclass(frozen=True)
class RasterTransform:
    """Cell ``[row, col]`` of the raster spans ``x in [x0 + col s, x0 + (col+1) s]``,
    ``y in [y_top - (row+1) s, y_top - row s]`` (image order: row 0 is the top)."""

    x0_m: float
    y_top_m: float
    spacing_m: float
    n_rows: int
    n_cols: int

    def cell_of(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(row, col) of the cells containing the points (may be out of range)."""
        s = self.spacing_m
        col = np.floor((np.asarray(x, dtype=np.float64) - self.x0_m) / s).astype(np.int64)
        row = np.floor((self.y_top_m - np.asarray(y, dtype=np.float64)) / s).astype(np.int64)
        return row, col

    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the whole raster."""
        s = self.spacing_m
        return (
            self.x0_m,
            self.y_top_m - self.n_rows * s,
            self.x0_m + self.n_cols * s,
            self.y_top_m,
        )


@dataclass(frozen=True, eq=False)
class RoomSamples:
    """The audit's sample points of a room (see the module docstring)."""

    room: shapely.Polygon
    spacing_m: float
    xy: NDArray[np.float64]  # (n, 2) sample points
    area_m2: NDArray[np.float64]  # (n,) weights: cell area clipped to the room
    row: NDArray[np.int64]  # (n,) raster cell of each sample
    col: NDArray[np.int64]
    is_boundary: NDArray[np.bool_]  # (n,) sample of a clipped (boundary) cell piece
    pieces: NDArray[np.object_] = field(repr=False)  # clipped geometry per boundary sample
    transform: RasterTransform
    #: interior-cell samples come first (``xy[:n_interior]``), clipped pieces after
    n_interior: int
    #: ``row * (n_cols + 1) + col`` per sample (see ``scanline_parity``)
    grid_flat: NDArray[np.int64] = field(repr=False)

    @property
    def n_samples(self) -> int:
        return int(len(self.area_m2))


@dataclass(frozen=True, eq=False)
class AuditResult:
    """What the audit found. Ratios are dose / threshold; areas in m^2.

    ``coverage_pct``, ``min_ratio``, ``p1_ratio``, ``under_dosed`` and ``raster`` are
    for the stops' dose alone; the ``*_with_extra`` fields add ``extra_dose_j_m2``
    (None when no extra dose was given).
    """

    spacing_m: float
    coverage_pct: float
    min_ratio: float
    p1_ratio: float
    under_dosed: shapely.MultiPolygon
    under_dosed_area_m2: float
    room_area_m2: float
    samples_xy: NDArray[np.float64] = field(repr=False)
    dose_j_m2: NDArray[np.float64] = field(repr=False)
    sample_area_m2: NDArray[np.float64] = field(repr=False)
    n_samples: int
    n_stops_lit: int
    total_dwell_s: float
    audit_s: float
    raster: NDArray[np.float64] = field(repr=False)
    raster_transform: RasterTransform
    threshold_j_m2: float
    extra_dose_j_m2: NDArray[np.float64] | None = field(default=None, repr=False)
    coverage_pct_with_extra: float | None = None
    min_ratio_with_extra: float | None = None
    p1_ratio_with_extra: float | None = None
    #: times the cells along the dose edge were cut in four (:mod:`planning.dose.audit_edges`;
    #: 0: none), the cells cut at each level and the finest cell sampled (m)
    edge_levels: int = 0
    edge_cells_refined: tuple[int, ...] = ()
    finest_spacing_m: float | None = None
    #: the samples every figure is over (those of :func:`sample_room`, or refined): pass
    #: them as ``samples`` to dose something else at the same points
    samples: RoomSamples | None = field(default=None, repr=False)


# -- sampling -------------------------------------------------------------------------


def validate_room(room: object) -> shapely.Polygon:
    if not isinstance(room, shapely.Polygon) or room.is_empty:
        raise InputError(
            "must be a non-empty shapely Polygon", field="room", value=type(room).__name__
        )
    if not room.is_valid:
        raise InputError(
            f"is not a valid polygon ({shapely.is_valid_reason(room)})",
            field="room",
            value=room.wkt[:60],
        )
    if not room.area > 0:
        raise InputError("has no area", field="room", value=room.wkt[:60])
    return room


def _crossed_cells(
    room: shapely.Polygon, x0: float, y0: float, s: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(i, j) (column from x0, row from y0 upwards) of every cell an edge passes through.

    Exact: each edge is split at its crossings with the grid lines; the midpoint of
    every piece lies in the cell the piece crosses.
    """
    a_list, b_list = [], []
    for ring in (room.exterior, *room.interiors):
        c = np.asarray(ring.coords, dtype=np.float64)[:, :2]
        a_list.append(c[:-1])
        b_list.append(c[1:])
    a = (np.concatenate(a_list) - (x0, y0)) / s  # grid units
    b = (np.concatenate(b_list) - (x0, y0)) / s
    d = b - a
    ts = [np.zeros(len(a)), np.ones(len(a))]
    owners = [np.arange(len(a)), np.arange(len(a))]
    for axis in (0, 1):
        lo = np.minimum(a[:, axis], b[:, axis])
        hi = np.maximum(a[:, axis], b[:, axis])
        first = np.ceil(lo).astype(np.int64)
        count = np.maximum(np.floor(hi).astype(np.int64) - first + 1, 0)
        count = np.where(d[:, axis] != 0, count, 0)
        owner = np.repeat(np.arange(len(a)), count)
        offset = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        line = first[owner] + offset
        ts.append((line - a[owner, axis]) / d[owner, axis])
        owners.append(owner)
    t = np.clip(np.concatenate(ts), 0.0, 1.0)
    owner = np.concatenate(owners)
    order = np.lexsort((t, owner))
    t, owner = t[order], owner[order]
    same = owner[1:] == owner[:-1]
    tm = 0.5 * (t[1:] + t[:-1])[same]
    om = owner[1:][same]
    mx = a[om, 0] + tm * d[om, 0]
    my = a[om, 1] + tm * d[om, 1]
    i = np.floor(mx).astype(np.int64)
    j = np.floor(my).astype(np.int64)
    return i, j


def sample_room(room: shapely.Polygon, spacing_m: float = 0.02) -> RoomSamples:
    """The audit's samples of ``room`` at ``spacing_m`` (see the module docstring).

    Raises :class:`~planning.errors.InputError` for an invalid room or spacing.
    """
    room = validate_room(room)
    if not (
        isinstance(spacing_m, (int, float)) and math.isfinite(spacing_m) and spacing_m > 0
    ):
        raise InputError("must be a positive number of metres", field="spacing_m", value=spacing_m)
    s = float(spacing_m)
    minx, miny, maxx, maxy = room.bounds
    x0 = math.floor(minx / s) * s
    y0 = math.floor(miny / s) * s
    nx = max(1, math.ceil((maxx - x0) / s))
    ny = max(1, math.ceil((maxy - y0) / s))
    if nx * ny > MAX_CELLS:
        raise InputError(
            f"gives {nx} x {ny} cells over the room's bounding box, more than {MAX_CELLS}",
            field="spacing_m",
            value=spacing_m,
        )
    transform = RasterTransform(x0_m=x0, y_top_m=y0 + ny * s, spacing_m=s, n_rows=ny, n_cols=nx)

    ci, cj = _crossed_cells(room, x0, y0, s)
    inside_grid = (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny)
    crossed = np.zeros((ny, nx), dtype=bool)  # indexed [j, i], j upwards
    crossed[cj[inside_grid], ci[inside_grid]] = True

    # interior cells: not crossed, centre inside
    jj, ii = np.nonzero(~crossed)
    cx = x0 + (ii + 0.5) * s
    cy = y0 + (jj + 0.5) * s
    shapely.prepare(room)
    inside = shapely.contains_xy(room, cx, cy)
    ii, jj, cx, cy = ii[inside], jj[inside], cx[inside], cy[inside]

    # boundary cells: clip to the room, one sample per connected piece
    bj, bi = np.nonzero(crossed)
    boxes = shapely.box(x0 + bi * s, y0 + bj * s, x0 + (bi + 1) * s, y0 + (bj + 1) * s)
    clipped = shapely.intersection(boxes, room)
    parts, part_of = shapely.get_parts(clipped, return_index=True)
    is_poly = shapely.get_type_id(parts) == 3  # Polygon (lines/points of touching cells: no area)
    parts, part_of = parts[is_poly], part_of[is_poly]
    part_area = shapely.area(parts)
    keep = part_area > 0
    parts, part_of, part_area = parts[keep], part_of[keep], part_area[keep]
    rep = shapely.get_coordinates(shapely.point_on_surface(parts))

    n_int = len(cx)
    xy = np.empty((n_int + len(parts), 2))
    xy[:n_int, 0] = cx
    xy[:n_int, 1] = cy
    xy[n_int:] = rep
    area = np.concatenate([np.full(n_int, s * s), part_area])
    col = np.concatenate([ii, bi[part_of]]).astype(np.int64)
    row = (ny - 1 - np.concatenate([jj, bj[part_of]])).astype(np.int64)
    is_boundary = np.zeros(len(area), dtype=bool)
    is_boundary[n_int:] = True
    pieces = np.empty(len(area), dtype=object)
    pieces[n_int:] = parts
    total = float(area.sum())
    if abs(total - room.area) > 1e-6 * room.area:
        log.warning("audit samples cover %.9g m^2 of a %.9g m^2 room", total, room.area)
    log.debug(
        "sampled room: %d interior cells, %d boundary pieces at %.3g m", n_int, len(parts), s
    )
    return RoomSamples(
        room=room,
        spacing_m=s,
        xy=xy,
        area_m2=area,
        row=row,
        col=col,
        is_boundary=is_boundary,
        pieces=pieces,
        transform=transform,
        n_interior=n_int,
        grid_flat=row * (nx + 1) + col,
    )


# -- dose -----------------------------------------------------------------------------


def validate_plan(
    stops_xy: ArrayLike, dwell_s: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    stops = np.asarray(stops_xy, dtype=np.float64)
    if stops.size == 0:
        stops = stops.reshape(0, 2)
    if stops.ndim != 2 or stops.shape[1] != 2:
        raise InputError("must be an (n, 2) array of x, y", field="stops_xy", value=stops.shape)
    dwell = np.asarray(dwell_s, dtype=np.float64).reshape(-1)
    if np.asarray(dwell_s).ndim != 1 or len(dwell) != len(stops):
        raise InputError(
            f"must be a 1-D array with one dwell per stop ({len(stops)})",
            field="dwell_s",
            value=np.asarray(dwell_s).shape,
        )
    bad = np.flatnonzero(~np.all(np.isfinite(stops), axis=1))
    if len(bad):
        k = int(bad[0])
        raise InputError(
            "must be finite", field=f"stops_xy[{k}]", value=tuple(stops[k].tolist())
        )
    bad = np.flatnonzero(~np.isfinite(dwell) | (dwell < 0))
    if len(bad):
        k = int(bad[0])
        raise InputError(
            "must be a finite number >= 0", field=f"dwell_s[{k}]", value=float(dwell[k])
        )
    return stops, dwell


def ratio_stats(
    ratio: NDArray[np.float64], weight: NDArray[np.float64], room_area_m2: float
) -> tuple[float, float, float]:
    """(coverage %, min ratio, area-weighted 1st-percentile ratio).

    The minimum is taken over samples of at least :data:`MIN_RATIO_AREA_M2`: clipping
    cells to the room leaves numerical slivers (1e-17 m^2) whose point sits on a wall
    and would report a meaningless 0; their area still counts in the coverage.
    """
    covered = ratio >= 1.0 - DOSE_REL_TOL
    coverage_pct = 100.0 * float(weight[covered].sum()) / room_area_m2
    order = np.argsort(ratio, kind="stable")
    cum = np.cumsum(weight[order])
    k = int(np.searchsorted(cum, 0.01 * cum[-1], side="left"))
    p1 = float(ratio[order][min(k, len(order) - 1)])
    real = weight >= MIN_RATIO_AREA_M2
    minimum = float(ratio[real].min()) if real.any() else float(ratio.min())
    return coverage_pct, minimum, p1


def under_dosed_geometry(samples: RoomSamples, under: NDArray[np.bool_]) -> shapely.MultiPolygon:
    """Union of the under-dosed sample cells (interior cells merged into row runs)."""
    t = samples.transform
    s = t.spacing_m
    interior = under & ~samples.is_boundary
    grid = np.zeros((t.n_rows, t.n_cols + 2), dtype=np.int8)
    grid[samples.row[interior], samples.col[interior] + 1] = 1
    step = np.diff(grid, axis=1)  # +1 at a run start, -1 after its end
    r_start, c_start = np.nonzero(step == 1)
    _, c_end = np.nonzero(step == -1)  # row-major order: runs pair up with starts
    boxes = shapely.box(
        t.x0_m + c_start * s,
        t.y_top_m - (r_start + 1) * s,
        t.x0_m + c_end * s,
        t.y_top_m - r_start * s,
    )
    pieces = samples.pieces[under & samples.is_boundary]
    geoms = np.concatenate([boxes, pieces.astype(object)])
    if len(geoms) == 0:
        return shapely.MultiPolygon()
    merged = shapely.union_all(geoms)
    polys = [g for g in shapely.get_parts(merged) if isinstance(g, shapely.Polygon)]
    return shapely.MultiPolygon(polys)


def scanline_parity(poly: shapely.Polygon, t: RasterTransform) -> NDArray[np.uint8]:
    """Flat ``(n_rows * (n_cols + 1))`` array: 1 where a cell centre is inside ``poly``.

    Exact scan conversion (even-odd rule): every ring edge is intersected with the
    horizontal lines through the cell centres (half-open in y, so a vertex on a line
    counts once), and a centre is inside if an odd number of crossings lie left of
    it. Index ``row * (n_cols + 1) + col``; the last column of each row is padding.
    """
    s = t.spacing_m
    coords = [np.asarray(r.coords)[:, :2] for r in (poly.exterior, *poly.interiors)]
    a = np.concatenate([c[:-1] for c in coords])
    b = np.concatenate([c[1:] for c in coords])
    sloped = a[:, 1] != b[:, 1]  # horizontal edges never cross a centre line
    a, b = a[sloped], b[sloped]
    lo = np.minimum(a[:, 1], b[:, 1])
    hi = np.maximum(a[:, 1], b[:, 1])
    # rows whose centre y_c = y_top - (r + 1/2) s may satisfy lo <= y_c < hi (+-1 slack)
    r_first = np.clip(np.floor((t.y_top_m - hi) / s - 0.5).astype(np.int64), 0, t.n_rows)
    r_last = np.clip(np.floor((t.y_top_m - lo) / s - 0.5).astype(np.int64) + 1, -1, t.n_rows - 1)
    count = np.maximum(r_last - r_first + 1, 0)
    edge = np.repeat(np.arange(len(a)), count)
    offset = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
    r = np.repeat(r_first, count) + offset
    yc = t.y_top_m - (r + 0.5) * s
    on = (lo[edge] <= yc) & (yc < hi[edge])
    edge, r, yc = edge[on], r[on], yc[on]
    xa, ya, xb, yb = a[edge, 0], a[edge, 1], b[edge, 0], b[edge, 1]
    xc = xa + (yc - ya) * (xb - xa) / (yb - ya)
    # first column whose centre x0 + (c + 1/2) s lies right of the crossing
    c = np.clip(np.floor((xc - t.x0_m) / s - 0.5).astype(np.int64) + 1, 0, t.n_cols)
    width = t.n_cols + 1
    parity = np.zeros((t.n_rows, width), dtype=np.uint8)
    if len(r) == 0:
        return parity.reshape(-1)
    r0, r1 = int(r.min()), int(r.max()) + 1  # rows without crossings stay outside
    flips = np.zeros((r1 - r0) * width, dtype=np.uint8)
    np.bitwise_xor.at(flips, (r - r0) * width + c, 1)
    # running parity along each row (uint8 sums wrap mod 256: parity is kept)
    run = np.cumsum(flips.reshape(r1 - r0, width), axis=1, dtype=np.uint8)
    parity[r0:r1] = np.bitwise_and(run, 1)
    return parity.reshape(-1)


def visible_samples(samples: RoomSamples, vis: shapely.Polygon) -> NDArray[np.bool_]:
    """Which samples lie in the polygon ``vis`` (a stop's visibility polygon).

    Interior-cell samples (cell centres on the regular grid) by exact scan
    conversion, clipped-piece samples by ``shapely.contains_xy``; tests check it
    against ``shapely.contains_xy`` over all samples.
    """
    out = np.empty(samples.n_samples, dtype=bool)
    n_int = samples.n_interior
    if n_int:
        parity = scanline_parity(vis, samples.transform)
        out[:n_int] = parity[samples.grid_flat[:n_int]] == 1
    shapely.prepare(vis)
    out[n_int:] = shapely.contains_xy(vis, samples.xy[n_int:, 0], samples.xy[n_int:, 1])
    return out


def audit_dose(
    room: shapely.Polygon,
    stops_xy: ArrayLike,
    dwell_s: ArrayLike,
    lamp: LampModel,
    *,
    spacing_m: float = 0.02,
    extra_dose_j_m2: ArrayLike | Callable[[NDArray[np.float64]], ArrayLike] | None = None,
    samples: RoomSamples | None = None,
    edge_levels: int = 0,
) -> AuditResult:
    """Audit the floor dose a plan delivers (see the module docstring).

    ``stops_xy`` (n, 2) map metres and ``dwell_s`` (n,) seconds. Every stop must lie
    in the room; stops with positive dwell also clear of its walls (see
    :data:`planning.dose.vispoly.MIN_CLEARANCE_M`); stops with zero dwell deliver nothing.
    ``extra_dose_j_m2`` adds dose from elsewhere (e.g. delivered while driving):
    an array with one value per sample (take the points from :func:`sample_room`
    and pass those ``samples`` too) or a function of the (n, 2) sample points.
    ``samples`` reuses a previous :func:`sample_room` of the same room and spacing.
    ``edge_levels``: times the cells along the dose edge are cut in four (module
    docstring; not with ``extra_dose_j_m2``, whose values are per sample).

    Raises :class:`~planning.errors.InputError` naming the bad field and value.
    """
    t_start = time.perf_counter()
    room = validate_room(room)
    stops, dwell = validate_plan(stops_xy, dwell_s)
    levels = check_edge_levels(edge_levels)
    if levels and extra_dose_j_m2 is not None:
        raise InputError("must be 0 when extra_dose_j_m2 is given (its values are per sample)",
                         field="edge_levels", value=edge_levels)
    samples = _samples_for(room, spacing_m, samples)
    outside = np.flatnonzero(~shapely.contains_xy(room, stops[:, 0], stops[:, 1]))
    if len(outside):
        first = int(outside[0])
        raise InputError(
            "lies outside the room", field=f"stops_xy[{first}]", value=tuple(stops[first].tolist())
        )
    vis: dict[int, shapely.Polygon] = {}  # the stops' visibility polygons, for the refinement
    dose, lit = _delivered_dose(room, samples, stops, dwell, lamp, vis)

    threshold = lamp.dose_j_m2
    room_area = float(room.area)
    refined = edge_samples(samples, dose, threshold, lambda s: _delivered_dose(room, s, stops, dwell, lamp, vis)[0],
                           levels)
    samples, dose = refined.samples, refined.dose_j_m2
    ratio = dose / threshold
    coverage_pct, min_ratio, p1_ratio = ratio_stats(ratio, samples.area_m2, room_area)
    under = ratio < 1.0 - DOSE_REL_TOL
    under_geom = under_dosed_geometry(samples, under)
    raster = _min_ratio_raster(samples, ratio)

    extra = None
    cov_x = min_x = p1_x = None
    if extra_dose_j_m2 is not None:
        extra = _extra_dose(extra_dose_j_m2, samples)
        cov_x, min_x, p1_x = ratio_stats((dose + extra) / threshold, samples.area_m2, room_area)

    audit_s = time.perf_counter() - t_start
    log.info(
        "audit: %d samples at %.3g m, %d stops, coverage %.3f %%, min ratio %.3f, %.2f s",
        samples.n_samples,
        samples.spacing_m,
        len(lit),
        coverage_pct,
        min_ratio,
        audit_s,
    )
    return AuditResult(
        spacing_m=samples.spacing_m,
        coverage_pct=coverage_pct,
        min_ratio=min_ratio,
        p1_ratio=p1_ratio,
        under_dosed=under_geom,
        under_dosed_area_m2=float(samples.area_m2[under].sum()),
        room_area_m2=room_area,
        samples_xy=samples.xy,
        dose_j_m2=dose,
        sample_area_m2=samples.area_m2,
        n_samples=samples.n_samples,
        n_stops_lit=int(len(lit)),
        total_dwell_s=float(dwell.sum()),
        audit_s=audit_s,
        raster=raster,
        raster_transform=samples.transform,
        threshold_j_m2=threshold,
        extra_dose_j_m2=extra,
        coverage_pct_with_extra=cov_x,
        min_ratio_with_extra=min_x,
        p1_ratio_with_extra=p1_x,
        edge_levels=levels,
        edge_cells_refined=refined.cells_refined,
        finest_spacing_m=refined.finest_spacing_m,
        samples=samples,
    )


def check_edge_levels(edge_levels: object) -> int:
    """``edge_levels`` as a whole number >= 0, or :class:`InputError`."""
    if isinstance(edge_levels, bool) or not isinstance(edge_levels, numbers.Integral) \
            or not 0 <= int(edge_levels) <= MAX_EDGE_LEVELS:
        raise InputError(f"must be a whole number from 0 to {MAX_EDGE_LEVELS}", field="edge_levels", value=edge_levels)
    return int(edge_levels)


def edge_samples(
    samples: RoomSamples, dose: NDArray[np.float64], threshold: float,
    dose_of: Callable[[RoomSamples], NDArray[np.float64]], levels: int,
) -> EdgeRefinement:
    """The audit's samples refined ``levels`` times along the dose edge (all of them
    as they are when ``levels`` is 0)."""
    from planning.dose.audit_edges import refine_dose_edges

    return refine_dose_edges(samples, dose, threshold, dose_of, levels=levels)


def _min_ratio_raster(samples: RoomSamples, ratio: NDArray[np.float64]) -> NDArray[np.float64]:
    """The least dose ratio of the samples in each cell of the audit grid (NaN: none)."""
    t = samples.transform
    raster = np.full((t.n_rows, t.n_cols), np.inf)
    np.minimum.at(raster, (samples.row, samples.col), ratio)
    raster[np.isinf(raster)] = np.nan
    return raster


def _samples_for(room: shapely.Polygon, spacing_m: float, samples: RoomSamples | None) -> RoomSamples:
    """``samples`` if they were taken from ``room`` at ``spacing_m``, else new ones."""
    if samples is None:
        return sample_room(room, spacing_m)
    if samples.room is not room and not samples.room.equals(room):
        raise InputError("were taken from a different room", field="samples", value=samples)
    if samples.spacing_m != spacing_m:
        raise InputError(
            f"were taken at spacing {samples.spacing_m} m, not {spacing_m} m",
            field="samples",
            value=samples,
        )
    return samples


def stop_visibility(room: shapely.Polygon, p: tuple[float, float], stop: int, cache: dict[K, Any] | None,
                    key: K) -> shapely.Polygon:
    """The exact visibility polygon from ``p`` (of stop ``stop``, named in the error),
    taken from and kept in ``cache[key]`` when a cache is given."""
    if cache is not None:
        vis = cache.get(key)
        if vis is not None:
            return cast(shapely.Polygon, vis)
    try:
        vis = visibility_polygon(room, p)
    except InputError as err:
        raise InputError(err.reason, field=f"stops_xy[{stop}]", value=p) from err
    if cache is not None:
        cache[key] = vis
    return vis


def _delivered_dose(
    room: shapely.Polygon, samples: RoomSamples, stops: NDArray[np.float64], dwell: NDArray[np.float64],
    lamp: LampModel, vis_of: dict[int, shapely.Polygon] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The dose (J/m^2) at every sample from the stops with positive dwell (exact
    visibility polygons, kept in ``vis_of`` by stop when given), and those stops' indices."""
    sx, sy = samples.xy[:, 0], samples.xy[:, 1]
    dose = np.zeros(samples.n_samples)
    lit = np.flatnonzero(dwell > 0)
    for k in lit:
        p = (float(stops[k, 0]), float(stops[k, 1]))
        vis = stop_visibility(room, p, int(k), vis_of, int(k))
        seen = np.flatnonzero(visible_samples(samples, vis))
        d = np.hypot(sx[seen] - p[0], sy[seen] - p[1])
        dose[seen] += dwell[k] * lamp.floor_irradiance_w_m2(d)
    return dose, lit


def _extra_dose(
    extra_dose_j_m2: ArrayLike | Callable[[NDArray[np.float64]], ArrayLike], samples: RoomSamples
) -> NDArray[np.float64]:
    """The extra dose per sample (an array, or a function of the sample points), checked."""
    raw = extra_dose_j_m2(samples.xy) if callable(extra_dose_j_m2) else extra_dose_j_m2
    extra = np.asarray(raw, dtype=np.float64)
    if extra.shape != (samples.n_samples,):
        raise InputError(
            f"must have one value per audit sample ({samples.n_samples})",
            field="extra_dose_j_m2",
            value=extra.shape,
        )
    bad = np.flatnonzero(~np.isfinite(extra) | (extra < 0))
    if len(bad):
        first = int(bad[0])
        raise InputError(
            "must be finite and >= 0", field=f"extra_dose_j_m2[{first}]", value=float(extra[first])
        )
    return extra
