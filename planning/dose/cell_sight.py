"""Whole cells and regions seen from radial views (:mod:`planning.dose.sight`), vectorized.

Whole cells (for guarantees)
----------------------------
A convex cell ``C`` is wholly visible from ``o`` iff ``conv({o} u C)`` lies in the
closed room: the segments from ``o`` to the cell's vertices do not cross the boundary
(strict point test) and no boundary point juts into the hull between them. By the
radial view, the latter is checked only at the critical angles strictly inside the
cell's angular range: the hull's far side along that ray (its exit from ``C``) must
not lie beyond the nearest boundary on either side of the critical ray. Between
breakpoints both radial functions are distances to a line, whose reciprocals are
sinusoids in the angle; two of those cannot cross twice on an interval shorter than
pi, so the breakpoint checks are exact.

Regions (for lower bounds)
--------------------------
A convex region ``R`` (a stop cell) *sees* a point ``y`` if some point of ``R`` does.
From ``y``'s radial view: a vertex of ``R`` is visible (lenient), or at a critical
angle strictly inside ``R``'s angular range the entry into ``R`` is no farther than the
farther of the two boundary distances there. Exact by the same argument, and erring
towards "seen" in degenerate cases, as a lower bound must.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.dose.sight import DIST_TOL_M, ViewSet, classify, mode_of

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


def critical_between(
    views: ViewSet,
    vi: IntArray,
    qa: FloatArray,
    k: IntArray,
    at_start: BoolArray,
    at_end: BoolArray,
    valid: BoolArray,
) -> tuple[IntArray, IntArray]:
    """(row, critical index) for every critical angle strictly inside each polygon's angular
    range, from its vertices' located directions (all arrays (P, K))."""
    d = np.mod(qa - qa[:, :1] + 2.0, 4.0) - 2.0
    jlo = np.where(valid, d, np.inf).argmin(axis=1)
    jhi = np.where(valid, d, -np.inf).argmax(axis=1)
    r = np.arange(len(vi))
    base = views.start[vi]
    n = views.count[vi]
    klo = k[r, jlo] - base
    adv = np.mod(k[r, jhi] - base - klo, n)
    first = 1 + at_end[r, jlo].astype(np.int64)
    last = adv - at_start[r, jhi].astype(np.int64)
    cnt = np.maximum(0, last - first + 1)
    rows = np.repeat(r, cnt)
    if rows.size == 0:
        return rows, rows
    off = np.arange(int(cnt.sum())) - np.repeat(np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt)
    crit = base[rows] + np.mod(klo[rows] + first[rows] + off, n[rows])
    return rows, crit


