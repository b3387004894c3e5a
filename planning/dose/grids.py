"""Grids for the dose LP: room cells clipped to the room, candidate stops, stop cells, wall pieces.

All grids sit on a lattice of spacing ``eps`` anchored at multiples of ``eps`` in the
map frame (so the same room and spacing always give the same grid).

* :class:`RoomCells`: the lattice squares that meet the room. Squares wholly inside are
  *full* cells, described by their four corners on the shared lattice (so a stop's
  visibility of a corner is computed once for the four cells around it). Squares cut by
  the boundary are clipped to the room; a clipped piece that is not convex (a reflex
  room corner or a small hole inside the square) is split into triangles
  (constrained Delaunay), so every cell is convex and the room is covered exactly.
* :func:`stop_points`: lattice points inside the reachable region (the LP's candidate
  stops).
* :class:`StopCells`: for lower bounds, the lattice squares centred on stop-lattice
  points, intersected with the reachable region (as convex hulls, a superset that stays
  in the room), covering every place the robot can stop; :meth:`StopCells.refine`
  splits chosen cells in four.
* :class:`WallPieces`: the room boundary cut into pieces no longer than the spacing,
  with inward normals (for wall constraints).

Built with shapely 2 array functions; no Python loop over cells.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.errors import InputError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: A clipped piece whose area is this close to its hull's is convex.
CONVEX_REL_TOL = 1e-9
#: Pieces of a clipped cell smaller than this (m^2) are numerical slivers along the
#: cell's edges (seen at 1e-17 m^2): their points lie on neighbouring cells, which are
#: constrained, so they would only add rows that cost dwell and cover nothing.
MIN_PIECE_AREA_M2 = 1e-12


# -- memory, checked before a grid is allocated -------------------------------------
#: Peak bytes per lattice square of :func:`room_cells` (index, coordinate and mask
#: arrays over the bounding box's lattice, boxes of the cut squares), and per lattice
#: point of :func:`stop_points`, measured on the HRI Lab at 0.01-0.0025 m (about 200 and
#: 46 bytes).
ROOM_SQUARE_BYTES = 200
STOP_POINT_BYTES = 48
#: Default cap: a quarter of this machine's memory (2 GiB where it cannot be read).
DEFAULT_MAX_GRID_FRACTION = 0.25
FALLBACK_MAX_GRID_BYTES = 2 * 1024**3


def physical_memory_bytes() -> int | None:
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def default_max_grid_bytes() -> int:
    total = physical_memory_bytes()
    return FALLBACK_MAX_GRID_BYTES if not total else int(total * DEFAULT_MAX_GRID_FRACTION)


def format_bytes(n: float) -> str:
    for unit, size in (("EiB", 1024**6), ("PiB", 1024**5), ("TiB", 1024**4), ("GiB", 1024**3), ("MiB", 1024**2)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n / 1024:.3g} KiB"


@dataclass(frozen=True)
class GridEstimate:
    """A grid about to be built: its lattice size and the memory it would take."""

    what: str  #: e.g. "room cells"
    field: str  #: the setting that sets its spacing
    spacing_m: float
    nx: float  #: lattice size (floats: an absurd spacing gives sizes no int array holds)
    ny: float
    bytes_per: int
    #: The setting's value when the spacing derives from it (the stop search: eps_m / 4).
    value: float | None = None

    @property
    def points(self) -> float:
        return self.nx * self.ny

    @property
    def bytes(self) -> float:
        return self.points * self.bytes_per


def estimate_grid(what: str, field: str, bounds: tuple[float, float, float, float], spacing_m: float,
                  bytes_per: int, *, pad: int = 0, value: float | None = None) -> GridEstimate:
    """The lattice of ``spacing_m`` over ``bounds`` (``pad`` extra lines each way),
    counted in floating point, so that no size overflows."""
    minx, miny, maxx, maxy = bounds
    nx = max(1.0, math.ceil((maxx - minx) / spacing_m + 1.0) if math.isfinite((maxx - minx) / spacing_m)
             else math.inf) + 2 * pad
    ny = max(1.0, math.ceil((maxy - miny) / spacing_m + 1.0) if math.isfinite((maxy - miny) / spacing_m)
             else math.inf) + 2 * pad
    return GridEstimate(what, field, float(spacing_m), float(nx), float(ny), bytes_per, value)


class GridTooLarge(InputError):
    """A grid would take more memory than the cap (``field``: the spacing's setting)."""

    def __init__(self, estimate: GridEstimate, cap_bytes: int, *, cap_field: str = "max_grid_mib",
                 field: str | None = None, file: str | None = None) -> None:
        self.estimate = estimate
        self.cap_bytes = cap_bytes
        e = estimate
        super().__init__(
            f"the {e.what} grid would have {e.points:.3g} points ({e.nx:.3g} x {e.ny:.3g}), about"
            f" {format_bytes(e.bytes)} of memory, more than the cap of {format_bytes(cap_bytes)} ({cap_field});"
            " use a coarser spacing or raise the cap",
            file=file, field=e.field if field is None else field, value=e.spacing_m if e.value is None else e.value,
        )

    def renamed(self, fields: dict[str, str], cap_field: str, *, file: str | None = None) -> GridTooLarge:
        """The same error with the caller's names for the settings (``--eps-m``,
        ``planner.eps_m``) and its file."""
        return GridTooLarge(self.estimate, self.cap_bytes, cap_field=cap_field,
                            field=fields.get(self.estimate.field, self.estimate.field), file=file)


def check_grid_memory(estimates: list[GridEstimate], cap_bytes: int | None = None) -> None:
    """Raise :class:`GridTooLarge` for the first grid whose build would take more than
    ``cap_bytes`` at its peak (default :func:`default_max_grid_bytes`). The grids are
    built one after the other, and most of a build's peak is freed when it ends, so
    each is held to the cap on its own."""
    cap = default_max_grid_bytes() if cap_bytes is None else int(cap_bytes)
    for e in estimates:
        if not e.bytes <= cap:
            raise GridTooLarge(e, cap)
    for e in estimates:
        log.debug("%s grid: %.3g points, about %s", e.what, e.points, format_bytes(e.bytes))


def _lattice(bounds: tuple[float, float, float, float], spacing_m: float) -> tuple[float, float, int, int]:
    minx, miny, maxx, maxy = bounds
    x0 = math.floor(minx / spacing_m) * spacing_m
    y0 = math.floor(miny / spacing_m) * spacing_m
    nx = max(1, math.ceil((maxx - x0) / spacing_m))
    ny = max(1, math.ceil((maxy - y0) / spacing_m))
    return x0, y0, nx, ny


def padded_vertices(polys: NDArray[np.object_]) -> tuple[FloatArray, IntArray]:
    """Exterior vertices (closing point dropped) of each polygon, padded: ``(P, K, 2)``, counts."""
    if len(polys) == 0:
        return np.zeros((0, 3, 2)), np.zeros(0, dtype=np.int64)
    coords, idx = shapely.get_coordinates(shapely.get_exterior_ring(polys), return_index=True)
    counts = np.bincount(idx, minlength=len(polys)).astype(np.int64)
    nv = np.maximum(counts - 1, 0)
    k = max(3, int(nv.max()))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    j = np.arange(k)
    take = starts[:, None] + np.minimum(j[None, :], np.maximum(nv - 1, 0)[:, None])
    verts = coords[np.clip(take, 0, len(coords) - 1)]
    return verts, nv


@dataclass(frozen=True)
class RoomCells:
    """Room cells of spacing ``spacing_m``: full squares ``[0, n_full)`` then clipped pieces."""

    spacing_m: float
    lattice_origin_xy: tuple[float, float]
    full_ij: IntArray  # (F, 2) lattice indices of each full square's lower-left corner
    lattice_xy: FloatArray  # (L, 2) corners of the full squares
    full_corners: IntArray  # (F, 4) indices into lattice_xy, counter-clockwise
    piece_verts: FloatArray  # (C, K, 2) convex pieces, padded
    piece_nv: IntArray  # (C,)
    piece_ij: IntArray  # (C, 2) the lattice square each piece was cut from
    area_m2: FloatArray  # (N,)
    centre_xy: FloatArray  # (N, 2) square centre / piece centroid
    room_area_m2: float

    @property
    def n_full(self) -> int:
        return len(self.full_ij)

    @property
    def cell_ij(self) -> IntArray:
        """Lattice square (i, j) of every cell, (N, 2)."""
        return np.concatenate([self.full_ij, self.piece_ij])

    @property
    def n_cells(self) -> int:
        return len(self.area_m2)

    def vertices(self, idx: IntArray) -> tuple[FloatArray, IntArray]:
        """Padded vertices of cells ``idx`` (any mix of full cells and pieces)."""
        idx = np.asarray(idx, dtype=np.int64)
        k = max(4, self.piece_verts.shape[1])
        out = np.zeros((len(idx), k, 2))
        nv = np.zeros(len(idx), dtype=np.int64)
        full = idx < self.n_full
        fi = idx[full]
        corners = self.lattice_xy[self.full_corners[fi]]
        out[full, :4] = corners
        out[full, 4:] = corners[:, 3:4]
        nv[full] = 4
        pi = idx[~full] - self.n_full
        kp = self.piece_verts.shape[1]
        out[~full, :kp] = self.piece_verts[pi]
        out[~full, kp:] = self.piece_verts[pi][:, kp - 1 : kp]
        nv[~full] = self.piece_nv[pi]
        return out, nv

    def geometries(self, idx: IntArray) -> NDArray[np.object_]:
        """Shapely polygons of cells ``idx``."""
        verts, nv = self.vertices(idx)
        if len(verts) == 0:
            return np.empty(0, dtype=object)
        k = verts.shape[1]
        ring_idx = np.repeat(np.arange(len(nv)), nv)
        flat = verts[np.arange(k)[None, :] < nv[:, None]]
        return cast(NDArray[np.object_], shapely.polygons(shapely.linearrings(flat, indices=ring_idx)))  # one per cell


def _cut_squares(
    room: shapely.Polygon | shapely.MultiPolygon, x0: float, y0: float, nx: int, ny: int, spacing_m: float,
    at: Callable[[NDArray[np.int64]], NDArray[np.float64]],
) -> NDArray[np.int64]:
    """Codes (``i * ny + j``) of the lattice squares the room's boundary passes through
    (square ``(i, j)`` spans ``x0 + at(i) .. x0 + at(i + 1)``, alike in y)."""
    edges = _edges_of(shapely.get_parts(shapely.boundary(room)))
    cand = _squares_near_edges(edges, x0, y0, nx, ny, spacing_m)
    ci, cj = cand // ny, cand % ny
    cbx, cby = x0 + at(ci), y0 + at(cj)
    cboxes = shapely.box(cbx, cby, x0 + at(ci + 1), y0 + at(cj + 1))
    # Squares the boundary passes through: exact, via an STRtree of the boundary edges.
    hit_box, _ = shapely.STRtree(edges).query(cboxes, predicate="intersects")
    hit = np.zeros(len(cand), dtype=bool)
    hit[hit_box] = True
    cut: NDArray[np.int64] = cand[hit]
    return cut


def room_cells(
    room: shapely.Polygon | shapely.MultiPolygon,
    spacing_m: float,
    anchor_m: float | None = None,
    unit_m: float | None = None,
) -> RoomCells:
    """The lattice squares meeting ``room``, clipped to it (convex pieces).

    The lattice starts at a multiple of ``anchor_m`` (default: the spacing); lattice
    lines sit at ``origin + k * unit_m`` (``spacing_m`` a whole multiple of ``unit_m``,
    default equal), computed the same way for every spacing, so grids sharing the anchor
    and the unit nest exactly.
    """
    anchor = spacing_m if anchor_m is None else anchor_m
    unit = spacing_m if unit_m is None else unit_m
    mult = int(round(spacing_m / unit))
    if mult < 1 or abs(mult * unit - spacing_m) > 1e-9 * spacing_m:
        raise ValueError(f"spacing_m = {spacing_m} is not a whole multiple of unit_m = {unit}")

    def at(k: NDArray[np.int64] | int) -> NDArray[np.float64]:
        return np.asarray(k * mult, dtype=np.float64) * unit

    x0 = math.floor(room.bounds[0] / anchor) * anchor
    y0 = math.floor(room.bounds[1] / anchor) * anchor
    nx = max(1, math.ceil((room.bounds[2] - x0) / spacing_m))
    ny = max(1, math.ceil((room.bounds[3] - y0) / spacing_m))
    cut_code = _cut_squares(room, x0, y0, nx, ny, spacing_m, at)
    ii, jj = (g.ravel() for g in np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij"))
    lx, ly = x0 + at(ii), y0 + at(jj)
    hx, hy = x0 + at(ii + 1), y0 + at(jj + 1)
    cut = np.zeros(nx * ny, dtype=bool)
    cut[cut_code] = True
    cx, cy = 0.5 * (lx + hx), 0.5 * (ly + hy)
    inside = ~cut & shapely.contains_xy(room, cx, cy)
    full_sel = np.flatnonzero(inside)
    cut_sel = np.flatnonzero(cut)
    cut_boxes = shapely.box(lx[cut_sel], ly[cut_sel], hx[cut_sel], hy[cut_sel])
    clipped = _clip_to_room(room, cut_boxes, ii[cut_sel], jj[cut_sel], x0, y0, spacing_m)
    # A square touched by the boundary only along its own sides is full.
    c_area = shapely.area(clipped)
    whole = c_area >= shapely.area(cut_boxes) * (1 - 1e-12)
    whole &= shapely.equals(shapely.normalize(clipped), shapely.normalize(cut_boxes))
    full_sel = np.sort(np.concatenate([full_sel, cut_sel[whole]]))
    part_src = cut_sel[~whole]
    pieces, piece_of = _convex_pieces(clipped[~whole])
    piece_ij = np.stack([ii[part_src][piece_of], jj[part_src][piece_of]], axis=1).astype(np.int64)
    # Full squares on the shared lattice.
    fi, fj = ii[full_sel], jj[full_sel]
    corner_i = np.stack([fi, fi + 1, fi + 1, fi], axis=1)
    corner_j = np.stack([fj, fj, fj + 1, fj + 1], axis=1)
    code = corner_i * (ny + 1) + corner_j
    uniq, inv = np.unique(code.ravel(), return_inverse=True)
    lat_xy = np.stack([x0 + at(uniq // (ny + 1)), y0 + at(uniq % (ny + 1))], axis=1)
    verts, nv = padded_vertices(pieces)
    full_area = (hx[full_sel] - lx[full_sel]) * (hy[full_sel] - ly[full_sel])
    area = np.concatenate([full_area, shapely.area(pieces)])
    centres = np.concatenate(
        [np.stack([cx[full_sel], cy[full_sel]], axis=1), shapely.get_coordinates(shapely.centroid(pieces))]
    )
    cells = RoomCells(
        spacing_m=spacing_m,
        lattice_origin_xy=(x0, y0),
        full_ij=np.stack([fi, fj], axis=1).astype(np.int64),
        lattice_xy=lat_xy,
        full_corners=inv.reshape(-1, 4).astype(np.int64),
        piece_verts=verts,
        piece_nv=nv,
        piece_ij=piece_ij,
        area_m2=area,
        centre_xy=centres.reshape(-1, 2),
        room_area_m2=float(room.area),
    )
    log.debug(
        "room cells at %.3f m: %d full, %d pieces, area error %.2e m^2",
        spacing_m,
        cells.n_full,
        len(nv),
        abs(area.sum() - room.area),
    )
    return cells



def split_cells(cells: RoomCells, idx: IntArray, k: int) -> tuple[RoomCells, IntArray]:
    """The ``k x k`` sub-squares of cells ``idx``, each clipped to its cell: a full square's
    sub-squares are full squares, a piece's are its convex intersections with them; and for
    each sub-cell the position in ``idx`` of the cell it came from.

    Sub-square ``(k i + a, k j + b)`` of square ``(i, j)`` lies on the lattice of spacing
    ``spacing_m / k`` from the same origin, so splitting again nests. ``room_area_m2`` is the
    split cells' area."""
    idx = np.asarray(idx, dtype=np.int64)
    if k < 1:
        raise ValueError(f"k = {k}: must be at least 1")
    x0, y0 = cells.lattice_origin_xy
    sub = cells.spacing_m / k
    ab = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), axis=-1).reshape(-1, 2)
    is_full = idx < cells.n_full
    full_pos, piece_pos = np.flatnonzero(is_full), np.flatnonzero(~is_full)
    fij = (cells.full_ij[idx[full_pos]][:, None, :] * k + ab[None, :, :]).reshape(-1, 2)
    full_of = np.repeat(full_pos, k * k)
    pij = (cells.piece_ij[idx[piece_pos] - cells.n_full][:, None, :] * k + ab[None, :, :]).reshape(-1, 2)
    if piece_pos.size:
        polys = cells.geometries(idx[piece_pos])
        boxes = shapely.box(x0 + pij[:, 0] * sub, y0 + pij[:, 1] * sub,
                            x0 + (pij[:, 0] + 1) * sub, y0 + (pij[:, 1] + 1) * sub)
        clipped = shapely.intersection(boxes, np.repeat(polys, k * k))
        pieces, of = _convex_pieces(clipped)
        pij = pij[of]
        piece_of = np.repeat(piece_pos, k * k)[of]
    else:
        pieces = np.empty(0, dtype=object)
        pij = np.zeros((0, 2), dtype=np.int64)
        piece_of = np.zeros(0, dtype=np.int64)
    corner_i = np.stack([fij[:, 0], fij[:, 0] + 1, fij[:, 0] + 1, fij[:, 0]], axis=1)
    corner_j = np.stack([fij[:, 1], fij[:, 1], fij[:, 1] + 1, fij[:, 1] + 1], axis=1)
    width = int(corner_j.max(initial=0)) + 2
    uniq, inv = np.unique((corner_i * width + corner_j).ravel(), return_inverse=True)
    lat_xy = np.stack([x0 + (uniq // width) * sub, y0 + (uniq % width) * sub], axis=1)
    verts, nv = padded_vertices(pieces)
    full_centre = np.stack([x0 + (fij[:, 0] + 0.5) * sub, y0 + (fij[:, 1] + 0.5) * sub], axis=1)
    area = np.concatenate([np.full(len(fij), sub * sub), shapely.area(pieces)])
    centres = np.concatenate([full_centre.reshape(-1, 2),
                              shapely.get_coordinates(shapely.centroid(pieces)).reshape(-1, 2)])
    split = RoomCells(
        spacing_m=sub,
        lattice_origin_xy=(x0, y0),
        full_ij=fij.astype(np.int64),
        lattice_xy=lat_xy.reshape(-1, 2),
        full_corners=inv.reshape(-1, 4).astype(np.int64),
        piece_verts=verts,
        piece_nv=nv,
        piece_ij=pij.astype(np.int64),
        area_m2=area,
        centre_xy=centres,
        room_area_m2=float(area.sum()),
    )
    return split, np.concatenate([full_of, piece_of]).astype(np.int64)

#: Squares per side of the tiles the room is pre-cut into before clipping squares.
_TILE = 32


def _squares_near_edges(
    edges: NDArray[np.object_], x0: float, y0: float, nx: int, ny: int, spacing_m: float
) -> IntArray:
    """Codes (i * ny + j) of every square within one square of a boundary edge.

    Each edge is sampled at a quarter of the spacing: a square the edge passes through
    is then within a quarter square of a sample, so inside the 3 x 3 block around the
    sample's square.
    """
    coords = shapely.get_coordinates(edges).reshape(-1, 2, 2)
    a, b = coords[:, 0], coords[:, 1]
    length = np.hypot(*(b - a).T)
    n = np.maximum(1, np.ceil(length / (0.25 * spacing_m))).astype(np.int64) + 1
    src = np.repeat(np.arange(len(a)), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    f = (np.arange(int(n.sum())) - np.repeat(first, n)) / (n[src] - 1)
    p = a[src] + (b - a)[src] * f[:, None]
    si = np.floor((p[:, 0] - x0) / spacing_m).astype(np.int64)
    sj = np.floor((p[:, 1] - y0) / spacing_m).astype(np.int64)
    di, dj = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
    ai = (si[:, None] + di.ravel()[None, :]).ravel()
    aj = (sj[:, None] + dj.ravel()[None, :]).ravel()
    ok = (ai >= 0) & (ai < nx) & (aj >= 0) & (aj < ny)
    return np.unique(ai[ok] * ny + aj[ok])


def _clip_to_room(
    room: BaseGeometry,
    boxes: NDArray[np.object_],
    ii: IntArray,
    jj: IntArray,
    x0: float,
    y0: float,
    spacing_m: float,
) -> NDArray[np.object_]:
    """``boxes & room``, fast: the room is first cut into lattice-aligned tiles."""
    ti, tj = ii // _TILE, jj // _TILE
    code = ti * (int(jj.max(initial=0)) // _TILE + 1) + tj
    uniq, inv = np.unique(code, return_inverse=True)
    first = np.unique(code, return_index=True)[1]
    tx = x0 + ti[first] * _TILE * spacing_m
    ty = y0 + tj[first] * _TILE * spacing_m
    tile_size = _TILE * spacing_m
    pad = 1e-9
    tiles = shapely.box(tx - pad, ty - pad, tx + tile_size + pad, ty + tile_size + pad)
    local = shapely.intersection(tiles, room)
    return shapely.intersection(boxes, local[inv])


def _edges_of(lines: NDArray[np.object_]) -> NDArray[np.object_]:
    coords, idx = shapely.get_coordinates(lines, return_index=True)
    same = idx[1:] == idx[:-1]
    a, b = coords[:-1][same], coords[1:][same]
    return cast(NDArray[np.object_], shapely.linestrings(np.stack([a, b], axis=1)))  # one per pair


def _convex_pieces(geoms: NDArray[np.object_]) -> tuple[NDArray[np.object_], IntArray]:
    """Split clipped squares into convex polygons; returns pieces and their source index."""
    parts, src = shapely.get_parts(geoms, return_index=True)
    poly = shapely.get_type_id(parts) == 3
    parts, src = parts[poly], src[poly]
    area = shapely.area(parts)
    keep = area > MIN_PIECE_AREA_M2  # clipping leaves zero-area slivers along cell edges
    parts, src, area = parts[keep], src[keep], area[keep]
    hull = shapely.convex_hull(parts)
    convex = (shapely.get_num_interior_rings(parts) == 0) & (area >= shapely.area(hull) * (1 - CONVEX_REL_TOL))
    out = [hull[convex]]
    out_src = [src[convex]]
    if np.any(~convex):
        tri, tsrc = shapely.get_parts(shapely.constrained_delaunay_triangles(parts[~convex]), return_index=True)
        tri_area = shapely.area(tri)
        ok = tri_area > MIN_PIECE_AREA_M2
        out.append(tri[ok])
        out_src.append(src[~convex][tsrc[ok]])
    return np.concatenate(out), np.concatenate(out_src).astype(np.int64)


def stop_points(
    reachable: BaseGeometry, spacing_m: float, offset_xy: tuple[float, float] = (0.0, 0.0)
) -> FloatArray:
    """Lattice points (spacing ``spacing_m``, shifted by ``offset_xy``) in the closed
    reachable region, (n, 2)."""
    if reachable.is_empty:
        return np.zeros((0, 2))
    x0, y0, nx, ny = _lattice(reachable.bounds, spacing_m)
    x0 += offset_xy[0] - spacing_m
    y0 += offset_xy[1] - spacing_m
    nx += 2
    ny += 2
    ii, jj = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    x = x0 + ii.ravel() * spacing_m
    y = y0 + jj.ravel() * spacing_m
    inside = shapely.intersects_xy(reachable, x, y)
    return np.stack([x[inside], y[inside]], axis=1)


#: A ring vertex turning by more than this (degrees) is a corner, always a ring point.
RING_CORNER_DEG = 30.0


def ring_points(region: BaseGeometry, spacing_m: float) -> FloatArray:
    """Points along the boundary of ``region`` (every ring, holes included), (n, 2): each
    corner (a vertex turning by more than ``RING_CORNER_DEG``), and between two corners
    points at equal steps of at least ``spacing_m`` along the ring (none where the corners
    are closer than that, which two corners, or points of two rings, may be); a ring
    without corners gets equal steps from its first vertex."""
    out: list[FloatArray] = []
    for ring in shapely.get_parts(shapely.boundary(region)):  # loop over rings, vectorized along each
        xy = shapely.get_coordinates(ring)[:-1]  # closed: the last vertex repeats the first
        step = np.roll(xy, -1, axis=0) - xy
        xy = xy[np.hypot(step[:, 0], step[:, 1]) > 1e-12]  # a repeated vertex would hide a corner
        if len(xy) < 2:
            continue
        seg = np.roll(xy, -1, axis=0) - xy
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        at = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])  # distance of each vertex along the ring
        length = float(seg_len.sum())
        before = np.roll(seg, 1, axis=0)
        turn = np.abs(np.arctan2(before[:, 0] * seg[:, 1] - before[:, 1] * seg[:, 0],
                                 (before * seg).sum(axis=1)))
        corner_at = at[turn > np.radians(RING_CORNER_DEG)]
        if corner_at.size == 0:
            corner_at = at[:1]
        gap = np.diff(np.concatenate([corner_at, [corner_at[0] + length]]))
        n = np.maximum(1, np.floor(gap / spacing_m + 1e-9).astype(np.int64))
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        d = np.repeat(corner_at, n) + k * np.repeat(gap / n, n)
        out.append(shapely.get_coordinates(shapely.line_interpolate_point(ring, np.mod(d, length))))
    return np.concatenate(out) if out else np.zeros((0, 2))


@dataclass(frozen=True)
class StopCells:
    """A cover of the reachable region by squares (centre, half side) clipped to it.

    ``verts``/``nv`` are the convex hulls of ``square & reachable``: every stop the robot
    can make lies in the hull of the square that contains it.
    """

    centre_xy: FloatArray  # (n, 2) square centres
    half_m: FloatArray  # (n,) half side of each square
    verts: FloatArray  # (n, K, 2)
    nv: IntArray  # (n,)

    @property
    def n(self) -> int:
        return len(self.half_m)

    def geometries(self, idx: IntArray | None = None) -> NDArray[np.object_]:
        """The hulls as shapely polygons."""
        idx = np.arange(self.n) if idx is None else np.asarray(idx, dtype=np.int64)
        verts, nv = self.verts[idx], self.nv[idx]
        flat = verts[np.arange(verts.shape[1])[None, :] < nv[:, None]]
        rings = shapely.linearrings(flat, indices=np.repeat(np.arange(len(idx)), nv))
        return cast(NDArray[np.object_], shapely.polygons(rings))  # one per hull

    def refine(self, idx: IntArray, reachable: BaseGeometry) -> tuple[StopCells, IntArray]:
        """Split cells ``idx`` in four; returns the new cover and the indices of the children."""
        idx = np.unique(np.asarray(idx, dtype=np.int64))
        keep = np.ones(self.n, dtype=bool)
        keep[idx] = False
        q = self.half_m[idx] / 2
        offs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
        cc = (self.centre_xy[idx][:, None, :] + offs[None, :, :] * q[:, None, None]).reshape(-1, 2)
        hh = np.repeat(q, 4)
        child = _clip_squares(cc, hh, reachable)
        kv = max(self.verts.shape[1], child.verts.shape[1])
        merged = StopCells(
            centre_xy=np.concatenate([self.centre_xy[keep], child.centre_xy]),
            half_m=np.concatenate([self.half_m[keep], child.half_m]),
            verts=np.concatenate([_pad(self.verts[keep], kv), _pad(child.verts, kv)]),
            nv=np.concatenate([self.nv[keep], child.nv]),
        )
        return merged, np.arange(int(keep.sum()), merged.n, dtype=np.int64)


def _pad(verts: FloatArray, k: int) -> FloatArray:
    if verts.shape[1] >= k:
        return verts
    extra = np.repeat(verts[:, -1:, :], k - verts.shape[1], axis=1)
    return np.concatenate([verts, extra], axis=1)


def _clip_squares(centre_xy: FloatArray, half_m: FloatArray, reachable: BaseGeometry) -> StopCells:
    boxes = shapely.box(
        centre_xy[:, 0] - half_m, centre_xy[:, 1] - half_m, centre_xy[:, 0] + half_m, centre_xy[:, 1] + half_m
    )
    shapely.prepare(reachable)
    touch = shapely.intersects(reachable, boxes)
    sel = np.flatnonzero(touch)
    clip = shapely.intersection(boxes[sel], reachable)
    area = shapely.area(clip)
    ok = area > 0
    sel, clip = sel[ok], clip[ok]
    hull = shapely.convex_hull(clip)
    verts, nv = padded_vertices(hull)
    return StopCells(centre_xy=centre_xy[sel], half_m=half_m[sel], verts=verts, nv=nv)


def stop_cells(reachable: BaseGeometry, spacing_m: float) -> StopCells:
    """Squares of side ``spacing_m`` centred on the stop lattice, clipped to ``reachable``."""
    if reachable.is_empty:
        return StopCells(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3, 2)), np.zeros(0, dtype=np.int64))
    x0, y0, nx, ny = _lattice(reachable.bounds, spacing_m)
    ii, jj = np.meshgrid(np.arange(-1, nx + 2), np.arange(-1, ny + 2), indexing="ij")
    c = np.stack([x0 + ii.ravel() * spacing_m, y0 + jj.ravel() * spacing_m], axis=1)
    return _clip_squares(c, np.full(len(c), spacing_m / 2), reachable)


@dataclass(frozen=True)
class WallPieces:
    """The room boundary cut into straight pieces, each with its inward unit normal."""

    a_xy: FloatArray  # (W, 2)
    b_xy: FloatArray  # (W, 2)
    normal_xy: FloatArray  # (W, 2) pointing into the room
    length_m: FloatArray  # (W,)

    @property
    def n(self) -> int:
        return len(self.length_m)

    def vertices(self, idx: IntArray) -> tuple[FloatArray, IntArray]:
        """The pieces as two-vertex "cells", padded to three vertices."""
        a, b = self.a_xy[idx], self.b_xy[idx]
        return np.stack([a, b, b], axis=1), np.full(len(idx), 2, dtype=np.int64)


def wall_pieces(room: shapely.Polygon | shapely.MultiPolygon, spacing_m: float) -> WallPieces:
    """Boundary pieces no longer than ``spacing_m`` (each edge cut in equal parts)."""
    oriented = shapely.orient_polygons(room, exterior_cw=False)  # interior on the left of every ring
    lines = shapely.get_parts(shapely.boundary(oriented))
    coords, idx = shapely.get_coordinates(lines, return_index=True)
    same = idx[1:] == idx[:-1]
    a, b = coords[:-1][same], coords[1:][same]
    e = b - a
    length = np.hypot(e[:, 0], e[:, 1])
    ok = length > 0
    a, e, length = a[ok], e[ok], length[ok]
    parts = np.maximum(1, np.ceil(length / spacing_m - 1e-9)).astype(np.int64)
    src = np.repeat(np.arange(len(a)), parts)
    first = np.concatenate([[0], np.cumsum(parts)[:-1]])
    k = np.arange(int(parts.sum())) - np.repeat(first, parts)
    f0 = k / parts[src]
    f1 = (k + 1) / parts[src]
    pa = a[src] + e[src] * f0[:, None]
    pb = a[src] + e[src] * f1[:, None]
    n = np.stack([-e[src, 1], e[src, 0]], axis=1) / length[src, None]
    return WallPieces(a_xy=pa, b_xy=pb, normal_xy=n, length_m=length[src] / parts[src])
