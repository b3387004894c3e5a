"""The floor LP's elements: its rows (room cells, optionally wall pieces) and its
candidate stops with their views (:class:`Floor`, made by :func:`build_floor`); new
candidates next to the stops in use (:meth:`Floor.refine`) or anywhere on a finer
lattice (:meth:`Floor.search`); a plan's guaranteed dose on every row, certified in bulk
by the coarse cells (:meth:`Floor.plan_dose_ratio`).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from shapely.geometry.base import BaseGeometry

from planning.dose import disc_sight, grids, sight
from planning.dose.irradiance import (
    PAIR_BLOCK,
    cell_irradiance,
    cell_irradiance_bound,
    robust_wall_irradiance_w_m2,
    wall_irradiance,
)
from planning.dose.lamp import LampModel
from planning.dose.plan_types import EmptyRoomError, PlanSettings, Progress, Region, notify
from planning.errors import GeometryError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Spacing of the coarse cells that certify most fine cells at once (m).
COARSE_M = 0.1
#: Share of the dual weight the search scores against (its heaviest rows).
SEARCH_DUAL_SHARE = 0.95
#: Boundary-point nudge into its cell for lower-bound constraint points (m).
NUDGE_M = 1e-6
#: Stops whose columns the plan's row check computes in one call (it loops over stops
#: otherwise, each call paying the sight set-up again).
COLUMN_BATCH = 32
#: Ring candidates (:meth:`Floor.add_ring`) lie this far inside the reachable region (m):
#: its boundary has no clearance to spare (where it rounds a corner it is a polygon whose
#: chords pass up to half a millimetre closer to the corner than the robot radius).
RING_INSET_M = 0.01
#: A ring candidate closer than this share of the ring's spacing to another candidate is
#: left out.
RING_MIN_GAP_SHARE = 0.5


@dataclass
class Floor:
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
    n_ring: int = 0  # candidates added along the reachable region's boundary (add_ring)
    open_room: bool | None = None  # decided by the first generation on this floor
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
            new = disc_sight.disc_views(self.views, self.delta_m, self.reflex_xy, which=missing)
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

    @property
    def lattice_m(self) -> float:
        """The spacing of the first candidates' lattice (``eps_m``; ring candidates carry
        their own spacing, which may be larger)."""
        lattice = self.spacing_m[: self.n_lattice] if self.n_lattice else self.spacing_m
        return float(lattice.max())

    def _key(self, xy: FloatArray) -> list[tuple[int, int]]:
        quantum = self.lattice_m / 2**self.refine_levels
        if self.search_m is not None:
            quantum = min(quantum, self.search_m)
        q = np.round(xy / (quantum / 2)).astype(np.int64)
        return [(int(a), int(b)) for a, b in q]

    def refine(self, active: IntArray) -> IntArray:
        """Add the half-spacing lattice neighbours of the ``active`` stops (in the reachable
        region, not yet candidates); returns their indices."""
        base = self.lattice_m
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

    def add_ring(self, spacing_m: float, others: IntArray) -> IntArray:
        """Candidates along the reachable region's boundary, moved ``RING_INSET_M`` inside
        (:func:`grids.ring_points`: the corners, and at least ``spacing_m`` apart between
        them), each at least ``RING_MIN_GAP_SHARE * spacing_m`` from the candidates
        ``others`` (the ring already there among them); they are added, their indices
        returned.

        A stop on that boundary is as close to the walls as the robot can come: the
        cells along the walls and in the corners, the dearest ones of an open room, are
        dosed best from there, and the lattice reaches it only where it happens to fall."""
        inner = shapely.buffer(self.reachable, -RING_INSET_M, join_style="mitre")
        if inner.is_empty:
            return np.zeros(0, dtype=np.int64)
        xy = grids.ring_points(inner, spacing_m)
        xy = xy[shapely.intersects_xy(self.reachable, xy[:, 0], xy[:, 1])]
        # Not next to a candidate already there (a lattice point near the boundary): two
        # stops that close are one stop to a robot that arrives within its tolerance.
        if len(xy) and len(others):
            gap, _ = cKDTree(self.stops[others]).query(xy)
            xy = xy[gap >= RING_MIN_GAP_SHARE * spacing_m]
        if len(xy) == 0:
            return np.zeros(0, dtype=np.int64)
        self.known.update(self._key(xy))
        born = self._add_stops(xy, np.full(len(xy), spacing_m), refined=True)
        self.n_ring += born.size
        return born

    def coarse_lattice(self, stride: int) -> BoolArray:
        """Which candidates are on the sub-lattice of every ``stride``-th lattice point in
        both directions (the stops after the lattice are not)."""
        out = np.zeros(self.n_stops, dtype=bool)
        lat = self.stops[: self.n_lattice]
        if lat.size == 0:
            return out
        ij = np.rint((lat - lat.min(axis=0)) / self.lattice_m).astype(np.int64)
        out[: self.n_lattice] = (ij[:, 0] % stride == 0) & (ij[:, 1] % stride == 0)
        return out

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
        pts = self._search_pool(self.search_m)
        support = duals > 1e-12
        rows, y = lp_rows[support], duals[support]
        if rows.size == 0 or len(pts) == 0:
            return np.zeros(0, dtype=np.int64)
        # The duals are concentrated: score against the heaviest rows that hold
        # SEARCH_DUAL_SHARE of their sum (the estimate only proposes; pricing decides).
        order = np.argsort(-y, kind="stable")
        n_top = int(np.searchsorted(np.cumsum(y[order]), SEARCH_DUAL_SHARE * y.sum())) + 1
        rows, y = rows[order[:n_top]], y[order[:n_top]]
        score = self._search_scores(rows, y, pts)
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

    def _search_pool(self, spacing_m: float) -> FloatArray:
        """The search lattice's points that are not candidates yet (made the first time:
        the lattice of ``spacing_m`` over the reachable region, without the candidates)."""
        if self.search_xy is None:
            pool = grids.stop_points(self.reachable, spacing_m)
            keep = np.array([k not in self.known for k in self._key(pool)], dtype=bool)  # loop over points: dedupe
            self.search_xy = pool[keep]
            self.row_view = np.full(self.n_rows, -1, dtype=np.int64)
        return self.search_xy

    def _views_of_rows(self, rows: IntArray, inner: FloatArray) -> tuple[sight.ViewSet, IntArray]:
        """The views from the inner points ``inner`` of ``rows`` and their indices (built
        the first time a row is scored, then cached)."""
        if self.row_view is None:
            raise RuntimeError("no row views after making the search pool")
        todo = np.flatnonzero(self.row_view[rows] < 0)
        if todo.size:
            v = sight.build_views(self.boundary, inner[todo])
            base = 0 if self.row_views is None else self.row_views.n_views
            self.row_views = v if self.row_views is None else self.row_views.concat(v)
            self.row_view[rows[todo]] = base + np.arange(todo.size)
        if self.row_views is None:
            raise RuntimeError("no row views after building them")
        return self.row_views, self.row_view[rows]

    def _search_scores(self, rows: IntArray, y: FloatArray, pts: FloatArray) -> FloatArray:
        """Each search point's estimated dual-weighted dose ``y . A[:, u] / r`` over
        ``rows`` (sight from the rows' inner points, dose as at the inner point)."""
        inner = self._inner_points(rows)
        row_views, vi = self._views_of_rows(rows, inner)
        wall = rows >= self.cells.n_cells
        normal = np.zeros((len(rows), 2))
        if np.any(wall):
            if self.walls is None:
                raise RuntimeError("a wall row without wall pieces")
            normal[wall] = self.walls.normal_xy[rows[wall] - self.cells.n_cells]
        score = np.zeros(len(pts))
        step = max(1, PAIR_BLOCK // len(rows))
        for p0 in range(0, len(pts), step):
            q = pts[p0 : p0 + step]
            dx = q[None, :, 0] - inner[:, 0, None]
            dy = q[None, :, 1] - inner[:, 1, None]
            d = np.hypot(dx, dy)
            seen = sight.points_visible(row_views, vi[:, None], q[None, :, 0], q[None, :, 1], strict=False)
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
        return score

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
        are at least ``1 - tol`` where certified by the coarse cells, exact elsewhere).

        The stops' columns are cached; those not yet known are computed for
        :data:`COLUMN_BATCH` stops at a time (each entry depends only on its stop and row,
        so a batch gives the same values as one stop at a time)."""
        active = np.flatnonzero(t > 0)
        dose = np.zeros(self.n_rows)
        open_rows = cand
        if self.coarse is not None:
            if self.coarse_square is None or self.fine_square is None:
                raise RuntimeError("a coarse grid without its square maps")
            self._coarse_columns(active)
            sq = np.zeros(self.n_squares)
            for u in active:  # loop over stops, vectorized over cells
                sq += t[u] * self.coarse_cols[int(u)]
            fl_rows = cand[cand < self.cells.n_cells]
            ok = sq[self.fine_square[fl_rows]] >= 1.0 - tol
            dose[fl_rows[ok]] = sq[self.fine_square[fl_rows[ok]]]
            open_rows = np.concatenate([fl_rows[~ok], cand[cand >= self.cells.n_cells]])
        self._fine_columns(active, open_rows)
        for u in active:
            dose[open_rows] += t[u] * self.fine_cols[int(u)][open_rows]
        return dose

    def _coarse_columns(self, stops: IntArray) -> None:
        """The coarse squares' guaranteed dose / r from each of ``stops`` not yet cached.

        A fine cell lies in its coarse piece: the disc's hull with it lies in the hull with
        the piece, and it is no farther: the piece's value bounds it."""
        if self.coarse is None or self.coarse_square is None:
            raise RuntimeError("coarse columns without a coarse grid")
        r = self.lamp.dose_j_m2
        new = np.array([u for u in stops if int(u) not in self.coarse_cols], dtype=np.int64)
        every = np.arange(self.coarse.n_cells)
        for b0 in range(0, new.size, COLUMN_BATCH):
            batch = new[b0 : b0 + COLUMN_BATCH]
            e = cell_irradiance(*self.sight_views(batch), self.coarse, every, self.lamp,
                                position_error_m=self.delta_m)
            for k, u in enumerate(batch):
                col = np.full(self.n_squares, np.inf)
                np.minimum.at(col, self.coarse_square, e[k] / r)
                self.coarse_cols[int(u)] = col

    def _fine_columns(self, stops: IntArray, rows: IntArray) -> None:
        """The guaranteed dose / r of ``rows`` from each of ``stops``, where not cached:
        the stops seen for the first time over all ``rows``, in batches; each other stop
        over the rows it lacks (they differ from stop to stop: a batch over their union
        would compute what the stops have already)."""
        r = self.lamp.dose_j_m2
        new = [int(u) for u in stops if int(u) not in self.fine_cols]
        for u in new:
            self.fine_cols[u] = np.full(self.n_rows, np.nan)
        for b0 in range(0, len(new) if rows.size else 0, COLUMN_BATCH):
            batch = np.array(new[b0 : b0 + COLUMN_BATCH], dtype=np.int64)
            values = self.block(batch, rows) / r
            for k, u in enumerate(batch):
                self.fine_cols[int(u)][rows] = values[k]
        fresh = set(new)
        for u in stops:
            if int(u) in fresh:
                continue
            col = self.fine_cols[int(u)]
            missing = rows[np.isnan(col[rows])]
            if missing.size:
                col[missing] = self.block(np.array([u]), missing)[0] / r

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
    spare (what :func:`disc_sight.disc_views` needs). Stops in the reachable region keep
    the robot radius clear of walls, which :class:`PlanSettings` keeps above ``delta``;
    this drops what the reachable region's polygonal erosion let slip closer."""
    if delta_m <= 0 or len(xy) == 0:
        return np.ones(len(xy), dtype=bool)
    return disc_sight.view_clearance_m(shapely.boundary(room), xy) > delta_m * (1 + 1e-6) + 1e-6


def build_floor(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None,
    *, delta_m: float = 0.0,
) -> Floor:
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
    notify(progress, "grids", 1.0)
    boundary = sight.Boundary.from_polygon(room)
    views = sight.build_views(boundary, stops)
    reflex = disc_sight.reflex_vertices(room) if delta_m > 0 else None
    t2 = time.perf_counter()
    notify(progress, "views", 1.0)
    log.info("grids: %d room cells, %d stops (%.2f s); views %.2f s", cells.n_cells, len(stops), t1 - t0, t2 - t1)
    fl = Floor(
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


def unseen_cells(fl: Floor, doseable: BoolArray) -> tuple[BaseGeometry, float]:
    bad = np.flatnonzero(~doseable[: fl.cells.n_cells])
    if bad.size == 0:
        return shapely.Polygon(), 0.0
    geom = shapely.union_all(fl.cells.geometries(bad))
    return geom, 100.0 * float(fl.cells.area_m2[bad].sum()) / fl.cells.room_area_m2
