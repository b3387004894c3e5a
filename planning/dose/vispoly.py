"""Exact visibility polygon of a point inside a polygon with holes.

The region a lamp at ``point_xy`` lights directly is the set of room points ``q``
whose segment ``[p, q]`` stays in the (closed) room. It is star-shaped around ``p``,
and between two consecutive *critical* directions (directions from ``p`` towards a
ring vertex) the nearest wall along a ray is always the same edge, because room edges
never cross. So the polygon is found exactly by casting, for every critical
direction ``a``, three rays at ``a - delta``, ``a`` and ``a + delta``, taking the
nearest edge each ray hits, and joining the hits in angular order. Each edge is
tested only against the rays inside its angular span (a ``searchsorted`` on the sorted
ray angles), vectorized over all (ray, edge) pairs in chunks; ``_cast_all_pairs``, every
ray against every edge, is the reference the tests compare it with. The side rays' hits are then moved back onto the
exact direction ``a`` (intersection of the ray at ``a`` with the supporting line of
the edge the side ray hit), so a shadow edge lies on the true shadow line and not
``delta`` off it.

Critical directions closer together than ``2 delta`` are merged into one cluster (the
side rays are cast only beside the cluster), and the angles are measured from the
middle of the widest gap between critical directions, so the angular order never wraps
inside a cluster.

Repeated points and zero-width spikes (a ray aimed at a vertex tip that slips past
it by rounding) are removed; ``make_valid`` is a last resort that is not expected to
run. Points closer than :data:`MIN_CLEARANCE_M` to a wall are refused.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import shapely
from numpy.typing import NDArray

from planning.errors import GeometryError, InputError

log = logging.getLogger(__name__)

#: Angular offset (rad) of the side rays cast beside every critical direction.
SIDE_RAY_RAD = 1e-7
#: A point closer than this (m) to a wall is refused: the side rays pass vertices at
#: ``SIDE_RAY_RAD * distance``, which must stay well above :data:`HIT_TOL_M`.
MIN_CLEARANCE_M = 1e-4
#: A ray hits an edge if it passes within this distance (m) of the edge's end points
#: (rays aimed at a vertex miss it by rounding, ~1e-16 m per metre).
HIT_TOL_M = 1e-12
#: Rays x edges evaluated per numpy chunk (bounds the temporary arrays' memory).
_CHUNK_PAIRS = 2_000_000


def _room_edges(room: shapely.Polygon) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Edge start points, edge end points (all rings) as (m, 2) arrays."""
    starts = []
    ends = []
    for ring in (room.exterior, *room.interiors):
        c = np.asarray(ring.coords, dtype=np.float64)[:, :2]
        starts.append(c[:-1])
        ends.append(c[1:])
    a = np.concatenate(starts)
    b = np.concatenate(ends)
    keep = np.any(a != b, axis=1)  # drop repeated vertices
    return a[keep], b[keep]


def _validate(room: shapely.Polygon, point_xy: tuple[float, float]) -> tuple[float, float]:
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
    try:
        px, py = (float(v) for v in point_xy)
    except (TypeError, ValueError):
        raise InputError("must be a pair of numbers", field="point_xy", value=point_xy) from None
    if not (math.isfinite(px) and math.isfinite(py)):
        raise InputError("must be finite", field="point_xy", value=point_xy)
    if not shapely.contains_xy(room, px, py):
        raise InputError("lies outside the room", field="point_xy", value=(px, py))
    clearance_m = room.boundary.distance(shapely.Point(px, py))
    if clearance_m < MIN_CLEARANCE_M:
        raise InputError(
            f"lies {clearance_m:.3g} m from a wall, closer than {MIN_CLEARANCE_M} m:"
            " visibility is undefined on the boundary",
            field="point_xy",
            value=(px, py),
        )
    return px, py


