"""Polygon simplification: rectilinear (fewest vertices within a tolerance) and Douglas-Peucker.

Rectilinear simplification follows the idea of Gribov (2015), "Searching for a compressed
polyline with a minimum number of vertices": the ring is approximated by alternating
horizontal and vertical segments in the room's own axes (those of its minimum-area
rectangle), using as few segments as possible under the run rule below, plus the breaks
that keep every point within the tolerance of the result (last bullet).

Per ring, in the room's axes:

* The ring is densified to points ``p_0 .. p_{n-1}`` (spacing <= tolerance / 4).
* A *run* of consecutive points can be covered by one horizontal segment when
  ``max(y) - min(y) <= 2 * tolerance`` over the run and the run does not go back along x
  by more than ``tolerance`` (so a thin spike is kept as a spike, not folded onto one
  line); vertically alike. Both conditions hold for every sub-run of a feasible run, so
  the greedy "extend each segment as far as possible, then turn" is optimal from a given
  start (the reach after k segments is the largest possible). ``reach`` is computed for
  every start at once by binary lifting over a sparse table of the run statistics.
* The closed ring is tried from every start that can begin a segment of an optimal
  solution (any window as long as the longest run holds a break of it) and both
  orientations, all starts advanced together; an odd count is closed with a jog (one
  extra segment of no covered points). The fewest segments wins; ties are broken by the
  smallest area of the symmetric difference with the input ring.
* Each segment's line sits at the weighted median of its run's perpendicular
  coordinates (weighted by length along the line: the position of least area between
  them), clipped to the interval that keeps every point of the run within the tolerance.
  Corners are the intersections of consecutive lines.
* A run's lines keep its points within the tolerance, but a point can still end farther
  from the outline: past a corner (a run may go back along its axis), or where the lines
  of two close parts of the room (a thin wall's two sides) cross and making the area
  valid drops the part between them. The rings are checked along their edges (long
  edges along an axis too); the fit point nearest such a place becomes a forced break
  (no run passes over one) and the rings are fitted again; only the rings that got one
  are refitted and only the outline near them checked. A forced break lies on both its
  lines' runs, so it ends within ``tol * sqrt(2)`` of their corner, unless making the
  area valid deletes that corner (a fold of a thin part). The tests hold the outlines of
  ``hri_lab`` and ``tenbenham`` at 0.05, 0.1 and 0.2 m, of ``small_house`` at 0.1, 0.15
  and 0.2 m, and of random rooms that lost no hole or piece, within ``tol * sqrt(2)``. A
  ring that still strays past that (a fold the breaks cannot undo) is fitted again at
  half the tolerance, up to :data:`_MAX_HALVINGS` times; what strays after that, the
  Hausdorff distance that extraction reports shows, and extraction warns.

The shell and every hole are simplified alike, the room is rebuilt as shell minus holes
and made valid; if it falls into pieces the largest is kept and the others are reported
as lost. The result is always one valid :class:`shapely.Polygon`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError
from planning.maps.ring_fit import RingFit

log = logging.getLogger(__name__)

SIMPLIFY_MODES: tuple[str, ...] = ("rectilinear", "dp", "none")


@dataclass(frozen=True)
class SimplifyResult:
    """A simplified room and what simplification dropped on the way."""

    polygon: shapely.Polygon
    #: Holes that vanished (collapsed below the tolerance or merged into the outside).
    holes_dropped: int
    #: Pieces the simplified room fell into, besides the kept one, and their area.
    pieces_dropped: int
    pieces_dropped_area_m2: float
    #: The rotation of the rectilinear axes from the map frame (0 for other modes).
    axis_angle_rad: float


def simplify_room(
    polygon: shapely.Polygon, *, mode: str, tolerance_m: float, other_axes_rad: tuple[float, ...] = ()
) -> SimplifyResult:
    """Simplify ``polygon`` (map metres, valid, with holes) by ``mode``.

    ``mode`` is one of :data:`SIMPLIFY_MODES`; ``none`` returns the polygon unchanged.
    Rectilinear axes come from the minimum-area rectangle; ``other_axes_rad`` are
    further candidates (e.g. the map grid's own axes: a noisy scan's rectangle can be
    tilted by a degree), and the candidate whose result differs least in area from
    ``polygon`` wins. Raises :class:`GeometryError` if nothing of the room is left.
    """
    if mode not in SIMPLIFY_MODES:
        raise ValueError(f"unknown simplification mode {mode!r}; use one of {', '.join(SIMPLIFY_MODES)}")
    if mode == "none":
        return SimplifyResult(polygon, 0, 0, 0.0, 0.0)
    if not tolerance_m > 0:
        raise ValueError(f"tolerance_m must be positive, got {tolerance_m}")
    angle_rad = 0.0
    collapsed = 0  # holes whose rectilinear ring collapsed
    raw: BaseGeometry
    if mode == "dp":
        raw = shapely.simplify(polygon, tolerance_m, preserve_topology=True)
    else:
        candidates = [rectilinear_axis_angle(polygon)]
        for extra in other_axes_rad:
            a = (extra + math.pi / 4) % (math.pi / 2) - math.pi / 4
            if all(abs(a - c) > 1e-3 for c in candidates):
                candidates.append(a)
        best_err = math.inf
        raw = shapely.Polygon()
        for cand in candidates:
            fitted, n_collapsed = _rectilinear_polygon(polygon, tolerance_m, cand)
            if fitted.is_empty:
                err = math.inf
            elif len(candidates) == 1:
                err = 0.0  # nothing to compare with
            else:
                err = float(shapely.symmetric_difference(fitted, polygon).area)
            if err < best_err:
                best_err, raw, angle_rad, collapsed = err, fitted, cand, n_collapsed
    kept, pieces, pieces_area = largest_polygon(raw)
    if kept is None:
        raise GeometryError(
            f"simplification ({mode}, tolerance {tolerance_m:g} m) left nothing of a room of "
            f"{polygon.area:.3f} m^2; use a smaller tolerance"
        )
    # a fold of the shell can make a new hole where one collapsed: count both ways
    holes_dropped = max(collapsed, len(polygon.interiors) - len(kept.interiors))
    return SimplifyResult(kept, holes_dropped, pieces, pieces_area, angle_rad)


def rectilinear_axis_angle(polygon: shapely.Polygon) -> float:
    """The angle in ``[-pi/4, pi/4)`` of the sides of the polygon's minimum-area rectangle."""
    rect = shapely.minimum_rotated_rectangle(polygon)
    coords = np.asarray(rect.exterior.coords) if isinstance(rect, shapely.Polygon) else np.zeros((0, 2))
    if len(coords) < 3:
        return 0.0
    d = coords[1] - coords[0]
    if not np.any(d):
        d = coords[2] - coords[1]
    angle = math.atan2(float(d[1]), float(d[0]))
    return (angle + math.pi / 4) % (math.pi / 2) - math.pi / 4


