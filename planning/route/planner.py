"""The route the robot drives: stops in tour order joined by geodesic legs, with timing.

:func:`plan_route` builds the visibility graph of the reachable region
(:mod:`planning.route.geodesic`), the geodesic distance matrix of the start, the stops and
the end, orders the stops (:mod:`planning.route.stop_order`) and rebuilds one shortest path per
leg. Stops that no path reaches from the start (outside the region, or in another
component of it) are reported in ``Route.unreachable`` and not visited.

Time model (differential-drive base, :func:`travel_time_s`): the robot drives each
straight segment of a path with a trapezoidal speed profile (accelerate at
``max_accel_mps2`` to ``max_speed_mps``, cruise, brake to a stop at the corner; a
triangle profile when the segment is too short to reach full speed), and turns in
place at each corner with the same profile over the turn angle
(``max_turn_rate_radps``, ``max_turn_accel_radps2``). A trapezoid over distance ``s``
at peak ``v`` and acceleration ``a`` takes ``s / v + v / a`` if ``s >= v^2 / a``,
else ``2 sqrt(s / a)``. Legs start with the heading the robot arrived with, so the
turn at each stop is counted once, in the leg leaving it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planning.drawing import draw_scale_bar
from planning.errors import InputError
from planning.route.geodesic import GeodesicGraph, as_points_xy
from planning.route.stop_order import plan_tour
from planning.route.visibility import Region

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
#: Path segments shorter than this (m) are not driven (no heading, no time).
_MIN_SEGMENT_M = 1e-9


@dataclass(frozen=True)
class MotionLimits:
    """Speed and acceleration limits of the base (straight driving and turning in place)."""

    max_speed_mps: float = 0.3
    max_accel_mps2: float = 0.3
    max_turn_rate_radps: float = 0.8
    max_turn_accel_radps2: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "max_speed_mps",
            "max_accel_mps2",
            "max_turn_rate_radps",
            "max_turn_accel_radps2",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError("must be a positive finite number", field=name, value=value)


def _trapezoid_s(distance: FloatArray, peak: float, accel: float) -> FloatArray:
    """Time (s) to cover ``distance`` from rest to rest at ``peak`` rate and ``accel``."""
    full = distance >= peak * peak / accel
    return np.where(full, distance / peak + peak / accel, 2.0 * np.sqrt(distance / accel))


def _wrap_rad(angle: FloatArray) -> FloatArray:
    """Angles wrapped to [-pi, pi)."""
    return np.mod(angle + np.pi, 2 * np.pi) - np.pi


def _segments(path_xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Lengths and headings of the path's segments that are driven (non-zero length)."""
    step = np.diff(path_xy, axis=0)
    length = np.hypot(*step.T) if len(step) else np.zeros(0)
    moving = length > _MIN_SEGMENT_M
    heading = np.arctan2(step[moving, 1], step[moving, 0]) if len(step) else np.zeros(0)
    return length[moving], heading


def travel_time_s(
    path_xy: ArrayLike, limits: MotionLimits, *, initial_heading_rad: float | None = None
) -> float:
    """Time (s) to drive the polyline ``path_xy``: straight trapezoids, turns in place.

    With ``initial_heading_rad`` the turn from it onto the first segment is counted;
    without it the robot is taken to face the first segment already.
    """
    pts = as_points_xy(path_xy, field="path_xy")
    if initial_heading_rad is not None and not math.isfinite(initial_heading_rad):
        raise InputError("must be finite", field="initial_heading_rad", value=initial_heading_rad)
    length, heading = _segments(pts)
    if len(length) == 0:
        return 0.0
    turns = np.abs(_wrap_rad(np.diff(heading)))
    if initial_heading_rad is not None:
        turns = np.concatenate(([abs(float(_wrap_rad(heading[0] - initial_heading_rad)))], turns))
    drive_s = _trapezoid_s(length, limits.max_speed_mps, limits.max_accel_mps2).sum()
    turn_s = _trapezoid_s(turns, limits.max_turn_rate_radps, limits.max_turn_accel_radps2).sum()
    return float(drive_s + turn_s)


@dataclass(frozen=True, eq=False)
class Leg:
    """One leg: a polyline in the region from the previous stop (or the start) on."""

    path_xy: FloatArray
    length_m: float
    travel_s: float
    arrival_heading_rad: float

    def to_json(self) -> dict[str, Any]:
        return {
            "path": [[float(x), float(y)] for x, y in self.path_xy],
            "length_m": float(self.length_m),
            "travel_s": float(self.travel_s),
            "arrival_heading_rad": float(self.arrival_heading_rad),
        }


