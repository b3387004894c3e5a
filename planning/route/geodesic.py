"""Geodesic (shortest) paths inside a polygonal region with holes.

The region is the robot's reachable region: a closed shapely ``Polygon`` or
``MultiPolygon`` (the room eroded by the robot radius, furniture as holes). A
shortest path between two points of it is a polyline that bends only at *reflex*
vertices of the free region (shell vertices with an interior angle above 180 degrees,
and the convex corners of holes), and at every bend it is tangent to the boundary.
So shortest paths are shortest paths in the *visibility graph* whose nodes are the
reflex vertices and the query points, with an edge ``u-v`` weighted ``|u - v|``
whenever the segment ``[u, v]`` lies in the region.

Visibility of a segment ``[u, v]`` (closed region: touching the boundary is allowed,
which every path around a corner does):

1. no boundary edge crosses it properly (interiors meet transversally, with a
   tolerance of ``_TOL_M`` so that grazing a corner is not a crossing);
2. at every boundary vertex lying on its open interior, both directions of the
   segment point into the (closed) free angular sector at that vertex (where rings
   touch at a vertex: free for every ring of one polygon, for some polygon);
3. its midpoint is in the region.

Between two boundary contacts a segment is wholly inside or wholly outside, and (1)
and (2) guarantee the pieces on both sides of every contact are inside, so (3)
decides for all of it. Candidate pairs are tested vectorized: each ring is cut into
groups of a few consecutive edges with a bounding box, a separating-axis test of
segments against group boxes selects the (segment, edge) pairs to test exactly.

Before the exact test, a coarse raster of cells surely outside the region (filled with
OpenCV, grown by two cells) rejects most blocked segments from a few sample points
each; it can only say "blocked", never "visible".

Reflex nodes are moved ``clearance_m`` into the free region along the corner's
bisector, so paths pass a hair beside corners instead of through them; visibility is
tested for the moved nodes against the true boundary, so every edge of the graph is
inside the region. Only edges *tangent* at their reflex end(s) can be on a shortest
path; the others are dropped before the (costly) visibility test.

Shortest paths: :func:`scipy.sparse.csgraph.dijkstra` from all query points at once on
a directed graph of reflex-reflex edges (both ways) and query -> reflex edges, then
one min-plus step over the reflex -> query edges; a direct query-query segment is
used when visible (a shortest path never bends at a query point). Paths are rebuilt
from the predecessor arrays.

Points in another component of the region than a given point get ``inf``; points
outside the region (farther than :data:`SNAP_M`) are unreachable from everything.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.polygon import orient

from planning.errors import GeometryError, InputError, PlanningError, RoomError

log = logging.getLogger(__name__)

#: Query points outside the region but at most this far (m) from it are moved onto it.
SNAP_M = 1e-6
#: Contact tolerance (m): closer than this to a segment counts as touching it.
_TOL_M = 1e-10
#: Tolerance of the midpoint-in-region test (m).
_MID_TOL_M = 1e-9
#: Slack (m) of the tangency test (signed distances from a line through a node).
_TANGENT_EPS_M = 1e-12
#: Relative slack of the angular (cross product) tests on unit vectors.
_ANG_EPS = 1e-9
#: A turn (cross product of unit edge vectors) below ``-_REFLEX_EPS`` is a reflex vertex.
_REFLEX_EPS = 1e-12
#: Consecutive edges per group (one bounding box each) in the visibility prefilter.
_GROUP_EDGES = 8
#: Cells of the rejection raster along the region's longer side.
_RASTER_CELLS = 512
#: Spacing (cells) of the sample points a segment is checked at on the raster.
_SAMPLE_CELLS = 6
#: Segment x group cells evaluated per numpy chunk.
_CHUNK_CELLS = 1_000_000
#: Segment x edge pairs tested exactly per numpy chunk.
_CHUNK_PAIRS = 1_000_000

FloatArray = NDArray[np.float64]
Region = shapely.Polygon | shapely.MultiPolygon
#: Vertex contacts: segment, vertex place, polygon, forward / backward direction free.
_Contacts = tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]
]


def _cross(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray) -> FloatArray:
    return ax * by - ay * bx


def _polygons(region: Region) -> list[shapely.Polygon]:
    if isinstance(region, shapely.Polygon):
        return [region]
    return list(region.geoms)


def _validate_region(region: object) -> Region:
    if not isinstance(region, (shapely.Polygon, shapely.MultiPolygon)):
        raise RoomError(
            "must be a shapely Polygon or MultiPolygon", field="region", value=type(region).__name__
        )
    if region.is_empty:
        raise RoomError("is empty", field="region", value=region.wkt[:60])
    if not region.is_valid:
        raise RoomError(
            f"is not a valid polygon ({shapely.is_valid_reason(region)})",
            field="region",
            value=region.wkt[:60],
        )
    return region


def as_points_xy(points_xy: ArrayLike, *, field: str) -> FloatArray:
    """``points_xy`` as a finite (k, 2) float array, or :class:`InputError` naming ``field``."""
    try:
        pts = np.asarray(points_xy, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(f"not numeric ({err})", field=field, value=points_xy) from err
    if pts.ndim == 1 and pts.size == 0:
        pts = pts.reshape(0, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError("must be an (n, 2) array of x, y", field=field, value=pts.shape)
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise InputError("must be finite", field=f"{field}[{bad}]", value=pts[bad].tolist())
    return pts


def _expand(
    start: NDArray[np.int64], count: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Ranges ``start[h] .. start[h] + count[h] - 1`` flattened: (owner h, index)."""
    owner = np.repeat(np.arange(len(start)), count)
    first = np.cumsum(count) - count
    index = np.repeat(start, count) + (np.arange(int(count.sum())) - np.repeat(first, count))
    return owner, index