def largest_polygon(geom: BaseGeometry) -> tuple[shapely.Polygon | None, int, float]:
    """The largest polygon of ``geom`` made valid, how many other pieces, and their area."""
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
    parts = [p for p in shapely.get_parts(_polygonal(geom)) if isinstance(p, shapely.Polygon) and p.area > 0]
    if not parts:
        return None, 0, 0.0
    areas = np.array([p.area for p in parts])
    best = int(np.argmax(areas))
    kept = shapely.normalize(shapely.simplify(parts[best], 0.0))  # drop collinear vertices
    if not kept.is_valid or not isinstance(kept, shapely.Polygon):  # pragma: no cover - defensive
        kept = parts[best]
    return kept, len(parts) - 1, float(areas.sum() - areas[best])


def _polygonal(geom: BaseGeometry) -> BaseGeometry:
    """The polygonal part of ``geom`` (GeometryCollections from make_valid hold lines too)."""
    if isinstance(geom, (shapely.Polygon, shapely.MultiPolygon)):
        return geom
    parts = [p for p in shapely.get_parts(geom) if isinstance(p, (shapely.Polygon, shapely.MultiPolygon))]
    return shapely.union_all(parts) if parts else shapely.Polygon()


# -- rectilinear ----------------------------------------------------------------------

#: Times the rings are fitted again with forced breaks where points ended too far.
_MAX_REPAIRS = 8
#: Times a ring still straying past the corner allowance is fitted at half the tolerance.
_MAX_HALVINGS = 3
#: How far, in tolerances, a point may end from the simplified outline at a corner (both
#: lines within the tolerance of it).
CORNER_ALLOWANCE = math.sqrt(2)


