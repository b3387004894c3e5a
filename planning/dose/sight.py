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

Slow references (shapely ``covers`` on a LineString or a hull) are here for tests.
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
_Part = dict[str, NDArray[Any]]

#: Pseudo-angles (range [0, 4) per turn) closer than this are the same direction.
ANGLE_TOL = 1e-10
#: Distances (m) within this of a line or a boundary count as on it.
DIST_TOL_M = 1e-9
#: Views are searched in chunks of this many so that the search keys keep precision.
_KEY_CHUNK = 2048
#: Viewpoints processed together when building views (bounds temporary memory).
_BUILD_CHUNK = 48
#: Stops whose disc views are built together (bounds temporary memory).
_DISC_CHUNK = 8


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

    Internally (:func:`_build_chunk`) the arrays may also be 2-D, one row per viewpoint:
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
        for ring in _rings(room):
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


def _rings(geom: shapely.Polygon | shapely.MultiPolygon) -> list[shapely.LinearRing]:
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
    #: each origin sees (:func:`disc_views`)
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
        _build_chunk(boundary, origins[i : i + _BUILD_CHUNK]) for i in range(0, len(origins), _BUILD_CHUNK)
    ]
    if not parts:
        raise ValueError("build_views needs at least one viewpoint")
    return _join_parts(parts, origins)


def _join_parts(
    parts: list[_Part], origins: FloatArray, disc_radius_m: float = 0.0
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


def reflex_vertices(room: shapely.Polygon | shapely.MultiPolygon) -> FloatArray:
    """The room's reflex vertices (interior angle over pi), holes' corners included: the
    only places where the boundary can cut into the room (and so block a segment between
    two of its points)."""
    # a repeated point would make a zero-length edge and hide the turn at its corner
    oriented = shapely.orient_polygons(shapely.remove_repeated_points(room, 0.0), exterior_cw=False)
    out: list[FloatArray] = []
    for ring in _rings(oriented):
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
    return _join_parts(parts, views.origin_xy[idx].copy(), disc_radius_m=float(radius_m))


def _disc_view_chunk(views: ViewSet, ids: IntArray, w: FloatArray, radius_m: float) -> _Part:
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
) -> _Part:
    """Radial views of origins ``o`` (S, 2) among segments that may cross each other (a
    boundary per origin: rows of ``vx``, ``vy``, ``ea``, ``eb``), out to ``reach_m`` per
    origin (beyond it something nearer blocks every ray).

    :func:`_build_chunk` takes the nearest segment at each interval's mid-ray; that is
    right all across the interval unless a segment spanning it crosses the winner inside
    it. Each such crossing (within reach) becomes a vertex, so a critical direction, and
    the views are built again until no interval holds one: every change of the nearest
    segment is a crossing of the winner with a segment spanning the interval.
    """
    s_n = len(o)
    for _ in range(64):
        pairs: dict[str, IntArray] = {}
        part = _build_chunk(Boundary(vx, vy, ea, eb), o, pairs)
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


def _merge_flat(part: _Part, o: FloatArray) -> _Part:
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
    out: _Part = {"count": new_cnt}
    for f in ("angle", "dir_x", "dir_y", "line_nx", "line_ny", "line_c", "r_start"):
        out[f] = np.asarray(part[f])[kept]
    out["r_end"] = r_end[last]
    prv_k = new_start[kv] + (lk - 1) % new_cnt[kv]
    out["r_near"] = np.minimum(out["r_end"][prv_k], out["r_start"])
    out["r_far"] = np.maximum(out["r_end"][prv_k], out["r_start"])
    return out


def _build_chunk(
    b: Boundary, origins: FloatArray, pairs_out: dict[str, IntArray] | None = None
) -> _Part:
    """Radial views of ``origins`` among the edges of ``b`` (which must not cross each
    other). ``pairs_out``, if given, receives every (interval, edge) pair where the edge
    spans the interval (``ivl``, ``edge``) and each interval's blocking edge
    (``edge_of``, -1 for none)."""
    s_n = len(origins)
    n = b.n_vertices
    per_view = b.vx.ndim == 2  # each origin has its own boundary (rows of b's arrays)
    vxa = b.vx if per_view else b.vx[None, :]
    vya = b.vy if per_view else b.vy[None, :]
    rx = vxa - origins[:, 0:1]  # (S, n)
    ry = vya - origins[:, 1:2]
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
    ia, ib = np.take_along_axis(pos, ea, axis=1), np.take_along_axis(pos, eb, axis=1)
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
    den = mx[pair_ivl] * pey - my[pair_ivl] * pex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (pax * pey - pay * pex) / den
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    best = np.full(total, np.inf)
    np.minimum.at(best, pair_ivl, t)
    win = np.flatnonzero((t == best[pair_ivl]) & np.isfinite(t))
    edge_of = np.full(total, -1, dtype=np.int64)
    edge_of[pair_ivl[win]] = pair_edge[win]
    if pairs_out is not None:
        pairs_out.update(ivl=pair_ivl, edge=pair_edge, edge_of=edge_of)
    # The interval's blocking line, oriented so the origin's side is positive.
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
        "count": m.astype(np.int64),
        "angle": angle,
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
class _Located:
    qa: FloatArray  # query pseudo-angle
    k: IntArray  # interval containing the direction (global index)
    nxt: IntArray  # next interval (its start is interval k's end)
    prv: IntArray  # previous interval
    at_start: BoolArray  # direction within ANGLE_TOL of interval k's start angle
    at_end: BoolArray  # ... of its end angle