@dataclass(frozen=True, eq=False)
class _Boundary:
    """All ring edges, oriented so that the free region lies on the left of each.

    Edges are grouped (``_GROUP_EDGES`` consecutive edges of one ring) and groups are
    grouped again (``_GROUP_EDGES`` consecutive groups of one ring), each with a
    bounding box, for the visibility prefilter.
    """

    a: FloatArray  # (E, 2) edge start = the vertex
    b: FloatArray  # (E, 2) edge end = the next vertex
    p: FloatArray  # (E, 2) the vertex before ``a``
    length: FloatArray  # (E,) |b - a|
    group_start: NDArray[np.int64]  # (G,) first edge of each group
    group_count: NDArray[np.int64]  # (G,) edges in each group
    group_lo: FloatArray  # (G, 2) bounding box
    group_hi: FloatArray  # (G, 2)
    super_start: NDArray[np.int64]  # (S,) first group of each super-group
    super_count: NDArray[np.int64]  # (S,) groups in each super-group
    super_lo: FloatArray  # (S, 2)
    super_hi: FloatArray  # (S, 2)
    normal: FloatArray  # (E, 2) unit left normal of each edge
    offset: FloatArray  # (E,) normal . a
    place: NDArray[np.int64]  # (E,) same number for vertices at the same point
    component: NDArray[np.int64]  # (E,) which polygon of the region the edge bounds

    @classmethod
    def of(cls, region: Region) -> _Boundary:
        a_parts: list[FloatArray] = []
        starts: list[int] = []
        counts: list[int] = []
        super_starts: list[int] = []
        super_counts: list[int] = []
        offset = 0
        component: list[NDArray[np.int64]] = []
        for n_poly, poly in enumerate(_polygons(region)):
            poly = orient(poly, sign=1.0)  # shells CCW, holes CW: free side on the left
            for ring in (poly.exterior, *poly.interiors):
                xy = np.asarray(ring.coords, dtype=np.float64)[:-1, :2]
                xy = xy[np.any(xy != np.roll(xy, 1, axis=0), axis=1)]  # repeated vertices
                m = len(xy)
                if m < 3:
                    continue
                a_parts.append(xy)
                component.append(np.full(m, n_poly, dtype=np.int64))
                ring_groups = list(range(0, m, _GROUP_EDGES))
                for n_grp in range(0, len(ring_groups), _GROUP_EDGES):
                    super_starts.append(len(starts) + n_grp)
                    super_counts.append(min(_GROUP_EDGES, len(ring_groups) - n_grp))
                for s in ring_groups:
                    starts.append(offset + s)
                    counts.append(min(_GROUP_EDGES, m - s))
                offset += m
        a = np.concatenate(a_parts)
        b = np.concatenate([np.roll(xy, -1, axis=0) for xy in a_parts])
        p = np.concatenate([np.roll(xy, 1, axis=0) for xy in a_parts])
        group_start = np.asarray(starts, dtype=np.int64)
        super_start = np.asarray(super_starts, dtype=np.int64)
        length = np.hypot(*(b - a).T)
        normal = np.column_stack((a[:, 1] - b[:, 1], b[:, 0] - a[:, 0])) / length[:, None]
        group_lo = np.minimum.reduceat(np.minimum(a, b), group_start, axis=0)
        group_hi = np.maximum.reduceat(np.maximum(a, b), group_start, axis=0)
        return cls(
            a=a,
            b=b,
            p=p,
            length=length,
            group_start=group_start,
            group_count=np.asarray(counts, dtype=np.int64),
            group_lo=group_lo,
            group_hi=group_hi,
            super_start=super_start,
            super_count=np.asarray(super_counts, dtype=np.int64),
            super_lo=np.minimum.reduceat(group_lo, super_start, axis=0),
            super_hi=np.maximum.reduceat(group_hi, super_start, axis=0),
            normal=normal,
            offset=np.einsum("ij,ij->i", normal, a),
            place=np.unique(a, axis=0, return_inverse=True)[1].reshape(-1),
            component=np.concatenate(component),
        )