def _rectilinear_polygon(
    polygon: shapely.Polygon, tolerance_m: float, angle_rad: float
) -> tuple[BaseGeometry, int]:
    """The fitted room in map axes, and how many of its holes collapsed."""
    deg = math.degrees(angle_rad)
    local = affinity.rotate(polygon, -deg, origin=(0.0, 0.0))
    rings = [np.asarray(local.exterior.coords)] + [np.asarray(r.coords) for r in local.interiors]

    def in_map_frame(shape: BaseGeometry) -> BaseGeometry:
        back = affinity.rotate(shape, deg, origin=(0.0, 0.0))
        if not back.is_valid:  # rounding in the rotation can pinch a sliver into a bow-tie
            back = _polygonal(shapely.make_valid(back))
        return back

    def compose(fitted: list[NDArray[np.float64] | None]) -> BaseGeometry:
        # checked as it will be in the map frame: what making it valid there drops counts
        area = _shell_minus_holes(fitted)
        back = affinity.rotate(area, deg, origin=(0.0, 0.0))
        return area if back.is_valid else affinity.rotate(in_map_frame(area), -deg, origin=(0.0, 0.0))

    fitted, shape = _fit_rings(rings, tolerance_m, compose)
    return in_map_frame(shape), sum(r is None for r in fitted[1:])


def _shell_minus_holes(fitted: list[NDArray[np.float64] | None]) -> BaseGeometry:
    """The polygonal area of fitted rings: the first is the shell, the others holes."""
    if fitted[0] is None:
        return shapely.Polygon()
    shell = _polygonal(shapely.make_valid(shapely.Polygon(fitted[0])))
    holes = [shapely.Polygon(r) for r in fitted[1:] if r is not None]
    if holes:
        holes_valid = shapely.make_valid(np.asarray(holes, dtype=object))
        shell = shapely.difference(shell, _polygonal(shapely.union_all(holes_valid)))
    return shell


def _ring_lines(fitted: list[NDArray[np.float64] | None]) -> BaseGeometry:
    """The fitted rings as closed lines, each on its own."""
    rings = [shapely.LinearRing(r) for r in fitted if r is not None]
    return shapely.MultiLineString(rings) if rings else shapely.MultiLineString()


def rectilinear_ring(coords: NDArray[np.float64], tolerance_m: float) -> NDArray[np.float64] | None:
    """The fewest-vertex axis-parallel ring within ``tolerance_m`` of one closed ring,
    with a forced break added wherever a point would end farther than the tolerance from
    it (so more corners than the fewest where that happens).

    ``coords`` is an ``(n, 2)`` closed or open ring in the target axes. Returns the
    corners ``(k, 2)`` (k even, >= 4), or None when the ring collapses (it fits in a
    band of twice the tolerance both ways).
    """
    return rectilinear_rings([coords], tolerance_m)[0]


def rectilinear_rings(rings: list[NDArray[np.float64]], tolerance_m: float) -> list[NDArray[np.float64] | None]:
    """:func:`rectilinear_ring` for many rings at once (all rings share the array work)."""
    return _fit_rings(rings, tolerance_m, _ring_lines)[0]


def _fit_rings(
    rings: list[NDArray[np.float64]],
    tol: float,
    compose: Callable[[list[NDArray[np.float64] | None]], BaseGeometry],
    halvings: int = 0,
) -> tuple[list[NDArray[np.float64] | None], BaseGeometry]:
    """Fewest-segment covers of ``rings``, with forced breaks where points end too far.

    ``compose`` turns the fitted rings into the result (lines, or an area whose boundary
    is its outline). A cover's lines are within ``tol`` of their runs' points, but a
    point can still end farther from the outline: past a corner (a run may go back along
    its axis by up to ``tol``), or where the lines of two close parts of a ring cross and
    the area made valid loses the part between them. The rings are checked along their
    edges (:func:`_far_points`); in each stretch of such places the fit point nearest the
    farthest becomes a forced break and the rings are fitted again, at most
    :data:`_MAX_REPAIRS` times; a point already forced is not picked again. A ring still
    farther than ``tol * sqrt(2)`` somewhere after that is fitted anew at half the
    tolerance (``halvings`` counts how often, up to :data:`_MAX_HALVINGS`). A forced break
    lies on both its lines' runs, so it ends within ``tol * sqrt(2)`` of their corner
    (unless making the area valid deletes it); rings that collapse (None) are not checked.
    """
    pts = [_densify_closed(np.asarray(r, dtype=np.float64)[:, :2], tol) for r in rings]
    out: list[NDArray[np.float64] | None] = [None] * len(rings)
    live = [i for i, p in enumerate(pts) if len(p) >= 4]
    if not live:
        return out, compose(out)
    fit = RingFit([pts[i] for i in live], tol)
    slot = {i: k for k, i in enumerate(live)}
    todo = live
    forced: dict[int, NDArray[np.int64]] = {}
    ring_of = np.repeat(np.arange(len(pts)), [len(p) for p in pts])
    index_in_ring = np.concatenate([np.arange(len(p)) for p in pts])
    every = np.vstack(pts)
    start_of = np.concatenate([[0], np.cumsum([len(p) for p in pts])[:-1]])
    nxt = start_of[ring_of] + (index_in_ring + 1) % np.array([max(len(p), 1) for p in pts])[ring_of]
    check = np.ones(len(every), dtype=bool)
    stray = np.zeros(len(every))  # how far each place strayed when last checked
    for _ in range(_MAX_REPAIRS + 1):
        fit.force({slot[i]: f for i, f in forced.items()})
        for i, ring in zip(todo, fit.best_rings([slot[i] for i in todo]), strict=True):
            out[i] = ring
        shape = compose(out)
        fitted = np.array([r is not None for r in out])
        cand = np.nonzero(check & fitted[ring_of])[0]
        if not len(cand):
            break
        outline = shape if shape.geom_type in ("LineString", "MultiLineString") else shapely.boundary(shape)
        far, dist = _far_points(every, nxt, cand, outline, tol)
        stray[cand] = 0.0
        np.maximum.at(stray, far, dist)
        todo = _force_breaks(dist, ring_of[far], index_in_ring[far], forced)
        if not todo:
            break
        # only the outline near the rings fitted again changes: check the points there
        check = _near_rings(pts, todo, every, tol)
    # rings the breaks could not bring within the corner allowance (a fold: making the
    # area valid deleted the corner) are fitted again at half the tolerance
    stuck = [int(r) for r in np.unique(ring_of[stray > tol * CORNER_ALLOWANCE * (1.0 + 1e-9)])]
    if stuck and halvings < _MAX_HALVINGS:
        log.debug("%d ring(s) stray past %g m; fitted again at %g m", len(stuck), tol * CORNER_ALLOWANCE, tol / 2)
        whole = list(out)

        def compose_stuck(fitted: list[NDArray[np.float64] | None]) -> BaseGeometry:
            for i, ring in zip(stuck, fitted, strict=True):
                whole[i] = ring
            return compose(whole)

        finer, shape = _fit_rings([rings[i] for i in stuck], tol / 2, compose_stuck, halvings + 1)
        for i, ring in zip(stuck, finer, strict=True):
            out[i] = ring
    return out, shape


