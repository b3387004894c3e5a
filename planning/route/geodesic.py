"""Geodesic (shortest) paths inside a polygonal region with holes.

The region is the robot's reachable region: a closed shapely ``Polygon`` or
``MultiPolygon`` (the room eroded by the robot radius, furniture as holes). A
shortest path between two points of it is a polyline that bends only at *reflex*
vertices of the free region (shell vertices with an interior angle above 180 degrees,
and the convex corners of holes), and at every bend it is tangent to the boundary.
So shortest paths are shortest paths in the *visibility graph* whose nodes are the
reflex vertices and the query points, with an edge ``u-v`` weighted ``|u - v|``
whenever the segment ``[u, v]`` lies in the region.

Visibility of a segment is decided by :class:`planning.route.visibility.SegmentVisibility`
(exact, vectorized, touching the boundary allowed).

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
from typing import cast

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError, InputError, PlanningError, RoomError
from planning.route.visibility import CHUNK_PAIRS, Region, SegmentVisibility, cross

log = logging.getLogger(__name__)

#: Query points outside the region but at most this far (m) from it are moved onto it.
SNAP_M = 1e-6
#: Slack (m) of the tangency test (signed distances from a line through a node).
_TANGENT_EPS_M = 1e-12
#: A turn (cross product of unit edge vectors) below ``-_REFLEX_EPS`` is a reflex vertex.
_REFLEX_EPS = 1e-12

FloatArray = NDArray[np.float64]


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
        self._visibility = SegmentVisibility(region)  # prepares the region
        self._boundary = self._visibility.boundary
        self._init_nodes()
        self._rr_i, self._rr_j = self._reflex_edges()
        self._query: FloatArray | None = None
        self._boundary_line = shapely.boundary(region)
        self._inner: BaseGeometry | None = None  # the region shrunk by clearance_m, made when needed
        log.debug(
            "visibility graph: %d edges on the boundary, %d reflex nodes, %d node-node edges",
            len(self._boundary.a),
            len(self.node_xy),
            len(self._rr_i),
        )

    # ------------------------------------------------------------------ nodes
    def _init_nodes(self) -> None:
        bd = self._boundary
        e1 = bd.a - bd.p
        e1 /= np.hypot(*e1.T)[:, None]
        e2 = bd.b - bd.a
        e2 /= np.hypot(*e2.T)[:, None]
        reflex = cross(e1[:, 0], e1[:, 1], e2[:, 0], e2[:, 1]) < -_REFLEX_EPS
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
        rows_per_chunk = max(1, CHUNK_PAIRS // max(r, 1))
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
        """Whether each segment ``[u[c], v[c]]`` lies in the (closed) region
        (:meth:`planning.route.visibility.SegmentVisibility.segments_visible`)."""
        return self._visibility.segments_visible(u_xy, v_xy)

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
        query, snapped, valid = self._snapped(pts)
        vq = np.flatnonzero(valid)
        q_idx, r_idx = self._query_reflex_edges(query, vq)
        direct = self._direct_segments(query, vq)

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
        order = np.argsort(q_idx, kind="stable")
        e_q, e_r, e_w = q_idx[order], r_idx[order], qr_w[order]
        via_graph = _last_hop(reflex_dist, vq, e_q, e_r, e_w, k)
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

    def _snapped(self, pts: FloatArray) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
        """The query points, those within :data:`SNAP_M` outside the region moved onto it;
        which were moved; which are in the region (moved or not)."""
        k = len(pts)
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
        self._off_boundary(query, np.flatnonzero(inside | snapped))
        return query, snapped, inside | snapped

    def _off_boundary(self, query: FloatArray, idx: NDArray[np.int64]) -> None:
        """Move the points ``query[idx]`` closer than ``clearance_m`` to the boundary onto
        the region shrunk by ``clearance_m``, as the reflex nodes are (in place).

        A point on an edge sees along that edge only at the visibility test's tolerance:
        a stop of a lattice that falls on a straight boundary (an axis-aligned wall) could
        otherwise be cut off from the reflex node at the end of its own edge."""
        if self.clearance_m <= 0 or len(idx) == 0:
            return
        geoms = cast(NDArray[np.object_], shapely.points(query[idx]))  # an array of points in
        close = shapely.distance(self._boundary_line, geoms) < self.clearance_m
        near = idx[close]
        if len(near) == 0:
            return
        if self._inner is None:
            self._inner = shapely.buffer(self.region, -self.clearance_m, join_style="mitre")
        if self._inner.is_empty:  # nowhere clearance_m inside: the points stay where they are
            return
        onto = shapely.get_coordinates(shapely.shortest_line(geoms[close], self._inner))[1::2]
        moved = np.hypot(*(onto - query[near]).T)
        mid = 0.5 * (onto + query[near])
        # a short move (not across a slit) that stays in the region (not into another part)
        ok = (moved <= 2.0 * self.clearance_m) & shapely.intersects_xy(self.region, mid[:, 0], mid[:, 1])
        query[near[ok]] = onto[ok]

    def _query_reflex_edges(
        self, query: FloatArray, vq: NDArray[np.int64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Query-reflex edges (tangent at the reflex end, then visible): (query, node)."""
        r = len(self.node_xy)
        qr_q: list[NDArray[np.int64]] = []
        qr_r: list[NDArray[np.int64]] = []
        if r and len(vq):
            rows = max(1, CHUNK_PAIRS // r)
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
        return q_idx, r_idx

    def _direct_segments(self, query: FloatArray, vq: NDArray[np.int64]) -> NDArray[np.bool_]:
        """(k, k): which pairs of query points see each other."""
        k = len(query)
        direct = np.zeros((k, k), dtype=bool)
        if len(vq) > 1:
            ii, jj = np.triu_indices(len(vq), 1)
            ii, jj = vq[ii], vq[jj]
            vis = self.segments_visible(query[ii], query[jj])
            direct[ii[vis], jj[vis]] = True
            direct[jj[vis], ii[vis]] = True
        return direct

    def path(self, i: int, j: int) -> FloatArray:
        """(m, 2) polyline of a shortest path from point ``i`` to point ``j``.

        Points are those of the last :meth:`distances` call (snapped ones moved, and
        those within ``clearance_m`` of the boundary moved that far inside it, by at most
        twice that). A path from a point to itself is that point twice.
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


def _last_hop(
    reflex_dist: FloatArray, vq: NDArray[np.int64], e_q: NDArray[np.int64], e_r: NDArray[np.int64],
    e_w: FloatArray, k: int,
) -> FloatArray:
    """(k, k): ``via_graph[i, j]`` = min over edges ``(s, j)`` (``e_r``, ``e_q``, weight
    ``e_w``, sorted by ``e_q``) of ``reflex_dist[i, s] + |s - q_j|``: the min-plus step."""
    via_graph = np.full((k, k), np.inf)
    if len(e_q):
        heads = np.flatnonzero(np.r_[True, e_q[1:] != e_q[:-1]])
        rows = max(1, CHUNK_PAIRS // len(e_q))
        for i0 in range(0, len(vq), rows):
            block = vq[i0 : i0 + rows]
            cand = reflex_dist[block][:, e_r] + e_w[None, :]
            via_graph[np.ix_(block, e_q[heads])] = np.minimum.reduceat(cand, heads, axis=1)
    return via_graph
