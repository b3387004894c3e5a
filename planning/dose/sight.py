"""Line of sight for the dose LP: exact visibility in a polygon with holes, vectorized.

The LP needs, for very many (viewpoint, target) pairs, whether a point, or a whole
convex cell, is visible from a viewpoint. Looping over pairs in Python is what made
the authors' planner take minutes; here each viewpoint gets a *radial view* built in
a few vectorized numpy passes, and any number of targets is then classified against
it with a binary search and a few flops each.

Radial view of a viewpoint ``o`` strictly inside the room
---------------------------------------------------------
Sort the room's vertices by angle around ``o`` (a pseudo-angle in [0, 4), monotone in
the true angle and free of trigonometry); equal angles are merged. Between two
consecutive *critical angles* no vertex direction lies, so the set of room edges the
ray crosses is constant, and so is the nearest of them (edges do not cross each
other): one line per elementary interval. A point ``p`` whose direction falls inside
interval ``k`` is visible iff it lies on ``o``'s (closed) side of that interval's line.
A point exactly on a critical direction (within ``ANGLE_TOL``) is tested against both
neighbouring intervals: ``strict`` needs both (never claims sight past a vertex the
ray only grazes; used for guarantees), ``lenient`` needs one (never denies sight; used
for lower bounds). The nearest edge per interval is found from the (interval, edge)
pairs an edge actually spans, about (intervals x edges a ray crosses), not intervals x
edges.

Whole cells and regions are classified against the views in
:mod:`planning.dose.cell_sight`; what a whole disc around a viewpoint sees (a robot that
may dwell anywhere near its stop) in :mod:`planning.dose.disc_sight`. Slow references
(shapely ``covers`` on a LineString or a hull) are here for tests.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry.base import BaseGeometry

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
#: a chunk of views as arrays by field name (the ViewSet fields and "count")
Part = dict[str, NDArray[Any]]

#: Pseudo-angles (range [0, 4) per turn) closer than this are the same direction.
ANGLE_TOL = 1e-10
#: Distances (m) within this of a line or a boundary count as on it.
DIST_TOL_M = 1e-9
#: Views are searched in chunks of this many so that the search keys keep precision.
_KEY_CHUNK = 2048
#: Viewpoints processed together when building views (bounds temporary memory).
_BUILD_CHUNK = 48


def pseudo_angle(dx: ArrayLike, dy: ArrayLike) -> FloatArray:
    """A trig-free angle in [-ANGLE_TOL, 4 - ANGLE_TOL), monotone in ``atan2(dy, dx)`` mod 2 pi.

    0 is +x, 1 is +y, 2 is -x, 3 is -y. Values within ``ANGLE_TOL`` of a full turn are
    shifted to just below 0 so that directions a hair apart across +x compare as close.
    """
    x = np.asarray(dx, dtype=np.float64)
    y = np.asarray(dy, dtype=np.float64)
    s = np.abs(x) + np.abs(y)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(s > 0, y / np.where(s > 0, s, 1.0), 0.0)
    a = np.where(x >= 0, np.where(y >= 0, t, 4.0 + t), 2.0 - t)
    return np.where(a > 4.0 - ANGLE_TOL, a - 4.0, a)


@dataclass(frozen=True)
class Boundary:
    """The room's boundary as flat arrays: vertices of every ring and the edges between them.

    Internally (:func:`build_chunk`) the arrays may also be 2-D, one row per viewpoint:
    a boundary of its own for each (the disc views)."""

    vx: FloatArray
    vy: FloatArray
    edge_a: IntArray  # index of each edge's first vertex
    edge_b: IntArray  # index of each edge's second vertex

    @classmethod
    def from_polygon(cls, room: shapely.Polygon | shapely.MultiPolygon) -> Boundary:
        xs: list[FloatArray] = []
        ys: list[FloatArray] = []
        ea: list[IntArray] = []
        eb: list[IntArray] = []
        offset = 0
        for ring in rings(room):
            c = np.asarray(ring.coords, dtype=np.float64)[:-1]
            n = len(c)
            if n < 3:
                continue
            xs.append(c[:, 0])
            ys.append(c[:, 1])
            idx = np.arange(n, dtype=np.int64)
            ea.append(offset + idx)
            eb.append(offset + (idx + 1) % n)
            offset += n
        return cls(np.concatenate(xs), np.concatenate(ys), np.concatenate(ea), np.concatenate(eb))

    @property
    def n_vertices(self) -> int:
        return int(self.vx.shape[-1])


def rings(geom: shapely.Polygon | shapely.MultiPolygon) -> list[shapely.LinearRing]:
    out: list[shapely.LinearRing] = []
    for poly in shapely.get_parts(geom):
        out.append(poly.exterior)
        out.extend(poly.interiors)
    return out


@dataclass(frozen=True)
class ViewSet:
    """Radial views of ``n_views`` viewpoints, packed in flat arrays (view ``i`` owns
    ``[start[i], start[i] + count[i])``). Entry ``k`` is a critical angle and the
    elementary interval from it to the next critical angle of the same view."""

    origin_xy: FloatArray  # (S, 2)
    start: IntArray  # (S,)
    count: IntArray  # (S,)
    angle: FloatArray  # (M,) pseudo-angle of critical direction k
    key: FloatArray  # (M,) (view % _KEY_CHUNK) * 4 + angle, sorted within each key chunk
    dir_x: FloatArray  # (M,) unit vector of critical direction k
    dir_y: FloatArray
    line_nx: FloatArray  # (M,) interval k's blocking line: n . p - c >= 0 is the origin's side
    line_ny: FloatArray
    line_c: FloatArray
    r_near: FloatArray  # (M,) min of the boundary distances on both sides of critical ray k
    r_far: FloatArray  # (M,) max of them
    r_start: FloatArray  # (M,) boundary distance at the start of interval k
    r_end: FloatArray  # (M,) boundary distance at the end of interval k
    #: growable buffers this set's arrays are the prefix of (see :meth:`concat`)
    _store: _ViewStore | None = field(default=None, repr=False, compare=False)
    #: 0: what each origin sees; r > 0: what every point of the disc of radius r around
    #: each origin sees (:func:`.disc_sight.disc_views`)
    disc_radius_m: float = 0.0

    @property
    def n_views(self) -> int:
        return len(self.start)

    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in _VIEW_FIELDS + _ENTRY_FIELDS)

    def concat(self, other: ViewSet) -> ViewSet:
        """The views of ``self`` followed by those of ``other``.

        Sets grown view by view (the planner adds candidate stops in many small steps)
        append into spare capacity instead of copying everything each time: the arrays
        of ``self`` are a prefix of growable buffers, and appending after the last set
        made from them leaves every earlier set's prefix untouched.
        """
        store = self._store
        if store is None or not store.ends_at(self):
            store = _ViewStore(self)
        return store.append(other)

    def polygon_ring_xy(self, view: int) -> FloatArray:
        """Vertices (ccw) of the exact visibility polygon of view ``view``."""
        s, n = int(self.start[view]), int(self.count[view])
        sl = slice(s, s + n)
        ox, oy = self.origin_xy[view]
        prev_end = np.roll(self.r_end[sl], 1)
        d = np.stack([self.dir_x[sl], self.dir_y[sl]], axis=1)
        pts = np.empty((2 * n, 2))
        pts[0::2] = np.array([ox, oy]) + d * prev_end[:, None]
        pts[1::2] = np.array([ox, oy]) + d * self.r_start[sl][:, None]
        keep = np.ones(2 * n, dtype=bool)
        keep[1::2] = np.abs(self.r_start[sl] - prev_end) > DIST_TOL_M
        return pts[keep]

    def polygon_area_m2(self, view: int) -> float:
        """Exact area of the visibility polygon (sum of the interval triangles)."""
        s, n = int(self.start[view]), int(self.count[view])
        sl = slice(s, s + n)
        nxt = np.roll(np.arange(s, s + n), -1)
        cross = self.dir_x[sl] * self.dir_y[nxt] - self.dir_y[sl] * self.dir_x[nxt]
        return float(0.5 * np.sum(self.r_start[sl] * self.r_end[sl] * cross))

    def farthest_m(self, view: int) -> float:
        """Distance from the viewpoint to the farthest visible point."""
        s, n = int(self.start[view]), int(self.count[view])
        return float(max(self.r_start[s : s + n].max(), self.r_end[s : s + n].max()))


_VIEW_FIELDS = ("origin_xy", "start", "count")
_ENTRY_FIELDS = (
    "angle", "key", "dir_x", "dir_y", "line_nx", "line_ny", "line_c", "r_near", "r_far", "r_start", "r_end",
)


class _ViewStore:
    """Growable buffers behind :meth:`ViewSet.concat` (capacity doubles when full)."""

    def __init__(self, views: ViewSet) -> None:
        self.disc_radius_m = views.disc_radius_m
        self.n_views = views.n_views
        self.n_entries = len(views.angle)
        self.buf: dict[str, np.ndarray] = {}
        for f in _VIEW_FIELDS + _ENTRY_FIELDS:
            a = getattr(views, f)
            cap = max(16, 2 * len(a))
            b = np.empty((cap,) + a.shape[1:], dtype=a.dtype)
            b[: len(a)] = a
            self.buf[f] = b

    def ends_at(self, views: ViewSet) -> bool:
        """Whether ``views`` is the last set made from these buffers."""
        return (
            views.n_views == self.n_views
            and len(views.angle) == self.n_entries
            and views.angle.base is self.buf["angle"]
        )

    def _reserve(self, f: str, need: int) -> np.ndarray:
        b = self.buf[f]
        if need > len(b):
            grown = np.empty((max(need, 2 * len(b)),) + b.shape[1:], dtype=b.dtype)
            used = self.n_views if f in _VIEW_FIELDS else self.n_entries
            grown[:used] = b[:used]
            self.buf[f] = b = grown
        return b

    def append(self, other: ViewSet) -> ViewSet:
        if other.disc_radius_m != self.disc_radius_m:
            raise ValueError(
                f"cannot join views for a disc of {other.disc_radius_m} m to views for {self.disc_radius_m} m"
            )
        v0, e0 = self.n_views, self.n_entries
        v1, e1 = v0 + other.n_views, e0 + len(other.angle)
        view_of = v0 + np.repeat(np.arange(other.n_views, dtype=np.int64), other.count)
        new = {
            "origin_xy": other.origin_xy,
            "start": other.start + e0,
            "count": other.count,
            "key": (view_of % _KEY_CHUNK) * 4.0 + other.angle,
        }
        for f in _VIEW_FIELDS:
            self._reserve(f, v1)[v0:v1] = new.get(f, getattr(other, f))
        for f in _ENTRY_FIELDS:
            self._reserve(f, e1)[e0:e1] = new.get(f, getattr(other, f))
        self.n_views, self.n_entries = v1, e1
        arrays = {f: self.buf[f][:v1] for f in _VIEW_FIELDS}
        arrays.update({f: self.buf[f][:e1] for f in _ENTRY_FIELDS})
        return ViewSet(**arrays, _store=self, disc_radius_m=self.disc_radius_m)


def build_views(boundary: Boundary, origins_xy: ArrayLike) -> ViewSet:
    """Radial views of the given viewpoints (each strictly inside the room)."""
    origins = np.asarray(origins_xy, dtype=np.float64).reshape(-1, 2)
    parts = [
        build_chunk(boundary, origins[i : i + _BUILD_CHUNK]) for i in range(0, len(origins), _BUILD_CHUNK)
    ]
    if not parts:
        raise ValueError("build_views needs at least one viewpoint")
    return join_parts(parts, origins)


def join_parts(
    parts: list[Part], origins: FloatArray, disc_radius_m: float = 0.0
) -> ViewSet:
    counts = np.concatenate([p["count"] for p in parts])
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "count"}
    view_of = np.repeat(np.arange(len(origins), dtype=np.int64), counts)
    key = (view_of % _KEY_CHUNK) * 4.0 + cat["angle"]
    entries: dict[str, Any] = {f: cat[f] for f in _ENTRY_FIELDS if f != "key"}
    return ViewSet(
        origin_xy=origins, start=start, count=counts.astype(np.int64), key=key, disc_radius_m=disc_radius_m, **entries
    )


def build_chunk(
    b: Boundary, origins: FloatArray, pairs_out: dict[str, IntArray] | None = None
) -> Part:
    """Radial views of ``origins`` among the edges of ``b`` (which must not cross each
    other). ``pairs_out``, if given, receives every (interval, edge) pair where the edge
    spans the interval (``ivl``, ``edge``) and each interval's blocking edge
    (``edge_of``, -1 for none)."""
    per_view = b.vx.ndim == 2  # each origin has its own boundary (rows of b's arrays)
    vxa = b.vx if per_view else b.vx[None, :]
    vya = b.vy if per_view else b.vy[None, :]
    rx = vxa - origins[:, 0:1]  # (S, n)
    ry = vya - origins[:, 1:2]
    cd = _critical_directions(rx, ry)
    edge_of, ea, eb = _blocking_edges(b, rx, ry, cd, per_view, pairs_out)
    return _interval_lines(vxa, vya, ea, eb, origins, cd, edge_of, per_view)


@dataclass(frozen=True)
class _Critical:
    """The critical directions of a chunk of views (flat over the views, as in ViewSet)."""

    m: IntArray  # (S,) critical angles per view
    pos: IntArray  # (S, n) group (critical angle) of each vertex, local to its view
    start: IntArray  # (S,) first entry of each view
    angle: FloatArray  # (M,) pseudo-angle of each critical direction
    ux: FloatArray  # (M,) its unit vector
    uy: FloatArray
    view_of: IntArray  # (M,) view of each entry
    nxt: IntArray  # (M,) next entry of the same view
    prv: IntArray  # (M,) previous entry of the same view
    mx: FloatArray  # (M,) unit vector of the interval's mid-ray
    my: FloatArray


def _critical_directions(rx: FloatArray, ry: FloatArray) -> _Critical:
    """Critical directions of views whose vertices are ``(rx, ry)`` (S, n) relative to
    their origins: the vertices' directions, sorted, equal angles merged."""
    s_n, n = rx.shape
    pa = pseudo_angle(rx, ry)
    order = np.argsort(pa, axis=1, kind="stable")
    sa = np.take_along_axis(pa, order, axis=1)
    new = np.ones((s_n, n), dtype=bool)
    new[:, 1:] = np.diff(sa, axis=1) > ANGLE_TOL
    gid = np.cumsum(new, axis=1) - 1  # group (critical angle) of each sorted vertex
    m = gid[:, -1] + 1  # critical angles per view
    pos = np.empty_like(gid)
    np.put_along_axis(pos, order, gid, axis=1)  # group of each vertex
    start = np.concatenate([[0], np.cumsum(m)[:-1]])
    # Critical directions: the first vertex of each group.
    rows, cols = np.nonzero(new)
    crit_vertex = order[rows, cols]
    angle = sa[rows, cols]
    cdx = rx[rows, crit_vertex]
    cdy = ry[rows, crit_vertex]
    norm = np.hypot(cdx, cdy)
    norm[norm == 0] = 1.0
    ux, uy = cdx / norm, cdy / norm
    total = int(m.sum())
    view_of = np.repeat(np.arange(s_n), m)
    local = np.arange(total) - start[view_of]
    nxt = start[view_of] + (local + 1) % m[view_of]
    prv = start[view_of] + (local - 1) % m[view_of]
    # Mid-ray of each interval: rotate its start direction by half the interval.
    theta = np.arctan2(ux * uy[nxt] - uy * ux[nxt], ux * ux[nxt] + uy * uy[nxt])
    theta = np.where(theta <= 0, theta + 2 * math.pi, theta)
    if total == s_n:  # a single critical angle: degenerate, whole turn
        theta[:] = 2 * math.pi
    half = 0.5 * theta
    ch, sh = np.cos(half), np.sin(half)
    mx = ux * ch - uy * sh
    my = ux * sh + uy * ch
    return _Critical(m, pos, start, angle, ux, uy, view_of, nxt, prv, mx, my)