@dataclass(frozen=True, eq=False)
class Route:
    """Stops in visiting order and the legs that join them.

    ``legs[k]`` ends at stop ``order[k]`` (indices into ``stops_xy``) and starts where
    ``legs[k - 1]`` ended (the start for ``k = 0``). ``final_leg`` goes on from the last
    stop to ``end_xy`` (fixed end) or back to ``start_xy`` (``closed``); ``None``
    otherwise. ``length_m`` and ``travel_s`` include the final leg.
    ``arrival_heading_rad[k]`` is the heading on arrival at stop ``order[k]`` (that of
    the last driven segment; a zero-length leg keeps the heading it had).
    """

    start_xy: tuple[float, float]
    end_xy: tuple[float, float] | None
    closed: bool
    order: list[int]
    legs: list[Leg]
    final_leg: Leg | None
    unreachable: list[int]
    length_m: float
    travel_s: float
    arrival_heading_rad: list[float]
    stops_xy: FloatArray = field(repr=False)
    nearest_neighbour_m: float = math.nan

    def mission_s(self, dwell_s: ArrayLike) -> float:
        """Mission duration (s): dwell at the visited stops plus travel.

        ``dwell_s`` has one entry per stop of ``stops_xy`` (unvisited ones are ignored).
        """
        dwell = np.asarray(dwell_s, dtype=np.float64).reshape(-1)
        if dwell.shape != (len(self.stops_xy),) or not np.all(np.isfinite(dwell)) or np.any(dwell < 0):
            raise InputError(
                f"must be {len(self.stops_xy)} finite non-negative times", field="dwell_s", value=dwell.shape
            )
        return float(dwell[self.order].sum() + self.travel_s)

    def to_json(self) -> dict[str, Any]:
        """The ``route`` object of ``plan.json``."""
        return {
            "start": [float(self.start_xy[0]), float(self.start_xy[1])],
            "end": None if self.end_xy is None else [float(self.end_xy[0]), float(self.end_xy[1])],
            "closed": bool(self.closed),
            "order": [int(k) for k in self.order],
            "legs": [leg.to_json() for leg in self.legs],
            "final_leg": None if self.final_leg is None else self.final_leg.to_json(),
            "length_m": float(self.length_m),
            "travel_s": float(self.travel_s),
            "unreachable": [int(k) for k in self.unreachable],
            "arrival_heading_rad": [float(h) for h in self.arrival_heading_rad],
            "nearest_neighbour_m": float(self.nearest_neighbour_m),
        }


def _point(value: Any, field: str) -> FloatArray:
    pts = as_points_xy(np.asarray(value, dtype=np.float64).reshape(1, -1), field=field)
    point: FloatArray = pts[0]
    return point


def _timed_legs(graph: GeodesicGraph, nodes: list[int], i_end: int | None, closed: bool, limits: MotionLimits,
                initial_heading_rad: float | None) -> tuple[list[Leg], Leg | None]:
    """The legs between consecutive ``nodes`` (graph points), then the final leg (to
    ``i_end``, or back to the start when ``closed``), each timed from the heading the
    previous one arrived with."""
    heading: float | None = initial_heading_rad

    def make_leg(a: int, b: int) -> Leg:
        nonlocal heading
        path = graph.path(a, b)
        length, seg_heading = _segments(path)
        travel = travel_time_s(path, limits, initial_heading_rad=heading)
        if len(seg_heading):
            heading = float(seg_heading[-1])
        return Leg(
            path_xy=path,
            length_m=float(length.sum()),
            travel_s=travel,
            arrival_heading_rad=math.nan if heading is None else heading,
        )

    legs = [make_leg(a, b) for a, b in pairwise(nodes)]
    final_leg = None
    if i_end is not None:
        final_leg = make_leg(nodes[-1], i_end)
    elif closed:
        final_leg = make_leg(nodes[-1], 0)
    all_legs = [*legs, *([] if final_leg is None else [final_leg])]
    # legs at the very start that did not move, with no initial heading: they face the
    # way the robot first drives (it need not turn before setting off)
    first_motion = next(
        (float(h[0]) for h in (_segments(leg.path_xy)[1] for leg in all_legs) if len(h)), 0.0
    )
    all_legs = [
        Leg(leg.path_xy, leg.length_m, leg.travel_s, first_motion)
        if math.isnan(leg.arrival_heading_rad)
        else leg
        for leg in all_legs
    ]
    legs = all_legs[: len(legs)]
    final_leg = all_legs[-1] if final_leg is not None else None
    return legs, final_leg


