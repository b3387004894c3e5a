"""What every point of a disc around a viewpoint sees: the views of a robot that may
dwell anywhere within a radius of its stop (:func:`disc_views`), whole cells seen from a
whole disc (:func:`disc_cells_clear`, the independent slow reference), and the room's
reflex vertices that cast the disc's shadows.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose.cell_sight import critical_between
from planning.dose.sight import (
    ANGLE_TOL,
    DIST_TOL_M,
    Boundary,
    Part,
    ViewSet,
    build_chunk,
    join_parts,
    locate,
    points_visible,
    pseudo_angle,
    rings,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Stops whose disc views are built together. Each stop's boundary is padded to the
#: chunk's largest, so small chunks waste less: on the HRI Lab polygon (192 stops,
#: delta 0.15) 1.80 s CPU at 4 against 2.34 s at 8 and 3.21 s at 32, the views identical.
_DISC_CHUNK = 4


def reflex_vertices(room: shapely.Polygon | shapely.MultiPolygon) -> FloatArray:
    """The room's reflex vertices (interior angle over pi), holes' corners included: the
    only places where the boundary can cut into the room (and so block a segment between
    two of its points)."""
    # a repeated point would make a zero-length edge and hide the turn at its corner
    oriented = shapely.orient_polygons(shapely.remove_repeated_points(room, 0.0), exterior_cw=False)
    out: list[FloatArray] = []
    for ring in rings(oriented):
        c = np.asarray(ring.coords, dtype=np.float64)[:-1]
        if len(c) < 3:
            continue
        prev = c - np.roll(c, 1, axis=0)
        nxt = np.roll(c, -1, axis=0) - c
        turn = prev[:, 0] * nxt[:, 1] - prev[:, 1] * nxt[:, 0]
        out.append(c[turn < 0])  # collinear points (turn 0) do not jut in
    return np.concatenate(out) if out else np.zeros((0, 2))


def disc_views(views: ViewSet, radius_m: float, reflex_xy: ArrayLike, *, which: ArrayLike | None = None) -> ViewSet:
    """Views of what *every* point of the disc ``D`` of ``radius_m`` around each view's
    origin ``o`` sees (a stop the robot may really reach anywhere within ``radius_m``).

    ``views`` are the origins' own views in the room, ``reflex_xy`` the room's reflex
    vertices (:func:`reflex_vertices`). Each origin needs a clearance above
    ``radius_m`` (the disc inside the room).

    The region ``RV = {q : every segment from D to q lies in the room}`` is star-shaped
    from ``o`` (if every segment to ``q`` is in the room, so is every segment to a point
    between ``o`` and ``q``: it lies in the hull of ``D`` and the first), so a radial view
    of ``o`` in it answers, with the planner's usual tests, whether a whole cell ``C`` is
    in it, i.e. whether every point of ``D`` sees every point of ``C``. A point ``q`` seen
    from ``o`` leaves ``RV`` exactly when a boundary vertex ``w`` lies inside the hull of
    ``D`` and ``q`` (an edge cannot cut that hull without a vertex inside: it would pass
    through the disc, which the clearance excludes, or between ``o`` and ``q``), that is
    when ``q`` lies in the cone ``{w + s (w - p) : p in D, s > 0}`` behind ``w``, of
    half-angle ``asin(r / |w - o|)`` about ``w - o``; only reflex vertices jut into the
    room, and a hull holding one holds one that ``o`` sees (the boundary enters the hull
    through a point ``o`` sees; following its edge, either the edge's end inside the
    hull is seen or a vertex that hides the rest of it from ``o`` is, and both lie in the
    hull), so only the reflex vertices ``o`` sees (leniently) cast cones.

    So ``RV`` is ``o``'s visibility polygon minus those cones. ``o`` lies outside every
    cone, and a ray from ``o`` that enters a cone never leaves it (its direction is within
    the cone's half-angle of the axis, or it misses the cone), so along each ray ``RV``
    ends at the nearest of the visibility polygon's boundary and the cones' two edges:
    ``RV`` is the visibility polygon of ``o`` among those segments, the cone edges
    drawn out to beyond the farthest visible point. The segments cross each other only
    where a cone edge meets another segment; with those crossings' directions as extra
    critical angles the nearest segment is the same all across each elementary interval,
    and the radial view of :func:`build_views` is exact. Its boundary, stripped of the
    directions where nothing turns, is the view returned. Exact up to floating point;
    :func:`disc_cells_clear` is the independent slow reference the tests compare with.
    The returned views (of the origins ``which``, default all, in that order) carry
    ``disc_radius_m = radius_m``.
    """
    idx = np.arange(views.n_views) if which is None else np.asarray(which, dtype=np.int64).reshape(-1)
    if radius_m <= 0:
        if which is not None:
            raise ValueError("disc_views with radius 0 returns the views themselves: pass no 'which'")
        return views
    if views.disc_radius_m != 0:
        raise ValueError("disc_views needs the origins' own views")
    w = np.asarray(reflex_xy, dtype=np.float64).reshape(-1, 2)
    parts = [
        _disc_view_chunk(views, idx[c : c + _DISC_CHUNK], w, float(radius_m)) for c in range(0, len(idx), _DISC_CHUNK)
    ]
    if not parts:
        raise ValueError("disc_views needs at least one viewpoint")
    return join_parts(parts, views.origin_xy[idx].copy(), disc_radius_m=float(radius_m))


def _disc_view_chunk(views: ViewSet, ids: IntArray, w: FloatArray, radius_m: float) -> Part:
    """Radial views of what the whole disc around each of views ``ids``' origins sees (see
    :func:`disc_views`), vectorized over the stops, their boundaries and cones: each stop
    gets a boundary of its own (its visibility polygon and its cones' edges, padded to a
    common size with copies of a vertex and edges of length 0, which span no interval)."""
    s_n = len(ids)
    o = views.origin_xy[ids]
    rings = [views.polygon_ring_xy(int(i)) - o[j] for j, i in enumerate(ids)]  # loop over stops
    n = np.array([len(r) for r in rings], dtype=np.int64)
    n_max = int(n.max())
    ring = np.empty((s_n, n_max, 2))
    for j, r in enumerate(rings):
        ring[j, : len(r)] = r
        ring[j, len(r) :] = r[0]
    reach = np.hypot(ring[..., 0], ring[..., 1]).max(axis=1)
    # the cones: reflex vertices each origin sees (leniently), beyond the disc
    rel = w[None, :, :] - o[:, None, :]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    si, wi = np.nonzero((dist <= reach[:, None] + radius_m) & (dist > radius_m))
    seen = points_visible(views, ids[si], w[wi, 0], w[wi, 1], strict=False)
    si, wi = si[seen], wi[seen]
    m = np.bincount(si, minlength=s_n)
    m_max = int(m.max()) if si.size else 0
    slot = np.arange(len(si)) - np.concatenate([[0], np.cumsum(m)[:-1]])[si]
    apex = rel[si, wi]
    d = dist[si, wi]
    u = apex / d[:, None]
    alpha = np.arcsin(radius_m / d)
    length = (reach[si] + d + 1.0)[:, None]  # beyond the farthest visible point
    ends = []
    for sgn in (-1.0, 1.0):
        ca, sa = np.cos(sgn * alpha), np.sin(sgn * alpha)
        ends.append(apex + np.stack([u[:, 0] * ca - u[:, 1] * sa, u[:, 0] * sa + u[:, 1] * ca], axis=1) * length)
    # vertices per stop: ring (n_max), apexes, ends on one side, ends on the other (m_max each)
    vx = np.repeat(ring[:, :1, 0], n_max + 3 * m_max, axis=1)
    vy = np.repeat(ring[:, :1, 1], n_max + 3 * m_max, axis=1)
    vx[:, :n_max], vy[:, :n_max] = ring[..., 0], ring[..., 1]
    for b, pts in enumerate((apex, ends[0], ends[1])):
        vx[si, n_max + b * m_max + slot] = pts[:, 0]
        vy[si, n_max + b * m_max + slot] = pts[:, 1]
    vx += o[:, 0:1]
    vy += o[:, 1:2]
    # edges per stop: the ring's, then each cone's two; padding (0, 0)
    k = np.arange(n_max, dtype=np.int64)[None, :]
    ea = np.zeros((s_n, n_max + 2 * m_max), dtype=np.int64)
    eb = np.zeros_like(ea)
    in_ring = k < n[:, None]
    ea[:, :n_max] = np.where(in_ring, k, 0)
    eb[:, :n_max] = np.where(in_ring, (k + 1) % n[:, None], 0)
    for b in (0, 1):
        ea[si, n_max + b * m_max + slot] = n_max + slot
        eb[si, n_max + b * m_max + slot] = n_max + (1 + b) * m_max + slot
    part = _crossing_envelope(vx, vy, ea, eb, o, reach)
    return _merge_flat(part, o)


def _crossing_envelope(
    vx: FloatArray, vy: FloatArray, ea: IntArray, eb: IntArray, o: FloatArray, reach_m: FloatArray
) -> Part:
    """Radial views of origins ``o`` (S, 2) among segments that may cross each other (a
    boundary per origin: rows of ``vx``, ``vy``, ``ea``, ``eb``), out to ``reach_m`` per
    origin (beyond it something nearer blocks every ray).

    :func:`build_chunk` takes the nearest segment at each interval's mid-ray; that is
    right all across the interval unless a segment spanning it crosses the winner inside
    it. Each such crossing (within reach) becomes a vertex, so a critical direction, and
    the views are built again until no interval holds one: every change of the nearest
    segment is a crossing of the winner with a segment spanning the interval.
    """
    s_n = len(o)
    for _ in range(64):
        pairs: dict[str, IntArray] = {}
        part = build_chunk(Boundary(vx, vy, ea, eb), o, pairs)
        cnt = np.asarray(part["count"], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        owner = np.repeat(np.arange(s_n), cnt)
        win = pairs["edge_of"][pairs["ivl"]]
        other = (pairs["edge"] != win) & (win >= 0)
        ivl, e, wn = pairs["ivl"][other], pairs["edge"][other], win[other]
        if ivl.size == 0:
            return part
        v = owner[ivl]
        ox, oy = o[v, 0], o[v, 1]
        px, py = vx[v, ea[v, wn]] - ox, vy[v, ea[v, wn]] - oy
        rx, ry = vx[v, eb[v, wn]] - ox - px, vy[v, eb[v, wn]] - oy - py
        qx, qy = vx[v, ea[v, e]] - ox, vy[v, ea[v, e]] - oy
        sx, sy = vx[v, eb[v, e]] - ox - qx, vy[v, eb[v, e]] - oy - qy
        den = rx * sy - ry * sx
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((qx - px) * sy - (qy - py) * sx) / den
            u = ((qx - px) * ry - (qy - py) * rx) / den
        hit = np.isfinite(t) & np.isfinite(u) & (t > 0) & (t < 1) & (u > 0) & (u < 1)
        # parallel pairs (den = 0, t not finite) are no hits; their point is never used
        t = np.where(hit, t, 0.0)
        cx, cy = px + t * rx, py + t * ry
        hit &= np.hypot(cx, cy) <= reach_m[v] * (1 + 1e-9) + DIST_TOL_M
        # strictly inside the interval's angular range
        ang = np.asarray(part["angle"])
        nxt = start[v] + (ivl - start[v] + 1) % cnt[v]
        width = np.mod(ang[nxt] - ang[ivl], 4.0)
        width = np.where(width <= 0, 4.0, width)
        into = np.mod(pseudo_angle(cx, cy) - ang[ivl], 4.0)
        hit &= (into > ANGLE_TOL) & (into < width - ANGLE_TOL)
        if not hit.any():
            return part
        hv = v[hit]
        order = np.argsort(hv, kind="stable")
        hv = hv[order]
        per = np.bincount(hv, minlength=s_n)
        rank = np.arange(len(hv)) - np.concatenate([[0], np.cumsum(per)[:-1]])[hv]
        add_x = np.repeat(vx[:, :1], int(per.max()), axis=1)
        add_y = np.repeat(vy[:, :1], int(per.max()), axis=1)
        add_x[hv, rank] = (cx[hit] + ox[hit])[order]
        add_y[hv, rank] = (cy[hit] + oy[hit])[order]
        vx = np.concatenate([vx, add_x], axis=1)
        vy = np.concatenate([vy, add_y], axis=1)
    raise RuntimeError("disc views did not settle")


def _merge_flat(part: Part, o: FloatArray) -> Part:
    """The views of ``part`` without the critical directions where nothing turns (the same
    blocking line on both sides and no step): each merged interval keeps its first entry
    and ends where the last one did."""
    cnt = np.asarray(part["count"], dtype=np.int64)
    s_n = len(cnt)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    owner = np.repeat(np.arange(s_n), cnt)
    local = np.arange(len(owner)) - start[owner]
    prv = start[owner] + (local - 1) % cnt[owner]
    nx, ny, c = part["line_nx"], part["line_ny"], part["line_c"]
    r_start = np.asarray(part["r_start"], dtype=np.float64)
    r_end = np.asarray(part["r_end"], dtype=np.float64)
    open_ = ~(np.isfinite(r_start) & np.isfinite(r_end))
    if open_.any():
        bad = o[owner[np.flatnonzero(open_)[0]]]
        raise ValueError(f"the disc view from ({bad[0]:.3f}, {bad[1]:.3f}) is not closed")
    same = (nx == nx[prv]) & (ny == ny[prv]) & (c == c[prv]) & (np.abs(r_start - r_end[prv]) <= DIST_TOL_M)
    keep = ~same
    none_kept = np.bincount(owner[keep], minlength=s_n) == 0
    keep[start[none_kept]] = True
    kept = np.flatnonzero(keep)
    kv = owner[kept]
    new_cnt = np.bincount(kv, minlength=s_n).astype(np.int64)
    new_start = np.concatenate([[0], np.cumsum(new_cnt)[:-1]])
    lk = np.arange(len(kept)) - new_start[kv]
    nxt_kept = kept[new_start[kv] + (lk + 1) % new_cnt[kv]]
    last = start[kv] + (nxt_kept - start[kv] - 1) % cnt[kv]  # the entry before the next kept one
    out: Part = {"count": new_cnt}
    for f in ("angle", "dir_x", "dir_y", "line_nx", "line_ny", "line_c", "r_start"):
        out[f] = np.asarray(part[f])[kept]
    out["r_end"] = r_end[last]
    prv_k = new_start[kv] + (lk - 1) % new_cnt[kv]
    out["r_near"] = np.minimum(out["r_end"][prv_k], out["r_start"])
    out["r_far"] = np.maximum(out["r_end"][prv_k], out["r_start"])
    return out


def _ray_segment_t(
    ax: FloatArray, ay: FloatArray, bx: FloatArray, by: FloatArray, dx: FloatArray, dy: FloatArray
) -> FloatArray:
    """Distance along the rays (origin, unit ``(dx, dy)``) to segments ``a``-``b`` given
    relative to the origin (arrays broadcast together); ``-inf`` where the ray misses.
    A segment along the ray (within rounding) is left out: where it ends, other segments
    of the caller's (those meeting it there) give the crossing."""
    ex, ey = bx - ax, by - ay
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / den
        lam = (ax * dy - ay * dx) / den
    along = np.abs(den) <= 1e-12 * np.hypot(ex, ey)
    hit = ~along & (lam >= -1e-12) & (lam <= 1 + 1e-12) & np.isfinite(t)
    return np.where(hit, t, -np.inf)