def _hits(
    px: float,
    py: float,
    ray: NDArray[np.int64],
    edge: NDArray[np.int64],
    dir_x: NDArray[np.float64],
    dir_y: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Distance along each (ray, edge) pair to the hit, inf where the ray misses."""
    ex = b[edge, 0] - a[edge, 0]
    ey = b[edge, 1] - a[edge, 1]
    wx = a[edge, 0] - px
    wy = a[edge, 1] - py
    dx = dir_x[ray]
    dy = dir_y[ray]
    denom = dx * ey - dy * ex  # cross(d, e)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / denom  # cross(w, e) / cross(d, e)
        u = (wx * dy - wy * dx) / denom  # cross(w, d) / cross(d, e)
    u_tol = HIT_TOL_M / np.hypot(ex, ey)
    hit = (denom != 0) & (t > 0) & (u >= -u_tol) & (u <= 1 + u_tol)
    return np.where(hit, t, np.inf)


def _nearest(
    n_rays: int, ray: NDArray[np.int64], edge: NDArray[np.int64], t: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per ray, the smallest t and its edge (inf, -1 for rays with no pair)."""
    best_t = np.full(n_rays, np.inf)
    best_e = np.full(n_rays, -1, dtype=np.int64)
    finite = np.isfinite(t)
    ray, edge, t = ray[finite], edge[finite], t[finite]
    order = np.lexsort((t, ray))
    ray, edge, t = ray[order], edge[order], t[order]
    first = np.concatenate([[True], ray[1:] != ray[:-1]]) if len(ray) else np.zeros(0, bool)
    best_t[ray[first]] = t[first]
    best_e[ray[first]] = edge[first]
    return best_t, best_e


def _cast_all_pairs(
    px: float,
    py: float,
    dir_x: NDArray[np.float64],
    dir_y: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Nearest hit (distance, edge) per unit ray, every ray against every edge.

    The slow reference for :func:`_cast_pruned` (tests compare the two).
    """
    n_rays, n_edges = len(dir_x), len(a)
    ray = np.repeat(np.arange(n_rays), n_edges)
    edge = np.tile(np.arange(n_edges), n_rays)
    return _nearest(n_rays, ray, edge, _hits(px, py, ray, edge, dir_x, dir_y, a, b))


def _cast_pruned(
    px: float,
    py: float,
    ray_key: NDArray[np.float64],
    dir_x: NDArray[np.float64],
    dir_y: NDArray[np.float64],
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    phi_a: NDArray[np.float64],
    phi_b: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Nearest hit (distance, edge) per unit ray, each edge against the rays it spans.

    ``ray_key`` (sorted) are the rays' angles and ``phi_a``, ``phi_b`` the angles of
    the edges' end points, all measured from the same zero in ``[0, 2 pi)``. An edge
    (which never passes through the point) spans less than pi; one whose angular
    interval contains the zero direction spans ``[hi, 2 pi) + [0, lo]``.
    """
    n_rays = len(ray_key)
    margin = 1e-12
    lo = np.minimum(phi_a, phi_b)
    hi = np.maximum(phi_a, phi_b)
    wrap = hi - lo > math.pi
    edge_ids = np.arange(len(a))
    first = np.where(
        wrap,
        np.searchsorted(ray_key, hi - margin, side="left"),
        np.searchsorted(ray_key, lo - margin, side="left"),
    )
    stop = np.where(wrap, n_rays, np.searchsorted(ray_key, hi + margin, side="right"))
    w = np.flatnonzero(wrap)
    first = np.concatenate([first, np.zeros(len(w), dtype=np.int64)])
    stop = np.concatenate([stop, np.searchsorted(ray_key, lo[w] + margin, side="right")])
    owner = np.concatenate([edge_ids, w])
    count = np.maximum(stop - first, 0)
    rays, edges, ts = [], [], []
    # edge groups of at most about _CHUNK_PAIRS pairs each
    group = np.cumsum(count) // _CHUNK_PAIRS
    for g in np.unique(group):
        sel = group == g
        c = count[sel]
        edge = np.repeat(owner[sel], c)
        ray = np.repeat(first[sel], c) + (np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c))
        t = _hits(px, py, ray, edge, dir_x, dir_y, a, b)
        hit = np.isfinite(t)
        rays.append(ray[hit])
        edges.append(edge[hit])
        ts.append(t[hit])
    return _nearest(n_rays, np.concatenate(rays), np.concatenate(edges), np.concatenate(ts))


def _star_vertices(
    room: shapely.Polygon, px: float, py: float, *, all_pairs: bool = False
) -> NDArray[np.float64]:
    """Boundary of the visibility region of (px, py), in angular order, as (n, 2).

    ``all_pairs`` casts every ray against every edge (the slow reference path).
    """
    a, b = _room_edges(room)
    verts = np.unique(a, axis=0)
    theta = np.sort(np.arctan2(verts[:, 1] - py, verts[:, 0] - px))
    # angle zero in the middle of the widest gap between critical directions
    gaps = np.diff(np.concatenate([theta, theta[:1] + 2.0 * math.pi]))
    g = int(np.argmax(gaps))
    zero = theta[g] + gaps[g] / 2.0
    phi = np.unique(np.mod(theta - zero, 2.0 * math.pi))  # sorted, in (0, 2 pi)
    # clusters of critical directions closer together than 2 * delta
    delta = SIDE_RAY_RAD
    starts = np.concatenate([[True], np.diff(phi) > 2.0 * delta])
    ends = np.concatenate([starts[1:], [True]])
    cluster = np.cumsum(starts) - 1
    # rays in angular order: per cluster (first - delta), its members, (last + delta)
    member_pos = np.arange(len(phi)) + 2 * cluster + 1
    before_pos = member_pos[starts] - 1
    after_pos = member_pos[ends] + 1
    n_rays = len(phi) + 2 * int(starts.sum())
    key = np.empty(n_rays)  # direction cast
    exact = np.empty(n_rays)  # direction the hit is moved onto (its own for members)
    key[member_pos] = exact[member_pos] = phi
    key[before_pos] = phi[starts] - delta
    exact[before_pos] = phi[starts]
    key[after_pos] = phi[ends] + delta
    exact[after_pos] = phi[ends]
    is_side = np.zeros(n_rays, dtype=bool)
    is_side[before_pos] = True
    is_side[after_pos] = True

    ang = key + zero
    dir_x, dir_y = np.cos(ang), np.sin(ang)
    if all_pairs:
        t, e = _cast_all_pairs(px, py, dir_x, dir_y, a, b)
    else:
        phi_a = np.mod(np.arctan2(a[:, 1] - py, a[:, 0] - px) - zero, 2.0 * math.pi)
        phi_b = np.mod(np.arctan2(b[:, 1] - py, b[:, 0] - px) - zero, 2.0 * math.pi)
        t, e = _cast_pruned(px, py, key, dir_x, dir_y, a, b, phi_a, phi_b)
    ok = np.isfinite(t)
    if not np.all(ok):  # cannot happen for a point inside a closed ring; be safe
        log.debug("visibility of (%g, %g): %d rays hit nothing", px, py, int(np.sum(~ok)))
    hx = px + np.where(ok, t, 0.0) * dir_x
    hy = py + np.where(ok, t, 0.0) * dir_y

    # move side-ray hits onto the exact critical direction: the same edge is hit
    # there (no vertex lies strictly between), unless rounding says otherwise
    side = np.flatnonzero(is_side & ok)
    ang0 = exact[side] + zero
    d0x, d0y = np.cos(ang0), np.sin(ang0)
    ea, eb = a[e[side]], b[e[side]]
    ex, ey = eb[:, 0] - ea[:, 0], eb[:, 1] - ea[:, 1]
    wx, wy = ea[:, 0] - px, ea[:, 1] - py
    denom = d0x * ey - d0y * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (wx * ey - wy * ex) / denom
        u0 = (wx * d0y - wy * d0x) / denom
    good = np.isfinite(t0) & (t0 > 0) & (u0 >= -1e-9) & (u0 <= 1 + 1e-9)
    if not np.all(good):
        n_raw = int(np.sum(~good))
        log.debug("visibility of (%g, %g): %d side hits kept unrefined", px, py, n_raw)
    sel = side[good]
    hx[sel] = px + t0[good] * d0x[good]
    hy[sel] = py + t0[good] * d0y[good]
    return _clean_ring(np.column_stack([hx, hy])[ok], px, py)


def _clean_ring(pts: NDArray[np.float64], px: float, py: float) -> NDArray[np.float64]:
    """Drop repeated points and zero-width spikes (A, B, A) from a closed ring."""
    for _ in range(8):
        step = np.hypot(*(np.roll(pts, -1, axis=0) - pts).T)
        pts = pts[step > 1e-12]  # a vertex hit and its neighbour's refined hit
        if len(pts) < 3:
            raise GeometryError(f"visibility polygon of ({px}, {py}) degenerated to no area")
        # a ray that slips exactly through a vertex tip goes out and comes back
        back = np.hypot(*(np.roll(pts, -1, axis=0) - np.roll(pts, 1, axis=0)).T) <= 1e-12
        if not np.any(back):
            clean: NDArray[np.float64] = pts
            return clean
        drop = back | np.roll(back, 1)  # the spike's tip and its return point
        pts = pts[~drop]
    return pts


def visibility_polygon(room: shapely.Polygon, point_xy: tuple[float, float]) -> shapely.Polygon:
    """The exact visibility polygon of ``point_xy`` in ``room`` (holes are obstacles).

    Raises :class:`~planning.errors.InputError` if ``room`` is not a valid polygon or
    the point is outside it or within :data:`MIN_CLEARANCE_M` of a wall.
    """
    px, py = _validate(room, point_xy)
    pts = _star_vertices(room, px, py)
    poly = shapely.Polygon(pts)
    if poly.is_valid:
        return poly
    # not expected after _clean_ring; repair rather than fail, conservatively
    fixed = shapely.make_valid(poly)
    parts = shapely.get_parts(fixed)
    parts = shapely.get_parts(parts)  # collections may hold multi-polygons
    polygons = [g for g in parts if isinstance(g, shapely.Polygon) and g.area > 0]
    if not polygons:
        raise GeometryError(f"visibility polygon of ({px}, {py}) degenerated to no area")
    merged = shapely.union_all(polygons)
    if isinstance(merged, shapely.Polygon):
        return merged
    # pieces touching at points: keep the largest (an audit then under-counts)
    pieces = [g for g in shapely.get_parts(merged) if isinstance(g, shapely.Polygon)]  # a union of polygons
    log.warning(
        "visibility polygon of (%g, %g) is split in %d pieces; keeping the largest",
        px,
        py,
        len(pieces),
    )
    return max(pieces, key=lambda g: g.area)