def plan_route(
    region: Region,
    stops_xy: ArrayLike,
    start_xy: ArrayLike,
    *,
    end_xy: ArrayLike | None = None,
    closed: bool = False,
    limits: MotionLimits = MotionLimits(),
    initial_heading_rad: float | None = None,
    graph: GeodesicGraph | None = None,
) -> Route:
    """Geodesic tour from ``start_xy`` through ``stops_xy`` (optionally to ``end_xy``).

    ``graph`` reuses a visibility graph already built for ``region``. Raises
    :class:`InputError` for a start or an end outside the region (farther than
    :data:`planning.route.geodesic.SNAP_M`), an end not reachable from the start, or an end
    given with ``closed``.
    """
    stops = as_points_xy(stops_xy, field="stops_xy")
    start = _point(start_xy, "start_xy")
    end = None if end_xy is None else _point(end_xy, "end_xy")
    if closed and end is not None:
        raise InputError("a closed tour returns to the start; give no end", field="end_xy", value=end.tolist())
    if initial_heading_rad is not None and not math.isfinite(initial_heading_rad):
        raise InputError("must be finite", field="initial_heading_rad", value=initial_heading_rad)
    if graph is None:
        graph = GeodesicGraph(region)
    elif graph.region is not region:
        raise InputError("was built for another region", field="graph", value=type(graph).__name__)

    n = len(stops)
    points = np.vstack([start[None], stops] + ([] if end is None else [end[None]]))
    dist = graph.distances(points)
    if graph.outside[0]:
        raise InputError("is outside the reachable region", field="start_xy", value=start.tolist())
    i_end = None
    if end is not None:
        i_end = n + 1
        if graph.outside[i_end]:
            raise InputError("is outside the reachable region", field="end_xy", value=end.tolist())
        if not np.isfinite(dist[0, i_end]):
            raise InputError(
                "is not reachable from the start (another part of the region)",
                field="end_xy",
                value=end.tolist(),
            )
    reach = np.isfinite(dist[0, 1 : n + 1])
    unreachable = np.flatnonzero(~reach).tolist()
    if unreachable:
        log.warning("%d stop(s) not reachable from the start: %s", len(unreachable), unreachable)

    tour = plan_tour(dist, start=0, end=i_end, closed=closed, stops=1 + np.flatnonzero(reach))
    nodes = [0, *tour.order]

    legs, final_leg = _timed_legs(graph, nodes, i_end, closed, limits, initial_heading_rad)
    all_legs = [*legs, *([] if final_leg is None else [final_leg])]
    start_q = graph.path(0, 0)[0]  # the start as the graph has it (snapped if need be)
    route = Route(
        start_xy=(float(start_q[0]), float(start_q[1])),
        end_xy=None if end is None else (float(end[0]), float(end[1])),
        closed=closed,
        order=[int(k) - 1 for k in tour.order],
        legs=legs,
        final_leg=final_leg,
        unreachable=unreachable,
        length_m=float(sum(leg.length_m for leg in all_legs)),
        travel_s=float(sum(leg.travel_s for leg in all_legs)),
        arrival_heading_rad=[leg.arrival_heading_rad for leg in legs],
        stops_xy=stops,
        nearest_neighbour_m=tour.nearest_neighbour_m,
    )
    log.info(
        "route: %d stops, %.2f m, %.1f s travel (nearest neighbour %.2f m), %d unreachable",
        len(route.order),
        route.length_m,
        route.travel_s,
        tour.nearest_neighbour_m,
        len(unreachable),
    )
    return route


# ---------------------------------------------------------------------- rendering
_BG = (255, 255, 255)
_FREE = (225, 240, 225)
_WALL = (60, 60, 60)
_LEG = (200, 90, 20)
_FINAL_LEG = (160, 60, 160)
_STOP = (0, 140, 255)
_START = (0, 160, 0)
_END = (0, 0, 200)
_UNREACHABLE = (0, 0, 255)


#: Bands around the map: the title above, the scale bar below, the legend on the right (px).
_TITLE_H_PX = 34
_FOOT_H_PX = 36
_LEGEND_W_PX = 250
_LABEL_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Where a stop's number may go, tried in order (offsets of the label's lower-left corner
#: from the stop, in units of the stop's radius; the label's own size is added for left /
#: above placements).
_LABEL_SPOTS = ((1.0, -1.0), (1.0, 1.0), (-1.0, -1.0), (-1.0, 1.0), (0.0, -1.6), (0.0, 1.6))