def _locate(views: ViewSet, vi: IntArray, qa: FloatArray) -> _Located:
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
    return _Located(qa, k, nxt, prv, d_start < ANGLE_TOL, d_end < ANGLE_TOL)


def _side(views: ViewSet, k: IntArray, px: FloatArray, py: FloatArray) -> BoolArray:
    return views.line_nx[k] * px + views.line_ny[k] * py - views.line_c[k] >= -DIST_TOL_M


def _classify(
    views: ViewSet, vi: IntArray, x: FloatArray, y: FloatArray, mode: str
) -> tuple[BoolArray, _Located]:
    """Visibility of points (1-D arrays) and where they fall in their views."""
    ox, oy = views.origin_xy[vi, 0], views.origin_xy[vi, 1]
    loc = _locate(views, vi, pseudo_angle(x - ox, y - oy))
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


def _mode(strict: bool, ray: bool) -> str:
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
    vis, _ = _classify(views, vi_a.ravel(), px_a.ravel(), py_a.ravel(), _mode(strict, ray))
    return vis.reshape(vi_a.shape)


def _critical_between(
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
    rows, crit = _critical_between(views, vi, qa, k, at_start, at_end, valid)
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
    vis_v, loc_v = _classify(
        views, np.broadcast_to(vi_a[:, None], (p, k))[valid], vv[:, :, 0][valid], vv[:, :, 1][valid], _mode(True, ray)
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
    origin ``o`` (:func:`cells_visible` or :func:`lattice_cells_visible` said so), the
    cell is farther than ``radius_m`` from ``o``, and the disc lies inside the room with
    room to spare (the boundary is farther than ``radius_m`` from ``o`` in every
    direction: planned stops keep the robot radius clear of walls).

    Every point of the disc ``D`` sees every point of ``C`` iff every segment from ``D``
    to ``C`` lies in the closed room, and the union of those segments is
    ``K = conv(D u C)`` (the hull of two convex sets is the union of the segments between
    them). ``K`` is convex and holds ``o``, so ``K`` lies in the room iff it lies in
    ``o``'s visibility polygon, i.e. iff along every direction the ray's exit from ``K``
    is no farther than the boundary. This is the test of :func:`cells_visible` with
    ``K`` in place of ``conv({o} u C)``: the exit from ``K`` along a direction is the
    farthest crossing of the ray with the cell's edges and with the tangent segments from
    each cell vertex ``c`` to the disc (touching it at angle ``+-acos(r / |c|)`` from
    ``c``'s direction): ``K``'s boundary is made of such segments and an arc of the disc,
    and every such segment lies in ``K``. Where the exit is on the arc, the disc's
    clearance makes it visible. The exit is checked at every critical angle of ``o``'s
    view between the two outermost tangent points (elsewhere ``K`` is the disc), against
    the nearer boundary distance on either side of the critical ray; between those
    angles and ``K``'s vertices both radial functions are distances to a line, which
    cannot cross twice on an interval shorter than pi (the argument of the module
    docstring), and at ``K``'s vertices the cell's vertices are visible and the tangent
    points lie in the disc. Exact for the disc, up to ``DIST_TOL_M``.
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
    qa = pseudo_angle(np.cos(ang), np.sin(ang))
    loc = _locate(views, np.repeat(vi_a, 3), qa.ravel())
    sh = (p, 3)
    rows, crit = _critical_between(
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
    ux, uy = views.dir_x[crit], views.dir_y[crit]
    cx, cy, ph, bt = rx[rows], ry[rows], phi[rows], beta[rows]
    j = np.arange(k)
    nxt = np.where(j[None, :] + 1 < nv_a[rows][:, None], j[None, :] + 1, 0)
    t_e = _ray_segment_t(
        cx, cy, np.take_along_axis(cx, nxt, axis=1), np.take_along_axis(cy, nxt, axis=1), ux[:, None], uy[:, None]
    )
    t_edges = np.where(valid[rows], t_e, -np.inf).max(axis=1)
    t_tan = np.full(len(rows), -np.inf)
    for sign in (-1.0, 1.0):  # the two tangent points of every vertex
        tx = radius_m * np.cos(ph + sign * bt)
        ty = radius_m * np.sin(ph + sign * bt)
        t = _ray_segment_t(tx, ty, cx, cy, ux[:, None], uy[:, None])
        t_tan = np.maximum(t_tan, np.where(valid[rows], t, -np.inf).max(axis=1))
    t_out = np.maximum(t_edges, t_tan)
    hit = np.isfinite(t_out) & (t_out > views.r_near[crit] + DIST_TOL_M)
    ok[rows[hit]] = False
    return ok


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
    vis, loc = _classify(views, np.repeat(vi_a, u_n), np.tile(pts[:, 0], s_n), np.tile(pts[:, 1], s_n), "strict")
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
    vis, loc = _classify(views, np.repeat(vi_a, k), vv[:, :, 0].ravel(), vv[:, :, 1].ravel(), "lenient")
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
    r_rows, crit = _critical_between(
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