def disc_cells_clear(
    views: ViewSet, vi: ArrayLike, verts: ArrayLike, nv: ArrayLike, radius_m: float
) -> BoolArray:
    """Whether every point of the disc of ``radius_m`` around view ``vi[p]``'s origin sees
    every point of the convex cell ``verts[p, :nv[p]]`` (a stop that may really dwell
    anywhere within ``radius_m`` of its planned point).

    Preconditions (the caller's): every vertex of the cell is strictly visible from the
    origin ``o`` (:func:`.cell_sight.cells_visible` or
    :func:`.cell_sight.lattice_cells_visible` said so), the cell is farther than
    ``radius_m`` from ``o``, and the disc lies inside the room with room to spare (the
    boundary is farther than ``radius_m`` from ``o`` in every direction: planned stops keep
    the robot radius clear of walls).

    Every point of the disc ``D`` sees every point of ``C`` iff every segment from ``D`` to
    ``C`` lies in the closed room, and the union of those segments is ``K = conv(D u C)``
    (the hull of two convex sets is the union of the segments between them). ``K`` is convex
    and holds ``o``, so ``K`` lies in the room iff it lies in ``o``'s visibility polygon,
    i.e. iff along every direction the ray's exit from ``K`` is no farther than the
    boundary. This is the test of :func:`.cell_sight.cells_visible` with ``K`` in place of
    ``conv({o} u C)``: the exit from ``K`` along a direction is the farthest crossing of the
    ray with the cell's edges and with the tangent segments from each cell vertex ``c`` to
    the disc (touching it at angle ``+-acos(r / |c|)`` from ``c``'s direction): ``K``'s
    boundary is made of such segments and an arc of the disc, and every such segment lies in
    ``K``. Where the exit is on the arc, the disc's clearance makes it visible. The exit is
    checked at every critical angle of ``o``'s view between the two outermost tangent points
    (elsewhere ``K`` is the disc), against the nearer boundary distance on either side of
    the critical ray; between those angles and ``K``'s vertices both radial functions are
    distances to a line, which cannot cross twice on an interval shorter than pi (the
    argument of :mod:`.cell_sight`'s docstring), and at ``K``'s vertices the cell's vertices
    are visible and the tangent points lie in the disc. Exact for the disc, up to
    ``DIST_TOL_M``.
    """
    vi_a = np.asarray(vi, dtype=np.int64)
    vv = np.asarray(verts, dtype=np.float64)
    nv_a = np.asarray(nv, dtype=np.int64)
    p, k = vv.shape[:2] if vv.ndim == 3 else (0, 0)
    if p == 0:
        return np.zeros(0, dtype=bool)
    if radius_m <= 0:
        return np.ones(p, dtype=bool)
    valid = np.arange(k)[None, :] < nv_a[:, None]
    ox, oy = views.origin_xy[vi_a, 0], views.origin_xy[vi_a, 1]
    rx = vv[:, :, 0] - ox[:, None]
    ry = vv[:, :, 1] - oy[:, None]
    dist = np.hypot(rx, ry)
    qa = _hull_angles(views, vi_a, rx, ry, nv_a, valid, radius_m)
    loc = locate(views, np.repeat(vi_a, 3), qa.ravel())
    sh = (p, 3)
    rows, crit = critical_between(
        views, vi_a, qa, loc.k.reshape(sh), loc.at_start.reshape(sh), loc.at_end.reshape(sh), np.ones(sh, dtype=bool)
    )
    ok = np.ones(p, dtype=bool)
    if rows.size == 0:
        return ok
    far = np.where(valid, dist, 0.0).max(axis=1)
    need = views.r_near[crit] < far[rows] * (1 + 1e-12) + DIST_TOL_M  # else: boundary beyond K
    rows, crit = rows[need], crit[need]
    if rows.size == 0:
        return ok
    t_out = _hull_exit(rx[rows], ry[rows], nv_a[rows], valid[rows], views.dir_x[crit], views.dir_y[crit], radius_m)
    hit = np.isfinite(t_out) & (t_out > views.r_near[crit] + DIST_TOL_M)
    ok[rows[hit]] = False
    return ok