def _ray_hits(
    rx: FloatArray, ry: FloatArray, nv: IntArray, dx: FloatArray, dy: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Entry and exit distances of the rays (origin, unit ``(dx, dy)``) through polygons whose
    vertices relative to the origin are ``rx, ry`` (P, K) with ``nv`` valid vertices each."""
    k = rx.shape[1]
    j = np.arange(k)
    nxt = np.where(j[None, :] + 1 < nv[:, None], j[None, :] + 1, 0)
    valid = j[None, :] < nv[:, None]
    ax, ay = rx, ry
    bx = np.take_along_axis(rx, nxt, axis=1)
    by = np.take_along_axis(ry, nxt, axis=1)
    ex, ey = bx - ax, by - ay
    den = dx[:, None] * ey - dy[:, None] * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / den
        lam = (ax * dy[:, None] - ay * dx[:, None]) / den
    hit = valid & (np.abs(den) > 1e-300) & (lam >= -1e-12) & (lam <= 1 + 1e-12) & np.isfinite(t)
    t_in = np.where(hit, t, np.inf).min(axis=1)
    t_out = np.where(hit, t, -np.inf).max(axis=1)
    return t_in, t_out


def polygon_distances(
    ox: FloatArray, oy: FloatArray, verts: FloatArray, nv: IntArray
) -> tuple[FloatArray, FloatArray]:
    """Nearest and farthest distance from points ``(ox, oy)`` (P,) to convex polygons (P, K, 2).

    The nearest is 0 for a point inside (or on) its polygon.
    """
    rx = verts[:, :, 0] - ox[:, None]
    ry = verts[:, :, 1] - oy[:, None]
    k = rx.shape[1]
    j = np.arange(k)
    valid = j[None, :] < nv[:, None]
    d2 = rx * rx + ry * ry
    far = np.sqrt(np.where(valid, d2, 0.0).max(axis=1))
    nxt = np.where(j[None, :] + 1 < nv[:, None], j[None, :] + 1, 0)
    bx = np.take_along_axis(rx, nxt, axis=1)
    by = np.take_along_axis(ry, nxt, axis=1)
    ex, ey = bx - rx, by - ry
    ee = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(ee > 0, -(rx * ex + ry * ey) / ee, 0.0), 0.0, 1.0)
    qx, qy = rx + t * ex, ry + t * ey
    near = np.sqrt(np.where(valid, qx * qx + qy * qy, np.inf).min(axis=1))
    # Inside a convex polygon: the origin is on the same side of every edge.
    cr = rx * ey - ry * ex
    real = valid & (ee > 0)
    inside = np.all(np.where(real, cr >= 0, True), axis=1) | np.all(np.where(real, cr <= 0, True), axis=1)
    inside &= real.any(axis=1) & (nv >= 3)
    return np.where(inside, 0.0, near), far


def _hull_blocked(
    views: ViewSet,
    vi: IntArray,
    rx: FloatArray,
    ry: FloatArray,
    nv: IntArray,
    loc: tuple[FloatArray, IntArray, BoolArray, BoolArray],
    valid: BoolArray,
) -> BoolArray:
    """Rows where the boundary juts into ``conv({o} u C)`` between C's vertices (visible)."""
    qa, k, at_start, at_end = loc
    rows, crit = critical_between(views, vi, qa, k, at_start, at_end, valid)
    bad = np.zeros(len(vi), dtype=bool)
    if rows.size == 0:
        return bad
    far = np.sqrt(np.where(valid, rx * rx + ry * ry, 0.0).max(axis=1))
    need = views.r_near[crit] < far[rows] * (1 + 1e-12) + DIST_TOL_M  # else: boundary beyond C
    rows, crit = rows[need], crit[need]
    if rows.size == 0:
        return bad
    _, t_out = _ray_hits(rx[rows], ry[rows], nv[rows], views.dir_x[crit], views.dir_y[crit])
    hit = np.isfinite(t_out) & (t_out > views.r_near[crit] + DIST_TOL_M)
    bad[rows[hit]] = True
    return bad


def cells_visible(
    views: ViewSet, vi: ArrayLike, verts: ArrayLike, nv: ArrayLike, *, ray: bool = False
) -> BoolArray:
    """Whether each convex cell ``verts[p, :nv[p]]`` is wholly visible from view ``vi[p]``.

    Strict (for guarantees): every vertex visible, and no boundary point inside
    ``conv({o} u C)``. ``ray=True`` uses exact-ray semantics for vertices lying on
    critical directions (see :func:`points_visible`).
    """
    vi_a = np.asarray(vi, dtype=np.int64)
    vv = np.asarray(verts, dtype=np.float64)
    nv_a = np.asarray(nv, dtype=np.int64)
    if vi_a.size == 0:
        return np.zeros(0, dtype=bool)
    p, k = vv.shape[:2]
    valid = np.arange(k)[None, :] < nv_a[:, None]
    # Classify the real vertices only (cells are padded to k by repeating their last one).
    vis_v, loc_v = classify(
        views, np.broadcast_to(vi_a[:, None], (p, k))[valid], vv[:, :, 0][valid], vv[:, :, 1][valid], mode_of(True, ray)
    )
    vis = np.ones((p, k), dtype=bool)
    vis[valid] = vis_v
    ok: BoolArray = np.all(vis, axis=1)
    rows = np.flatnonzero(ok)
    if rows.size:
        last = np.maximum(nv_a - 1, 0)[:, None]
        pad_from = np.where(valid, np.arange(k)[None, :], last)  # padding repeats the last vertex
        flat = np.cumsum(valid.ravel()).reshape(p, k) - 1
        src = np.take_along_axis(flat, pad_from, axis=1)[rows]
        lk = tuple(a[src] for a in (loc_v.qa, loc_v.k, loc_v.at_start, loc_v.at_end))
        rx = vv[rows, :, 0] - views.origin_xy[vi_a[rows], 0][:, None]
        ry = vv[rows, :, 1] - views.origin_xy[vi_a[rows], 1][:, None]
        ok[rows[_hull_blocked(views, vi_a[rows], rx, ry, nv_a[rows], lk, valid[rows])]] = False
    return ok


def lattice_cells_visible(
    views: ViewSet, vi: ArrayLike, points_xy: ArrayLike, corners: ArrayLike
) -> tuple[BoolArray, FloatArray]:
    """Whole-cell visibility of quadrilateral cells sharing corner points: (S, C), and the
    distance from each view to each cell's farthest corner (S, C).

    ``points_xy`` (U, 2) are the corners, ``corners`` (C, 4) index them per cell
    (counter-clockwise). Each corner is classified once per view.
    """
    vi_a = np.asarray(vi, dtype=np.int64)
    pts = np.asarray(points_xy, dtype=np.float64)
    cn = np.asarray(corners, dtype=np.int64)
    s_n, u_n = len(vi_a), len(pts)
    vis, loc = classify(views, np.repeat(vi_a, u_n), np.tile(pts[:, 0], s_n), np.tile(pts[:, 1], s_n), "strict")
    base = (np.arange(s_n) * u_n)[:, None]
    f = [base + cn[None, :, j] for j in range(4)]  # (S, C) flat index of corner j
    ok = vis[f[0]] & vis[f[1]] & vis[f[2]] & vis[f[3]]
    ox = views.origin_xy[vi_a, 0][:, None]
    oy = views.origin_xy[vi_a, 1][:, None]
    d2 = ((pts[None, :, 0] - ox) ** 2 + (pts[None, :, 1] - oy) ** 2).ravel()
    far = np.sqrt(np.maximum(np.maximum(d2[f[0]], d2[f[1]]), np.maximum(d2[f[2]], d2[f[3]])))
    si, ci = np.nonzero(ok)
    if si.size:
        fp = [fj[si, ci] for fj in f]
        # No critical angle between the corners when all four fall strictly inside one interval.
        k0 = loc.k[fp[0]]
        same = (loc.k[fp[1]] == k0) & (loc.k[fp[2]] == k0) & (loc.k[fp[3]] == k0)
        flag = loc.at_start | loc.at_end
        same &= ~(flag[fp[0]] | flag[fp[1]] | flag[fp[2]] | flag[fp[3]])
        keep = np.flatnonzero(~same)
        si, ci = si[keep], ci[keep]
        fq = np.stack([fj[keep] for fj in fp], axis=1)  # (P, 4)
        if si.size:
            lk = (loc.qa[fq], loc.k[fq], loc.at_start[fq], loc.at_end[fq])
            vxy = pts[cn[ci]]
            rx = vxy[:, :, 0] - views.origin_xy[vi_a[si], 0][:, None]
            ry = vxy[:, :, 1] - views.origin_xy[vi_a[si], 1][:, None]
            valid = np.ones((len(si), 4), dtype=bool)
            bad = _hull_blocked(views, vi_a[si], rx, ry, np.full(len(si), 4, dtype=np.int64), lk, valid)
            ok[si[bad], ci[bad]] = False
    return ok, far


def regions_seen(views: ViewSet, vi: ArrayLike, verts: ArrayLike, nv: ArrayLike) -> BoolArray:
    """Whether some point of each convex region ``verts[p, :nv[p]]`` sees view ``vi[p]``'s
    viewpoint (lenient: never denies sight that exists; for lower bounds)."""
    vi_a = np.asarray(vi, dtype=np.int64)
    vv = np.asarray(verts, dtype=np.float64)
    nv_a = np.asarray(nv, dtype=np.int64)
    if vi_a.size == 0:
        return np.zeros(0, dtype=bool)
    p, k = vv.shape[:2]
    valid = np.arange(k)[None, :] < nv_a[:, None]
    vis, loc = classify(views, np.repeat(vi_a, k), vv[:, :, 0].ravel(), vv[:, :, 1].ravel(), "lenient")
    seen: BoolArray = np.any(vis.reshape(p, k) & valid, axis=1)
    ox, oy = views.origin_xy[vi_a, 0], views.origin_xy[vi_a, 1]
    rows = np.flatnonzero(~seen)
    if rows.size == 0:
        return seen
    near, _ = polygon_distances(ox[rows], oy[rows], vv[rows], nv_a[rows])
    seen[rows[near <= 0.0]] = True
    rows = rows[near > 0.0]
    near = near[near > 0.0]
    if rows.size == 0:
        return seen
    sh = (p, k)
    r_rows, crit = critical_between(
        views, vi_a[rows], loc.qa.reshape(sh)[rows], loc.k.reshape(sh)[rows], loc.at_start.reshape(sh)[rows],
        loc.at_end.reshape(sh)[rows], valid[rows],
    )
    if r_rows.size == 0:
        return seen
    need = views.r_far[crit] >= near[r_rows] - DIST_TOL_M
    r_rows, crit = r_rows[need], crit[need]
    if r_rows.size == 0:
        return seen
    rr = rows[r_rows]
    rx = vv[rr, :, 0] - ox[rr][:, None]
    ry = vv[rr, :, 1] - oy[rr][:, None]
    t_in, _ = _ray_hits(rx, ry, nv_a[rr], views.dir_x[crit], views.dir_y[crit])
    good = np.isfinite(t_in) & (t_in <= views.r_far[crit] + DIST_TOL_M)
    seen[rr[good]] = True
    return seen