@dataclass(frozen=True, eq=False)
class _SegmentLines:
    """Segments ``[u, v]`` with their unit direction, unit left normal and offsets."""

    u: FloatArray
    v: FloatArray
    length: FloatArray
    direction: FloatArray
    normal: FloatArray
    offset: FloatArray  # normal . u
    along: FloatArray  # direction . u

    @classmethod
    def of(cls, u: FloatArray, v: FloatArray) -> _SegmentLines:
        d = v - u
        length = np.hypot(*d.T)
        direction = d / np.maximum(length, 1e-300)[:, None]
        normal = np.column_stack((-direction[:, 1], direction[:, 0]))
        return cls(
            u=u,
            v=v,
            length=length,
            direction=direction,
            normal=normal,
            offset=np.einsum("ij,ij->i", normal, u),
            along=np.einsum("ij,ij->i", direction, u),
        )


def _segment_meets_box(
    u: FloatArray,
    d: FloatArray,
    seg_len: FloatArray,
    box_lo: FloatArray,
    box_hi: FloatArray,
) -> NDArray[np.bool_]:
    """Separating-axis test (axes x, y and the segment normal), broadcasting.

    ``u``, ``d`` (segment start and direction) and ``box_lo``, ``box_hi`` broadcast
    against each other on all but the last axis; a ``_TOL_M`` margin is kept.
    """
    v = u + d
    tol = 2 * _TOL_M
    hit = (
        (np.maximum(u[..., 0], v[..., 0]) >= box_lo[..., 0] - tol)
        & (np.minimum(u[..., 0], v[..., 0]) <= box_hi[..., 0] + tol)
        & (np.maximum(u[..., 1], v[..., 1]) >= box_lo[..., 1] - tol)
        & (np.minimum(u[..., 1], v[..., 1]) <= box_hi[..., 1] + tol)
    )
    nx, ny = -d[..., 1], d[..., 0]
    mid_x = 0.5 * (box_lo[..., 0] + box_hi[..., 0]) - u[..., 0]
    mid_y = 0.5 * (box_lo[..., 1] + box_hi[..., 1]) - u[..., 1]
    radius = 0.5 * (
        (box_hi[..., 0] - box_lo[..., 0]) * np.abs(nx) + (box_hi[..., 1] - box_lo[..., 1]) * np.abs(ny)
    )
    return hit & (np.abs(mid_x * nx + mid_y * ny) <= radius + tol * seg_len)


def _in_free_sector(
    vertex: FloatArray, nxt: FloatArray, prv: FloatArray, x: FloatArray
) -> NDArray[np.bool_]:
    """Whether unit directions ``x`` point into the closed free sector at ``vertex``.

    The free sector runs counter-clockwise from ``nxt - vertex`` to ``prv - vertex``.
    """
    e_out = nxt - vertex
    e_out /= np.hypot(*e_out.T)[:, None]
    e_in = prv - vertex
    e_in /= np.hypot(*e_in.T)[:, None]
    turn = _cross(e_out[:, 0], e_out[:, 1], e_in[:, 0], e_in[:, 1])
    c_out_x = _cross(e_out[:, 0], e_out[:, 1], x[:, 0], x[:, 1])
    c_x_in = _cross(x[:, 0], x[:, 1], e_in[:, 0], e_in[:, 1])
    convex = turn > 0.0  # sector narrower than 180 degrees
    in_convex = (c_out_x >= -_ANG_EPS) & (c_x_in >= -_ANG_EPS)
    # wider sector: x is out only if strictly inside the (convex) complementary cone
    in_wide = ~((-c_x_in > _ANG_EPS) & (-c_out_x > _ANG_EPS))
    return np.where(convex, in_convex, in_wide)