def _hull_angles(
    views: ViewSet, vi_a: IntArray, rx: FloatArray, ry: FloatArray, nv_a: IntArray, valid: BoolArray, radius_m: float
) -> FloatArray:
    """Pseudo-angles (P, 3) of each cell's mean direction and of the first and last
    direction in which ``K = conv(D u C)`` may reach beyond the view's clearance."""
    dist = np.hypot(rx, ry)
    phi = np.arctan2(ry, rx)
    # Directions are measured from the cell's mean direction: the cell (not holding o)
    # spans less than pi, each tangent point lies less than pi/2 beyond its vertex.
    cnt = np.maximum(nv_a, 1)
    mx = np.where(valid, rx, 0.0).sum(axis=1) / cnt
    my = np.where(valid, ry, 0.0).sum(axis=1) / cnt
    phim = np.arctan2(my, mx)
    beta = np.arccos(np.clip(radius_m / np.maximum(dist, radius_m), -1.0, 1.0))
    # Only the part of K beyond the view's clearance t0 can meet the boundary. A point of
    # the tangent segment from c (touching at angle +-beta from c's direction) at distance
    # t from o lies at angle beta - acos(r / t) from c's direction: beyond t0 the segment
    # stays within beta - acos(r / t0) of it (and within t0 entirely when |c| <= t0).
    t0 = _clearance_lower_m(views, vi_a)
    reach = np.arccos(np.clip(radius_m / np.maximum(t0, radius_m), -1.0, 1.0))
    widen = np.where(dist > t0[:, None], np.maximum(beta - reach[:, None], 0.0), 0.0)
    rel = np.mod(phi - phim[:, None] + math.pi, 2 * math.pi) - math.pi
    lo = np.where(valid, rel - widen, np.inf).min(axis=1) - 1e-9
    hi = np.where(valid, rel + widen, -np.inf).max(axis=1) + 1e-9
    ang = np.stack([phim, phim + lo, phim + hi], axis=1)  # (P, 3): middle, first, last
    qa: FloatArray = pseudo_angle(np.cos(ang), np.sin(ang))
    return qa