def _blocking_edges(
    b: Boundary, rx: FloatArray, ry: FloatArray, cd: _Critical, per_view: bool,
    pairs_out: dict[str, IntArray] | None,
) -> tuple[IntArray, IntArray, IntArray]:
    """The nearest edge along each interval's mid-ray (-1: none), from the (interval,
    edge) pairs where the edge spans the interval; and the edges' endpoints per view."""
    s_n = len(rx)
    m, start = cd.m, cd.start
    # (interval, edge) pairs: edge spans the intervals from its ccw-first endpoint's group.
    if per_view:
        ea, eb = b.edge_a, b.edge_b
        ax, ay = np.take_along_axis(rx, ea, axis=1), np.take_along_axis(ry, ea, axis=1)
        bx, by = np.take_along_axis(rx, eb, axis=1), np.take_along_axis(ry, eb, axis=1)
    else:
        ea, eb = np.broadcast_to(b.edge_a, (s_n, len(b.edge_a))), np.broadcast_to(b.edge_b, (s_n, len(b.edge_b)))
        ax, ay, bx, by = rx[:, b.edge_a], ry[:, b.edge_a], rx[:, b.edge_b], ry[:, b.edge_b]
    cr = ax * by - ay * bx
    lab = np.hypot(ax, ay) * np.hypot(bx, by)
    forward = cr > 0
    ia, ib = np.take_along_axis(cd.pos, ea, axis=1), np.take_along_axis(cd.pos, eb, axis=1)
    st = np.where(forward, ia, ib)
    en = np.where(forward, ib, ia)
    span = (en - st) % m[:, None]
    span[np.abs(cr) <= 1e-14 * lab] = 0  # edge collinear with the origin: spans no interval
    sv, se = np.nonzero(span)
    sp = span[sv, se]
    pair_view = np.repeat(sv, sp)
    pair_edge = np.repeat(se, sp)
    first = np.concatenate([[0], np.cumsum(sp)[:-1]])
    within = np.arange(int(sp.sum())) - np.repeat(first, sp)
    pair_ivl = start[pair_view] + (np.repeat(st[sv, se], sp) + within) % m[pair_view]
    # Distance along the interval's mid-ray to the edge.
    pax, pay = ax[pair_view, pair_edge], ay[pair_view, pair_edge]
    pex = bx[pair_view, pair_edge] - pax
    pey = by[pair_view, pair_edge] - pay
    den = cd.mx[pair_ivl] * pey - cd.my[pair_ivl] * pex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (pax * pey - pay * pex) / den
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    total = int(m.sum())
    best = np.full(total, np.inf)
    np.minimum.at(best, pair_ivl, t)
    win = np.flatnonzero((t == best[pair_ivl]) & np.isfinite(t))
    edge_of = np.full(total, -1, dtype=np.int64)
    edge_of[pair_ivl[win]] = pair_edge[win]
    if pairs_out is not None:
        pairs_out.update(ivl=pair_ivl, edge=pair_edge, edge_of=edge_of)
    return edge_of, ea, eb