def _force_breaks(
    dist: NDArray[np.float64], ring: NDArray[np.int64], index: NDArray[np.int64], forced: dict[int, NDArray[np.int64]]
) -> list[int]:
    """New forced breaks (into ``forced``, by ring) at the places that strayed ``dist``
    (place ``k`` in ring ``ring[k]`` at point ``index[k]``): in each stretch of consecutive
    places the farthest, unless already forced. Returns the rings that got one."""
    todo = []
    for r in np.unique(ring):
        sel = ring == r
        order = np.argsort(index[sel])
        idx, d = index[sel][order], dist[sel][order]
        had = forced.get(int(r), np.zeros(0, dtype=np.int64))
        d = np.where(np.isin(idx, had), -np.inf, d)  # a forced break cannot be forced again
        cuts = np.nonzero(np.diff(idx) > 1)[0] + 1
        worst = [
            i[np.argmax(x)]
            for i, x in zip(np.split(idx, cuts), np.split(d, cuts), strict=True)
            if np.isfinite(x).any()
        ]
        new = np.setdiff1d(np.asarray(worst, dtype=np.int64), had)
        if len(new):
            forced[int(r)] = np.union1d(had, new)
            todo.append(int(r))
    return todo


def _near_rings(
    pts: list[NDArray[np.float64]], todo: list[int], every: NDArray[np.float64], tol: float
) -> NDArray[np.bool_]:
    """Which of the points ``every`` lie in the bounding boxes, grown by ``2 tol``, of the
    rings ``todo``."""
    lo = np.array([pts[i].min(axis=0) for i in todo]) - 2 * tol
    hi = np.array([pts[i].max(axis=0) for i in todo]) + 2 * tol
    boxes = shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1])
    check = np.zeros(len(every), dtype=bool)
    check[shapely.STRtree(boxes).query(shapely.points(every), predicate="intersects")[0]] = True
    return check