class GeodesicGraph:
    """Visibility graph of a region, built once; shortest paths between query points.

    ``distances(points)`` gives the (k, k) geodesic distance matrix of ``points``
    (``inf`` where no path exists, and on the rows and columns of points outside the
    region); ``path(i, j)`` the polyline of one of those shortest paths.
    """

    def __init__(self, region: Region, *, clearance_m: float = 1e-6) -> None:
        region = _validate_region(region)
        if not (np.isfinite(clearance_m) and 0.0 <= clearance_m <= 1e-3):
            raise InputError("must be in [0, 1e-3] m", field="clearance_m", value=clearance_m)
        self.region: Region = region
        self.clearance_m = float(clearance_m)
        shapely.prepare(region)
        self._region_tol = region.buffer(_MID_TOL_M)
        shapely.prepare(self._region_tol)
        self._boundary = _Boundary.of(region)
        self._init_raster()
        self._init_nodes()
        self._rr_i, self._rr_j = self._reflex_edges()
        self._query: FloatArray | None = None
        log.debug(
            "visibility graph: %d edges on the boundary, %d reflex nodes, %d node-node edges",
            len(self._boundary.a),
            len(self.node_xy),
            len(self._rr_i),
        )

    # ------------------------------------------------------------------ raster
    def _init_raster(self) -> None:
        """Cells surely outside the region, for a quick rejection of blocked segments.

        The region is filled (even-odd, holes stay empty) and its rings drawn on a grid
        of about :data:`_RASTER_CELLS` cells along the longer side; filled cells grown
        by two cells mark everything the region may touch. The rest is *solid*: a
        segment with a sample point in a solid cell leaves the region. Cells the region
        may touch are left to the exact test, so the raster never decides "visible".
        """
        x0, y0, x1, y1 = self.region.bounds
        cell = max(x1 - x0, y1 - y0) / _RASTER_CELLS
        pad = 4
        self._raster_origin = np.array([x0 - pad * cell, y0 - pad * cell])
        self._raster_cell_m = cell
        shape = (
            int(math.ceil((y1 - y0) / cell)) + 2 * pad,
            int(math.ceil((x1 - x0) / cell)) + 2 * pad,
        )
        mask = np.zeros(shape, dtype=np.uint8)
        polys = _polygons(self.region)
        rings = [
            np.round(((np.asarray(r.coords)[:, :2] - self._raster_origin) / cell - 0.5) * 256).astype(np.int32)
            for p in polys
            for r in (p.exterior, *p.interiors)
        ]
        cv2.fillPoly(mask, rings, 1, lineType=cv2.LINE_8, shift=8)
        cv2.polylines(mask, rings, True, 1, 1, cv2.LINE_8, shift=8)
        near = cv2.dilate(mask, np.ones((5, 5), dtype=np.uint8))
        self._solid: NDArray[np.bool_] = near == 0

    def _surely_blocked(self, u: FloatArray, v: FloatArray) -> NDArray[np.bool_]:
        """Segments with a sample point (every few cells) in a solid raster cell.

        Segments are bucketed by a power-of-two sample count, so each bucket is one
        broadcast (segments x samples), in float32 cell units: a sample may land one
        cell off, which is safe, as cells next to solid ones are outside the region
        too (the margin is two cells). All samples lie in the region's bounding box,
        which the raster covers with a margin.
        """
        n_seg = len(u)
        blocked = np.zeros(n_seg, dtype=bool)
        inv_cell = 1.0 / self._raster_cell_m
        solid = self._solid.ravel()
        n_cols = self._solid.shape[1]
        # start and direction in cell units
        a = ((u - self._raster_origin) * inv_cell).astype(np.float32)
        d = ((v - u) * inv_cell).astype(np.float32)
        n_samples = np.hypot(*d.T) / _SAMPLE_CELLS
        bucket = np.ceil(np.log2(np.maximum(n_samples, 1.0))).astype(np.int64)
        for b in np.unique(bucket):
            idx = np.flatnonzero(bucket == b)
            n = 1 << int(b)
            t = ((np.arange(n) + 0.5) / n).astype(np.float32)
            rows_per_chunk = max(1, _CHUNK_PAIRS // n)
            for c0 in range(0, len(idx), rows_per_chunk):
                sel = idx[c0 : c0 + rows_per_chunk]
                col = (a[sel, 0, None] + t * d[sel, 0, None]).astype(np.int32)
                row = (a[sel, 1, None] + t * d[sel, 1, None]).astype(np.int32)
                blocked[sel] = solid[row * n_cols + col].any(axis=1)
        return blocked

    # ------------------------------------------------------------------ nodes
    def _init_nodes(self) -> None:
        bd = self._boundary
        e1 = bd.a - bd.p
        e1 /= np.hypot(*e1.T)[:, None]
        e2 = bd.b - bd.a
        e2 /= np.hypot(*e2.T)[:, None]
        reflex = _cross(e1[:, 0], e1[:, 1], e2[:, 0], e2[:, 1]) < -_REFLEX_EPS
        # bisector of the two left normals points into the free region
        bis = np.column_stack((-e1[:, 1] - e2[:, 1], e1[:, 0] + e2[:, 0]))[reflex]
        bis /= np.hypot(*bis.T)[:, None]
        corner = bd.a[reflex]
        node = corner + self.clearance_m * bis
        ok = shapely.intersects_xy(self.region, node[:, 0], node[:, 1])
        if not np.all(ok):
            log.debug("%d reflex nodes dropped (no room beside the corner)", int((~ok).sum()))
        #: (R, 2) reflex nodes (moved ``clearance_m`` off their corners)
        self.node_xy: FloatArray = node[ok]
        # the corner and its two ring neighbours, relative to the node: (3, R) each
        rel = np.stack((bd.p[reflex][ok], corner[ok], bd.b[reflex][ok])) - self.node_xy[None]
        self._rel_x = np.ascontiguousarray(rel[..., 0])
        self._rel_y = np.ascontiguousarray(rel[..., 1])

    def _tangent(
        self, tx: FloatArray, ty: FloatArray, nodes: NDArray[np.int64] | None = None
    ) -> NDArray[np.bool_]:
        """Whether lines of unit direction ``(tx, ty)`` through reflex nodes are tangent.

        Tangent: the corner and its two ring neighbours lie on one closed side of the
        line (for a node moved off its corner, the line then passes beside the corner,
        not through the obstacle). A shortest path only ever meets a corner on a tangent
        line. ``tx``, ``ty`` broadcast against ``nodes`` (``None``: all nodes, along the
        last axis); their sign does not matter.
        """
        eps = _TANGENT_EPS_M

        def side_of(k: int) -> FloatArray:
            rx, ry = self._rel_x[k], self._rel_y[k]
            if nodes is not None:
                rx, ry = rx[nodes], ry[nodes]
            side: FloatArray = tx * ry - ty * rx
            return side

        side = side_of(0)
        pos, neg = side > eps, side < -eps
        for k in (1, 2):
            side = side_of(k)
            pos = pos | (side > eps)
            neg = neg | (side < -eps)
        return ~(pos & neg)

    def _reflex_edges(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        r = len(self.node_xy)
        x, y = self.node_xy[:, 0], self.node_xy[:, 1]
        keep_i: list[NDArray[np.int64]] = []
        keep_j: list[NDArray[np.int64]] = []
        rows_per_chunk = max(1, _CHUNK_PAIRS // max(r, 1))
        for r0 in range(0, r, rows_per_chunk):
            rows = np.arange(r0, min(r0 + rows_per_chunk, r))
            dx, dy = x[None, :] - x[rows, None], y[None, :] - y[rows, None]
            norm = np.maximum(np.hypot(dx, dy), 1e-300)
            dx /= norm
            dy /= norm
            tan = self._tangent(dx, dy, rows[:, None]) & self._tangent(dx, dy)
            tan &= np.arange(r)[None, :] > rows[:, None]
            ii, jj = np.nonzero(tan)
            ii = rows[ii]
            vis = self.segments_visible(self.node_xy[ii], self.node_xy[jj])
            keep_i.append(ii[vis])
            keep_j.append(jj[vis])
        if not keep_i:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(keep_i), np.concatenate(keep_j)

    # ------------------------------------------------------------- visibility
    def segments_visible(self, u_xy: ArrayLike, v_xy: ArrayLike) -> NDArray[np.bool_]:
        """Whether each segment ``[u[c], v[c]]`` lies in the (closed) region.

        Exact up to ``_TOL_M`` (1e-10 m) contacts. Endpoints are assumed in the region.
        """
        u = np.asarray(u_xy, dtype=np.float64).reshape(-1, 2)
        v = np.asarray(v_xy, dtype=np.float64).reshape(-1, 2)
        if len(u) == 0:
            return np.zeros(0, dtype=bool)
        ok = ~self._surely_blocked(u, v)
        rest = np.flatnonzero(ok)
        ok[rest] = ~self._blocked(u[rest], v[rest])
        mid = 0.5 * (u[ok] + v[ok])
        ok[ok] = shapely.intersects_xy(self._region_tol, mid[:, 0], mid[:, 1])
        return ok

    def _blocked(self, u: FloatArray, v: FloatArray) -> NDArray[np.bool_]:
        """Conditions (1) and (2) of the module docstring, vectorized."""
        bd = self._boundary
        n_seg = len(u)
        blocked = np.zeros(n_seg, dtype=bool)
        lines = _SegmentLines.of(u, v)
        d, seg_len = v - u, lines.length
        moving = np.flatnonzero(seg_len > _TOL_M)  # zero length: its (inside) endpoint
        contacts: list[_Contacts] = []
        step = max(1, _CHUNK_CELLS // len(bd.super_start))
        for c0 in range(0, len(moving), step):
            segs = moving[c0 : c0 + step]
            # level 1: segments x super-groups, dense
            hit = _segment_meets_box(
                u[segs, None],
                d[segs, None],
                seg_len[segs, None],
                bd.super_lo[None],
                bd.super_hi[None],
            )
            seg_of, sup = np.nonzero(hit)
            seg_of = segs[seg_of]
            # level 2: (segment, group) pairs of the super-groups hit
            owner, grp = _expand(bd.super_start[sup], bd.super_count[sup])
            seg_of = seg_of[owner]
            keep = _segment_meets_box(
                u[seg_of], d[seg_of], seg_len[seg_of], bd.group_lo[grp], bd.group_hi[grp]
            )
            seg_of, grp = seg_of[keep], grp[keep]
            # level 3: (segment, edge) pairs, tested exactly in batches
            counts = bd.group_count[grp]
            ends = np.cumsum(counts)
            if len(ends) == 0:
                continue
            cuts = np.searchsorted(ends, np.arange(_CHUNK_PAIRS, ends[-1], _CHUNK_PAIRS))
            for h_idx in np.split(np.arange(len(grp)), cuts):
                owner, edge = _expand(bd.group_start[grp[h_idx]], counts[h_idx])
                pair_seg = seg_of[h_idx][owner]
                bad, contact = self._pairs_blocked(lines, pair_seg, edge)
                blocked[pair_seg[bad]] = True
                contacts.append(contact)
        if contacts:
            blocked |= self._contacts_blocked(n_seg, contacts)
        return blocked

    def _contacts_blocked(self, n_seg: int, contacts: list[_Contacts]) -> NDArray[np.bool_]:
        """Condition (2): at each vertex point on a segment, both directions free.

        Where rings touch, several vertices share a point. Rings of one polygon (shell
        and holes) bound one free set: a direction is free only if free for all of them.
        Polygons of a multipolygon are separate free sets: free if free for one of them.
        """
        bd = self._boundary
        seg, place, comp, fwd, bwd = (np.concatenate(c) for c in zip(*contacts, strict=True))
        n_places = int(bd.place.max()) + 1
        n_comps = int(bd.component.max()) + 1
        # all rings of a polygon at the point
        key, inv = np.unique((seg * n_places + place) * n_comps + comp, return_inverse=True)
        fwd_poly = np.ones(len(key), dtype=bool)
        bwd_poly = np.ones(len(key), dtype=bool)
        np.logical_and.at(fwd_poly, inv, fwd)
        np.logical_and.at(bwd_poly, inv, bwd)
        # some polygon at the point (each direction may be free in another polygon)
        key, inv = np.unique(key // n_comps, return_inverse=True)
        fwd_any = np.zeros(len(key), dtype=bool)
        bwd_any = np.zeros(len(key), dtype=bool)
        np.logical_or.at(fwd_any, inv, fwd_poly)
        np.logical_or.at(bwd_any, inv, bwd_poly)
        blocked = np.zeros(n_seg, dtype=bool)
        blocked[key[~(fwd_any & bwd_any)] // n_places] = True
        return blocked

    def _pairs_blocked(
        self, seg_lines: _SegmentLines, seg: NDArray[np.int64], edge: NDArray[np.int64]
    ) -> tuple[NDArray[np.bool_], _Contacts]:
        """Whether edge ``edge[c]`` crosses segment ``seg[c]`` properly (condition (1)).

        Also the contacts for condition (2): segment, vertex place, polygon, and whether
        the segment's forward and backward directions are in the vertex's free sector,
        for every edge start vertex on a segment's open interior.
        """
        bd = self._boundary
        sl = seg_lines
        tol = _TOL_M
        ax, ay = bd.a[edge, 0], bd.a[edge, 1]
        bx, by = bd.b[edge, 0], bd.b[edge, 1]
        nx, ny, off = sl.normal[seg, 0], sl.normal[seg, 1], sl.offset[seg]
        # signed distances of the edge's ends from the segment's line
        s_a = nx * ax + ny * ay - off
        s_b = nx * bx + ny * by - off
        bad = ((s_a > tol) & (s_b < -tol)) | ((s_a < -tol) & (s_b > tol))
        k = np.flatnonzero(bad)
        if len(k):
            # straddling edges: do the segment's ends straddle the edge's line?
            e, sg = edge[k], seg[k]
            en, ec = bd.normal[e], bd.offset[e]
            s_u = en[:, 0] * sl.u[sg, 0] + en[:, 1] * sl.u[sg, 1] - ec
            s_v = en[:, 0] * sl.v[sg, 0] + en[:, 1] * sl.v[sg, 1] - ec
            bad[k] = ((s_u > tol) & (s_v < -tol)) | ((s_u < -tol) & (s_v > tol))
        on = np.abs(s_a) <= tol
        k = np.flatnonzero(on)
        if len(k):
            # vertex a on the open segment: the segment must stay in the free sector there
            sg, e = seg[k], edge[k]
            x = sl.direction[sg]
            t = x[:, 0] * ax[k] + x[:, 1] * ay[k] - sl.along[sg]
            inner = (t > tol) & (t < sl.length[sg] - tol)
            k, x, e = k[inner], x[inner], e[inner]
            vert, nxt, prv = bd.a[e], bd.b[e], bd.p[e]
            contact = (
                seg[k],
                bd.place[e],
                bd.component[e],
                _in_free_sector(vert, nxt, prv, x),
                _in_free_sector(vert, nxt, prv, -x),
            )
        else:
            none = np.zeros(0, np.int64)
            contact = (none, none, none, none.astype(bool), none.astype(bool))
        return bad, contact

    # ---------------------------------------------------------------- queries
    def distances(self, points_xy: ArrayLike) -> FloatArray:
        """(k, k) geodesic distances (m) between ``points_xy``; ``inf`` where unreachable.

        Points outside the region by at most :data:`SNAP_M` are moved onto it
        (:attr:`snapped`); farther ones are left out (:attr:`outside`), their rows and
        columns are ``inf``. Remembers the points for :meth:`path`.
        """
        pts = as_points_xy(points_xy, field="points_xy")
        k = len(pts)
        r = len(self.node_xy)
        query = pts.copy()
        inside = shapely.intersects_xy(self.region, pts[:, 0], pts[:, 1])
        snapped = np.zeros(k, dtype=bool)
        if not np.all(inside):
            out = np.flatnonzero(~inside)
            geoms = cast(NDArray[np.object_], shapely.points(pts[out]))  # an array of points in
            gap = shapely.distance(self.region, geoms)
            near = gap <= SNAP_M
            if np.any(near):
                lines = shapely.shortest_line(self.region, geoms[near])
                query[out[near]] = shapely.get_coordinates(lines)[0::2]
                snapped[out[near]] = True
            far = out[~near]
            if len(far):
                log.info(
                    "%d point(s) outside the region, unreachable: %s", len(far), far.tolist()
                )
        valid = inside | snapped
        vq = np.flatnonzero(valid)

        # query-reflex edges (tangent at the reflex end, then visible)
        qr_q: list[NDArray[np.int64]] = []
        qr_r: list[NDArray[np.int64]] = []
        if r and len(vq):
            rows = max(1, _CHUNK_PAIRS // r)
            for q0 in range(0, len(vq), rows):
                block = vq[q0 : q0 + rows]
                dx = self.node_xy[None, :, 0] - query[block, None, 0]
                dy = self.node_xy[None, :, 1] - query[block, None, 1]
                norm = np.maximum(np.hypot(dx, dy), 1e-300)
                qq, rr = np.nonzero(self._tangent(dx / norm, dy / norm))
                qq = block[qq]
                vis = self.segments_visible(query[qq], self.node_xy[rr])
                qr_q.append(qq[vis])
                qr_r.append(rr[vis])
        q_idx = np.concatenate(qr_q) if qr_q else np.zeros(0, np.int64)
        r_idx = np.concatenate(qr_r) if qr_r else np.zeros(0, np.int64)

        # direct query-query segments
        direct = np.zeros((k, k), dtype=bool)
        if len(vq) > 1:
            ii, jj = np.triu_indices(len(vq), 1)
            ii, jj = vq[ii], vq[jj]
            vis = self.segments_visible(query[ii], query[jj])
            direct[ii[vis], jj[vis]] = True
            direct[jj[vis], ii[vis]] = True

        # Dijkstra over the reflex nodes from every query point: a directed graph with
        # reflex-reflex edges both ways and query -> reflex edges, so no search runs
        # on through another query point; the last reflex -> query hop is a min-plus
        # step afterwards (query points are never bends of a shortest path)
        nodes = np.concatenate((self.node_xy, query))
        qr_w = np.maximum(  # a stored zero would be "no edge" elsewhere in scipy
            np.hypot(*(query[q_idx] - self.node_xy[r_idx]).T), np.finfo(np.float64).tiny
        )
        rr_w = np.hypot(*(self.node_xy[self._rr_i] - self.node_xy[self._rr_j]).T)
        src = np.concatenate((self._rr_i, self._rr_j, r + q_idx))
        dst = np.concatenate((self._rr_j, self._rr_i, r_idx))
        weight = np.concatenate((rr_w, rr_w, qr_w))
        graph = coo_matrix((weight, (src, dst)), shape=(r + k, r + k)).tocsr()
        reflex_dist = np.full((k, r), np.inf)
        pred = np.full((k, r + k), -9999, dtype=np.int64)
        if len(vq):
            dist_v, pred_v = dijkstra(graph, directed=True, indices=r + vq, return_predecessors=True)
            reflex_dist[vq] = dist_v[:, :r]
            pred[vq] = pred_v
        # via_graph[i, j] = min over edges (s, j) of reflex_dist[i, s] + |s - q_j|
        via_graph = np.full((k, k), np.inf)
        order = np.argsort(q_idx, kind="stable")
        e_q, e_r, e_w = q_idx[order], r_idx[order], qr_w[order]
        if len(e_q):
            heads = np.flatnonzero(np.r_[True, e_q[1:] != e_q[:-1]])
            rows = max(1, _CHUNK_PAIRS // len(e_q))
            for i0 in range(0, len(vq), rows):
                block = vq[i0 : i0 + rows]
                cand = reflex_dist[block][:, e_r] + e_w[None, :]
                via_graph[np.ix_(block, e_q[heads])] = np.minimum.reduceat(cand, heads, axis=1)
        euclid = np.hypot(
            query[:, None, 0] - query[None, :, 0], query[:, None, 1] - query[None, :, 1]
        )
        geo = np.minimum(via_graph, np.where(direct, euclid, np.inf))
        geo = np.minimum(geo, geo.T)
        geo[vq, vq] = 0.0

        self._query = query
        self._valid = valid
        self._direct = direct
        self._euclid = euclid
        self._reflex_dist = reflex_dist
        self._via_graph = via_graph
        self._edges_into = (e_q, e_r, e_w)
        self._pred = pred
        self._nodes = nodes
        self._geo = geo
        #: points of the last :meth:`distances` call moved onto the region
        self.snapped: NDArray[np.bool_] = snapped
        #: points of the last :meth:`distances` call outside the region (unreachable)
        self.outside: NDArray[np.bool_] = ~valid
        geodesic: FloatArray = geo.copy()
        return geodesic

    def path(self, i: int, j: int) -> FloatArray:
        """(m, 2) polyline of a shortest path from point ``i`` to point ``j``.

        Points are those of the last :meth:`distances` call (snapped ones moved). A
        path from a point to itself is that point twice.
        """
        if self._query is None:
            raise PlanningError("path() needs a distances() call first")
        k = len(self._query)
        for name, idx in (("i", i), ("j", j)):
            if not (isinstance(idx, (int, np.integer)) and 0 <= idx < k):
                raise InputError(f"must be a point index in [0, {k})", field=name, value=idx)
        i, j = int(i), int(j)
        if not np.isfinite(self._geo[i, j]):
            raise GeometryError(f"no path in the region from point {i} to point {j}")
        q = self._query
        if i == j:
            return np.array([q[i], q[i]])
        if self._direct[i, j] and self._euclid[i, j] <= self._via_graph[i, j]:
            return np.array([q[i], q[j]])
        r = len(self.node_xy)
        e_q, e_r, e_w = self._edges_into
        lo, hi = np.searchsorted(e_q, [j, j + 1])
        last = int(e_r[lo + int(np.argmin(self._reflex_dist[i, e_r[lo:hi]] + e_w[lo:hi]))])
        seq = [r + j, last]
        node = last
        pred = self._pred[i]
        while node != r + i:
            node = int(pred[node])
            seq.append(node)
        return self._nodes[seq[::-1]].copy()