def _hull_exit(
    cx: FloatArray, cy: FloatArray, nv_a: IntArray, valid: BoolArray, ux: FloatArray, uy: FloatArray, radius_m: float
) -> FloatArray:
    """Exit distance from ``K = conv(D u C)`` along rays ``(ux, uy)`` from the origin, for
    cells with vertices ``(cx, cy)`` (P, K) relative to it: the farthest crossing with the
    cell's edges and with the tangent segments from its vertices to the disc."""
    k = cx.shape[1]
    ph = np.arctan2(cy, cx)
    bt = np.arccos(np.clip(radius_m / np.maximum(np.hypot(cx, cy), radius_m), -1.0, 1.0))
    j = np.arange(k)
    nxt = np.where(j[None, :] + 1 < nv_a[:, None], j[None, :] + 1, 0)
    t_e = _ray_segment_t(
        cx, cy, np.take_along_axis(cx, nxt, axis=1), np.take_along_axis(cy, nxt, axis=1), ux[:, None], uy[:, None]
    )
    t_edges = np.where(valid, t_e, -np.inf).max(axis=1)
    t_tan = np.full(len(cx), -np.inf)
    for sign in (-1.0, 1.0):  # the two tangent points of every vertex
        tx = radius_m * np.cos(ph + sign * bt)
        ty = radius_m * np.sin(ph + sign * bt)
        t = _ray_segment_t(tx, ty, cx, cy, ux[:, None], uy[:, None])
        t_tan = np.maximum(t_tan, np.where(valid, t, -np.inf).max(axis=1))
    t_out: FloatArray = np.maximum(t_edges, t_tan)
    return t_out


def _clearance_lower_m(views: ViewSet, vi: IntArray) -> FloatArray:
    """A lower bound on each view's clearance (distance from its origin to the boundary):
    the least distance from the origin to its intervals' blocking lines. The nearest
    boundary point is visible, so it lies on the blocking edge of the interval its
    direction falls in, no nearer than that edge's line."""
    uniq, inv = np.unique(vi, return_inverse=True)
    cnt = views.count[uniq]
    idx = np.repeat(views.start[uniq] - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) + np.arange(int(cnt.sum()))
    owner = np.repeat(np.arange(len(uniq)), cnt)
    o = views.origin_xy[uniq[owner]]
    h = views.line_nx[idx] * o[:, 0] + views.line_ny[idx] * o[:, 1] - views.line_c[idx]  # inf: no line
    out = np.full(len(uniq), np.inf)
    np.minimum.at(out, owner, h)
    clearance: FloatArray = np.maximum(out, 0.0)[inv]
    return clearance


def view_clearance_m(boundary_geom: BaseGeometry, xy: ArrayLike) -> FloatArray:
    """Distance from each point to the room's boundary (the radius of the free disc around it)."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.asarray(shapely.distance(boundary_geom, shapely.points(pts)), dtype=np.float64)
