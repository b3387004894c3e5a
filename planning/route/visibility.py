"""Segment visibility in a polygonal region with holes (:class:`SegmentVisibility`), for
the geodesic graph of :mod:`planning.route.geodesic`.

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.polygon import orient

#: Contact tolerance (m): closer than this to a segment counts as touching it.
_TOL_M = 1e-10
#: Tolerance of the midpoint-in-region test (m).
_MID_TOL_M = 1e-9
#: Relative slack of the angular (cross product) tests on unit vectors.
_ANG_EPS = 1e-9
#: Consecutive edges per group (one bounding box each) in the visibility prefilter.
_GROUP_EDGES = 8
#: Cells of the rejection raster along the region's longer side.
_RASTER_CELLS = 512
#: Spacing (cells) of the sample points a segment is checked at on the raster.
_SAMPLE_CELLS = 6
#: Segment x group cells evaluated per numpy chunk.
_CHUNK_CELLS = 1_000_000
#: Segment x edge pairs tested exactly per numpy chunk.
CHUNK_PAIRS = 1_000_000

FloatArray = NDArray[np.float64]
Region = shapely.Polygon | shapely.MultiPolygon
#: Vertex contacts: segment, vertex place, polygon, forward / backward direction free.
_Contacts = tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]
]


def cross(ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray) -> FloatArray:
    return ax * by - ay * bx


def _polygons(region: Region) -> list[shapely.Polygon]:
    if isinstance(region, shapely.Polygon):
        return [region]
    return list(region.geoms)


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
    turn = cross(e_out[:, 0], e_out[:, 1], e_in[:, 0], e_in[:, 1])
    c_out_x = cross(e_out[:, 0], e_out[:, 1], x[:, 0], x[:, 1])
    c_x_in = cross(x[:, 0], x[:, 1], e_in[:, 0], e_in[:, 1])
    convex = turn > 0.0  # sector narrower than 180 degrees
    in_convex = (c_out_x >= -_ANG_EPS) & (c_x_in >= -_ANG_EPS)
    # wider sector: x is out only if strictly inside the (convex) complementary cone
    in_wide = ~((-c_x_in > _ANG_EPS) & (-c_out_x > _ANG_EPS))
    return np.where(convex, in_convex, in_wide)


class SegmentVisibility:
    """Which segments lie in a (closed) region: the region's boundary edges in grouped
    bounding boxes and a raster of cells surely outside it, built once."""

    def __init__(self, region: Region) -> None:
        self.region: Region = region
        shapely.prepare(region)
        self._region_tol = region.buffer(_MID_TOL_M)
        shapely.prepare(self._region_tol)
        self.boundary = _Boundary.of(region)
        self._init_raster()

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
            rows_per_chunk = max(1, CHUNK_PAIRS // n)
            for c0 in range(0, len(idx), rows_per_chunk):
                sel = idx[c0 : c0 + rows_per_chunk]
                col = (a[sel, 0, None] + t * d[sel, 0, None]).astype(np.int32)
                row = (a[sel, 1, None] + t * d[sel, 1, None]).astype(np.int32)
                blocked[sel] = solid[row * n_cols + col].any(axis=1)
        return blocked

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
        bd = self.boundary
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
            cuts = np.searchsorted(ends, np.arange(CHUNK_PAIRS, ends[-1], CHUNK_PAIRS))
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
        bd = self.boundary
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
        bd = self.boundary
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