def _interval_lines(
    vxa: FloatArray, vya: FloatArray, ea: IntArray, eb: IntArray, origins: FloatArray, cd: _Critical,
    edge_of: IntArray, per_view: bool,
) -> Part:
    """The views' entries: each interval's blocking line, oriented so the origin's side is
    positive, and the boundary distances along its critical rays."""
    view_of, ux, uy, nxt, prv = cd.view_of, cd.ux, cd.uy, cd.nxt, cd.prv
    has = edge_of >= 0
    e = np.where(has, edge_of, 0)
    e_a, e_b = ea[view_of, e], eb[view_of, e]
    lax = vxa[view_of if per_view else 0, e_a]
    lay = vya[view_of if per_view else 0, e_a]
    lex = vxa[view_of if per_view else 0, e_b] - lax
    ley = vya[view_of if per_view else 0, e_b] - lay
    ln = np.hypot(lex, ley)
    ln[ln == 0] = 1.0
    nx, ny = -ley / ln, lex / ln
    ox, oy = origins[view_of, 0], origins[view_of, 1]
    side = nx * (ox - lax) + ny * (oy - lay)
    sgn = np.where(side < 0, -1.0, 1.0)
    nx, ny = nx * sgn, ny * sgn
    c = nx * lax + ny * lay
    h = nx * ox + ny * oy - c  # origin's distance from the line (>= 0)
    nx = np.where(has, nx, 0.0)
    ny = np.where(has, ny, 0.0)
    c = np.where(has, c, -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_start = np.where(has, h / -(nx * ux + ny * uy), np.inf)
        r_end = np.where(has, h / -(nx * ux[nxt] + ny * uy[nxt]), np.inf)
    r_start = np.where(r_start >= 0, r_start, np.inf)
    r_end = np.where(r_end >= 0, r_end, np.inf)
    r_near = np.minimum(r_end[prv], r_start)
    r_far = np.maximum(r_end[prv], r_start)
    return {
        "count": cd.m.astype(np.int64),
        "angle": cd.angle,
        "dir_x": ux,
        "dir_y": uy,
        "line_nx": nx,
        "line_ny": ny,
        "line_c": c,
        "r_near": r_near,
        "r_far": r_far,
        "r_start": r_start,
        "r_end": r_end,
    }


@dataclass(frozen=True)
class Located:
    qa: FloatArray  # query pseudo-angle
    k: IntArray  # interval containing the direction (global index)
    nxt: IntArray  # next interval (its start is interval k's end)
    prv: IntArray  # previous interval
    at_start: BoolArray  # direction within ANGLE_TOL of interval k's start angle
    at_end: BoolArray  # ... of its end angle


def locate(views: ViewSet, vi: IntArray, qa: FloatArray) -> Located:
    """Interval of each query pseudo-angle ``qa`` in view ``vi`` (1-D arrays)."""
    if views.n_views <= _KEY_CHUNK:
        k = np.searchsorted(views.key, vi * 4.0 + qa, side="right") - 1
    else:
        k = np.empty(len(vi), dtype=np.int64)
        chunk = vi // _KEY_CHUNK
        qkey = (vi % _KEY_CHUNK) * 4.0 + qa
        for c in np.unique(chunk):
            sel = np.flatnonzero(chunk == c)
            first_view = int(c) * _KEY_CHUNK
            last_view = min((int(c) + 1) * _KEY_CHUNK, views.n_views) - 1
            a0 = int(views.start[first_view])
            a1 = int(views.start[last_view] + views.count[last_view])
            k[sel] = a0 + np.searchsorted(views.key[a0:a1], qkey[sel], side="right") - 1
    s0 = views.start[vi]
    cnt = views.count[vi]
    k = np.where(k < s0, s0 + cnt - 1, k)  # before the first critical angle: wraps to the last
    local = k - s0
    nxt = np.where(local + 1 < cnt, k + 1, s0)
    prv = np.where(local > 0, k - 1, s0 + cnt - 1)
    d_start = qa - views.angle[k]
    d_start = np.where(d_start < 0, d_start + 4.0, d_start)
    d_end = views.angle[nxt] - qa
    d_end = np.where(d_end < 0, d_end + 4.0, d_end)
    return Located(qa, k, nxt, prv, d_start < ANGLE_TOL, d_end < ANGLE_TOL)


def _side(views: ViewSet, k: IntArray, px: FloatArray, py: FloatArray) -> BoolArray:
    return views.line_nx[k] * px + views.line_ny[k] * py - views.line_c[k] >= -DIST_TOL_M


def classify(
    views: ViewSet, vi: IntArray, x: FloatArray, y: FloatArray, mode: str
) -> tuple[BoolArray, Located]:
    """Visibility of points (1-D arrays) and where they fall in their views."""
    ox, oy = views.origin_xy[vi, 0], views.origin_xy[vi, 1]
    loc = locate(views, vi, pseudo_angle(x - ox, y - oy))
    vis = _side(views, loc.k, x, y)
    at_start = loc.at_start
    at_end = loc.at_end
    crit = at_start | at_end
    if np.any(crit):
        c = np.flatnonzero(crit)
        if mode == "ray":
            dist = np.hypot(x[c] - ox[c], y[c] - oy[c])
            far = np.where(at_start[c], views.r_far[loc.k[c]], views.r_far[loc.nxt[c]])
            vis[c] = dist <= far + DIST_TOL_M
        else:
            vp = np.where(at_start[c], _side(views, loc.prv[c], x[c], y[c]), mode == "strict")
            vn = np.where(at_end[c], _side(views, loc.nxt[c], x[c], y[c]), mode == "strict")
            if mode == "strict":
                vis[c] = vis[c] & vp & vn
            else:
                vis[c] = vis[c] | vp | vn
    vis |= (x == ox) & (y == oy)
    return vis, loc


def mode_of(strict: bool, ray: bool) -> str:
    return "ray" if ray else ("strict" if strict else "lenient")


def points_visible(
    views: ViewSet, vi: ArrayLike, px: ArrayLike, py: ArrayLike, *, strict: bool = True, ray: bool = False
) -> BoolArray:
    """Whether point ``(px, py)`` is visible from view ``vi`` (arrays broadcast together).

    For a point on a critical direction (within ``ANGLE_TOL``): ``strict`` needs the
    visible side of both neighbouring intervals (guarantees: never claims sight past a
    vertex the ray grazes); ``strict=False`` needs one (lower bounds: never denies sight).
    ``ray=True`` takes the exact ray's semantics instead (a grazed reflex vertex does not
    block; the point must be no farther than the farther of the two boundary distances),
    for points constructed on window edges of visibility polygons.
    """
    vi_a, px_a, py_a = np.broadcast_arrays(
        np.asarray(vi, dtype=np.int64), np.asarray(px, dtype=np.float64), np.asarray(py, dtype=np.float64)
    )
    if vi_a.size == 0:
        return np.zeros(vi_a.shape, dtype=bool)
    vis, _ = classify(views, vi_a.ravel(), px_a.ravel(), py_a.ravel(), mode_of(strict, ray))
    return vis.reshape(vi_a.shape)


# --- slow references (tests) ---------------------------------------------------------


def segment_visible_reference(room: BaseGeometry, p_xy: ArrayLike, q_xy: ArrayLike) -> bool:
    """Reference: the closed segment p-q lies in the closed room."""
    p = np.asarray(p_xy, dtype=float)
    q = np.asarray(q_xy, dtype=float)
    if np.allclose(p, q):
        return bool(room.covers(shapely.Point(p)))
    return bool(room.covers(shapely.LineString([p, q])))


def cell_visible_reference(room: BaseGeometry, o_xy: ArrayLike, cell: BaseGeometry) -> bool:
    """Reference: ``conv({o} u cell)`` lies in the closed room."""
    hull = shapely.convex_hull(shapely.union(cell, shapely.Point(np.asarray(o_xy, dtype=float))))
    return bool(room.covers(hull))