def _far_points(
    every: NDArray[np.float64], nxt: NDArray[np.int64], cand: NDArray[np.int64], lines: BaseGeometry, tol: float
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Where the rings' points ``every`` (``nxt``: each one's successor on its ring) stray
    farther than ``tol`` from ``lines``, looking at the points ``cand`` and the edges from
    them: the nearest point of ``every`` to each place found, and its distance.

    An edge whose two ends lie within ``tol`` of one segment of ``lines`` is within
    ``tol`` all along (the distance to a segment is convex along a line); the other edges
    are sampled every ``tol / 2`` (a fit leaves long edges along an axis whole, and a fold
    can lose the outline beside their middle).
    """
    if lines.is_empty:
        return cand, np.full(len(cand), np.inf)
    segs = outline_segments(lines)
    tree = shapely.STRtree(segs)
    reach = tol * (1.0 + 1e-9)
    ask = np.union1d(cand, nxt[cand])
    hit = tree.query(shapely.points(every[ask]), predicate="dwithin", distance=reach)
    g, seg = ask[hit[0]], hit[1].astype(np.int64)
    near = np.zeros(len(every), dtype=bool)
    near[g] = True
    key = g * len(segs) + seg
    starts = np.isin(g, cand)
    shared = np.isin(nxt[g[starts]] * len(segs) + seg[starts], key)
    whole = np.zeros(len(every), dtype=bool)
    whole[g[starts][shared]] = True
    far_v = cand[~near[cand]]
    _, dist_v = tree.query_nearest(shapely.points(every[far_v]), return_distance=True, all_matches=False)
    edge = cand[near[cand] & near[nxt[cand]] & ~whole[cand]]
    a, b = every[edge], every[nxt[edge]]
    pieces = np.maximum(2, np.ceil(np.hypot(*(b - a).T) / (tol / 2.0)).astype(np.int64))
    owner = np.repeat(np.arange(len(edge)), pieces - 1)
    t = (
        np.arange(int((pieces - 1).sum())) - np.repeat(np.cumsum(pieces - 1) - (pieces - 1), pieces - 1) + 1
    ) / pieces[owner]
    mid = a[owner] + (b - a)[owner] * t[:, None]
    close = np.zeros(len(mid), dtype=bool)
    close[tree.query(shapely.points(mid), predicate="dwithin", distance=reach)[0]] = True
    far_m = np.nonzero(~close)[0]
    _, dist_m = tree.query_nearest(shapely.points(mid[far_m]), return_distance=True, all_matches=False)
    vertex_m = np.where(t < 0.5, edge[owner], nxt[edge[owner]])[far_m]
    return (
        np.concatenate([far_v, vertex_m]).astype(np.int64),
        np.concatenate([np.asarray(dist_v, dtype=np.float64), np.asarray(dist_m, dtype=np.float64)]),
    )


def outline_distances(points_xy: NDArray[np.float64], lines: BaseGeometry) -> NDArray[np.float64]:
    """The distance of each point ``(n, 2)`` to the nearest segment of ``lines``.

    Through an STR tree of the segments, so long outlines stay fast; ``inf`` when
    ``lines`` is empty.
    """
    if lines.is_empty:
        return np.full(len(points_xy), np.inf)
    tree = shapely.STRtree(outline_segments(lines))
    _, dist = tree.query_nearest(shapely.points(points_xy), return_distance=True, all_matches=False)
    return np.asarray(dist, dtype=np.float64)


def outline_segments(lines: BaseGeometry) -> NDArray[np.object_]:
    """Every segment of (multi)line ``lines`` as its own two-point LineString."""
    parts = shapely.get_parts(lines)
    counts = shapely.get_num_coordinates(parts)
    coords = shapely.get_coordinates(parts)
    keep = np.ones(len(coords), dtype=bool)
    keep[np.cumsum(counts) - 1] = False  # no segment from a part's last point
    i = np.nonzero(keep)[0]
    return cast(NDArray[np.object_], shapely.linestrings(np.stack([coords[i], coords[i + 1]], axis=1)))  # one per pair


def _densify_closed(coords: NDArray[np.float64], tol: float) -> NDArray[np.float64]:
    """The ring's vertices plus points on edges slanted to the axes (no repeated last point).

    An edge is split so that consecutive points differ by at most ``tol / 4`` in the
    coordinate across the edge's nearer axis; edges along an axis are never split (no
    fewest-segment cover needs a break inside them).
    """
    if len(coords) > 1 and np.array_equal(coords[0], coords[-1]):
        coords = coords[:-1]
    if len(coords) < 2:
        return coords
    nxt = np.roll(coords, -1, axis=0)
    delta = nxt - coords
    keep = np.any(delta != 0, axis=1)
    coords, nxt, delta = coords[keep], nxt[keep], delta[keep]
    across = np.minimum(np.abs(delta[:, 0]), np.abs(delta[:, 1]))
    pieces = np.maximum(1, np.ceil(across / (tol / 4.0)).astype(np.int64))
    seg = np.repeat(np.arange(len(coords)), pieces)
    first = np.cumsum(pieces) - pieces
    t = (np.arange(int(pieces.sum())) - np.repeat(first, pieces)) / np.repeat(pieces, pieces)
    dense: NDArray[np.float64] = coords[seg] + delta[seg] * t[:, None]
    return dense