def place_labels(
    anchors_px: NDArray[np.int64], sizes_px: NDArray[np.int64], radius_px: int, shape: tuple[int, int],
    taken: NDArray[np.bool_] | None = None,
) -> list[tuple[int, int, int, int] | None]:
    """Boxes ``(x0, y0, x1, y1)`` (pixels, exclusive ends) for labels of ``sizes_px``
    (w, h) beside ``anchors_px``, in order, none over another, a stop dot (``taken``,
    the image's occupied pixels, updated) or off the image; None for a label that fits
    nowhere near its stop (it is left out rather than drawn over another)."""
    h, w = shape
    occupied = np.zeros((h, w), dtype=bool) if taken is None else taken
    out: list[tuple[int, int, int, int] | None] = []
    for (cx, cy), (tw, th) in zip(anchors_px.tolist(), sizes_px.tolist(), strict=True):
        box = None
        for dx, dy in _LABEL_SPOTS:
            x0 = int(cx + dx * radius_px) - (tw if dx < 0 else (tw // 2 if dx == 0 else 0))
            y1 = int(cy + dy * radius_px) + (th if dy > 0 else 0)
            x1, y0 = x0 + tw, y1 - th
            if x0 < 0 or y0 < 0 or x1 > w or y1 > h or occupied[y0:y1, x0:x1].any():
                continue
            box = (x0, y0, x1, y1)
            occupied[y0:y1, x0:x1] = True
            break
        out.append(box)
    return out


def render_route_image(
    region: Region, route: Route, *, px_per_m: float = 50.0, max_px: int = 4000, margin_px: int = 20,
    title: str | None = None,
) -> NDArray[np.uint8]:
    """BGR image of the region (free area, walls), the legs and the numbered stops, with
    a title (``title`` then the route's figures), a legend and a scale bar.

    The map frame's y axis points up in the image. The scale is reduced if the map
    would exceed ``max_px`` on a side. A stop's number (its rank in the tour) is drawn
    only where it overlaps no other number or stop; the legend says how many are shown.
    """
    if not (math.isfinite(px_per_m) and px_per_m > 0):
        raise InputError("must be a positive number", field="px_per_m", value=px_per_m)
    start_point = cast(shapely.Point, shapely.points(np.asarray(route.start_xy)))  # one xy in, one point out
    stop_points = cast(NDArray[np.object_], shapely.points(route.stops_xy))  # (n, 2) in, n points out
    x0, y0, x1, y1 = shapely.total_bounds([region, start_point, *stop_points])
    scale = min(px_per_m, (max_px - 2 * margin_px) / max(x1 - x0, y1 - y0, 1e-9))
    map_w = int(math.ceil((x1 - x0) * scale)) + 2 * margin_px
    map_h = int(math.ceil((y1 - y0) * scale)) + 2 * margin_px
    top = _TITLE_H_PX
    width = map_w + _LEGEND_W_PX
    height = top + max(map_h, 300) + _FOOT_H_PX

    def px(xy: ArrayLike) -> NDArray[np.int32]:
        a = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = (a[:, 0] - x0) * scale + margin_px
        row = (y1 - a[:, 1]) * scale + margin_px + top
        return np.round(np.column_stack((col, row))).astype(np.int32)

    img = np.full((height, width, 3), _BG, dtype=np.uint8)
    polys = [region] if isinstance(region, shapely.Polygon) else list(region.geoms)
    rings = [px(r.coords) for p in polys for r in (p.exterior, *p.interiors)]
    cv2.fillPoly(img, rings, _FREE)  # even-odd: holes stay background
    cv2.polylines(img, rings, True, _WALL, 1, cv2.LINE_AA)
    thick = max(1, int(round(scale * 0.03)))
    for leg in route.legs:
        cv2.polylines(img, [px(leg.path_xy)], False, _LEG, thick, cv2.LINE_AA)
    if route.final_leg is not None:
        cv2.polylines(img, [px(route.final_leg.path_xy)], False, _FINAL_LEG, thick, cv2.LINE_AA)
    radius = max(3, int(round(scale * 0.08)))
    font = max(0.3, min(0.6, scale / 120.0))
    order = np.asarray(route.order, dtype=np.int64)
    centres = px(route.stops_xy[order]) if order.size else np.zeros((0, 2), np.int32)
    taken = np.zeros((height, width), dtype=bool)
    taken[:, map_w:] = True  # the legend panel
    for c in centres:
        cv2.circle(img, (int(c[0]), int(c[1])), radius, _STOP, -1, cv2.LINE_AA)
        taken[max(0, c[1] - radius):c[1] + radius + 1, max(0, c[0] - radius):c[0] + radius + 1] = True
    texts = [str(rank + 1) for rank in range(order.size)]
    sizes = np.array([cv2.getTextSize(t, _LABEL_FONT, font, 1)[0] for t in texts], dtype=np.int64).reshape(-1, 2)
    boxes = place_labels(centres.astype(np.int64), sizes + 1, radius, (height, width), taken)
    for t, box in zip(texts, boxes, strict=True):
        if box is not None:
            cv2.putText(img, t, (box[0], box[3] - 1), _LABEL_FONT, font, _WALL, 1, cv2.LINE_AA)
    for k in route.unreachable:
        c = px(route.stops_xy[k])[0]
        cv2.drawMarker(img, (int(c[0]), int(c[1])), _UNREACHABLE, cv2.MARKER_TILTED_CROSS, 2 * radius + 2, 2)
    s = px(route.start_xy)[0]
    cv2.drawMarker(img, (int(s[0]), int(s[1])), _START, cv2.MARKER_TRIANGLE_UP, 3 * radius, 2)
    if route.end_xy is not None:
        e = px(route.end_xy)[0]
        cv2.drawMarker(img, (int(e[0]), int(e[1])), _END, cv2.MARKER_SQUARE, 3 * radius, 2)
    # title
    figures = (f"{len(route.order)} stops, {route.length_m:,.1f} m, {route.travel_s:,.0f} s travel"
               + (f", {len(route.unreachable)} unreachable" if route.unreachable else ""))
    _label(img, (f"{title}: " if title else "route: ") + figures, 10, 22, 0.55)
    # scale bar, below the map
    yb = top + max(map_h, 300) + _FOOT_H_PX // 2
    draw_scale_bar(img, margin_px, yb, max(map_w - 2 * margin_px, 1), scale, _WALL)
    _legend(img, route, map_w + 12, top + 24, shown=sum(b is not None for b in boxes), numbered=len(boxes))
    return img


def _legend(img: NDArray[np.uint8], route: Route, lx: int, ly: int, *, shown: int, numbered: int) -> None:
    """The legend from ``(lx, ly)`` down: a line per kind of mark the picture has;
    ``shown`` of the ``numbered`` stops have their number drawn."""


    def entry(text: str) -> None:
        nonlocal ly
        _label(img, text, lx + 34, ly + 5)
        ly += 26

    cv2.circle(img, (lx + 12, ly), 5, _STOP, -1, cv2.LINE_AA)
    entry("stop (number: tour order)")
    if shown < numbered:
        _label(img, f"{shown} of {numbered} numbers shown (no room)", lx + 34, ly - 6, 0.38)
        ly += 14
    cv2.drawMarker(img, (lx + 12, ly), _START, cv2.MARKER_TRIANGLE_UP, 14, 2)
    entry("start")
    if route.end_xy is not None:
        cv2.drawMarker(img, (lx + 12, ly), _END, cv2.MARKER_SQUARE, 12, 2)
        entry("end")
    cv2.line(img, (lx, ly), (lx + 24, ly), _LEG, 2, cv2.LINE_AA)
    entry("leg between stops")
    if route.final_leg is not None:
        cv2.line(img, (lx, ly), (lx + 24, ly), _FINAL_LEG, 2, cv2.LINE_AA)
        entry("back to start" if route.closed else "to the end")
    if route.unreachable:
        cv2.drawMarker(img, (lx + 12, ly), _UNREACHABLE, cv2.MARKER_TILTED_CROSS, 12, 2)
        entry("unreachable stop")
    cv2.rectangle(img, (lx, ly - 8), (lx + 24, ly + 6), _FREE, -1)
    cv2.rectangle(img, (lx, ly - 8), (lx + 24, ly + 6), _WALL, 1)
    entry("reachable floor")


def _label(img: NDArray[np.uint8], text: str, x: int, y: int, size: float = 0.45) -> None:
    cv2.putText(img, text, (x, y), _LABEL_FONT, size, _WALL, 1, cv2.LINE_AA)


def render_route_png(
    path: str | Path, region: Region, route: Route, *, px_per_m: float = 50.0, max_px: int = 4000,
    title: str | None = None,
) -> NDArray[np.uint8]:
    """Write :func:`render_route_image` to ``path`` (PNG); returns the image."""
    img = render_route_image(region, route, px_per_m=px_per_m, max_px=max_px, title=title)
    target = Path(path)
    ok = False
    if target.parent.is_dir():
        ok = bool(cv2.imwrite(str(target), img))
    if not ok:
        raise InputError("cannot write the route image", file=target)
    return img
