"""Drawing a room on its map: ``room.png`` of ``uvc map inspect``.

The grid is drawn in grey (free light, unknown mid, occupied dark) in its own pixel
frame, cropped to the room with a margin and zoomed to a readable size; on top: the
reachable region shaded green, the room outline blue, its holes red, the seed as a
magenta cross and a scale bar. A room given as a polygon (no grid) is drawn on a blank
canvas, north up.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose.audit import RasterTransform
from planning.drawing import nice_length_m
from planning.errors import InputError
from planning.maps.occupancy import OccupancyGrid

log = logging.getLogger(__name__)

#: BGR colours
FREE_GREY = 250
UNKNOWN_GREY = 200
OCCUPIED_GREY = 70
ROOM_BGR = (200, 90, 0)
HOLE_BGR = (40, 40, 220)
REACHABLE_BGR = (60, 170, 60)
SEED_BGR = (200, 0, 200)
TEXT_BGR = (20, 20, 20)
REACHABLE_ALPHA = 0.35
#: The longer side of the picture aims at this many pixels.
TARGET_SIDE_PX = 1000
#: Never larger than this (maps are shrunk to fit).
MAX_SIDE_PX = 2400

Transform = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def render_room(
    path: str | Path,
    room: shapely.Polygon,
    *,
    grid: OccupancyGrid | None = None,
    reachable: BaseGeometry | None = None,
    seed_xy: tuple[float, float] | None = None,
    margin_m: float = 1.0,
) -> tuple[int, int]:
    """Draw ``room`` (map metres) to the PNG ``path``; returns the picture's (width, height)."""
    if grid is not None:
        canvas, to_canvas, px_per_m = _grid_canvas(grid, room, margin_m)
    else:
        canvas, to_canvas, px_per_m = _blank_canvas(room, margin_m)
    if reachable is not None and not reachable.is_empty:
        overlay = canvas.copy()
        for part in shapely.get_parts(reachable):
            if isinstance(part, shapely.Polygon):
                _fill(overlay, part, to_canvas, REACHABLE_BGR)
        canvas = cast(NDArray[np.uint8], cv2.addWeighted(overlay, REACHABLE_ALPHA, canvas, 1.0 - REACHABLE_ALPHA, 0.0))
    thickness = max(1, int(round(min(canvas.shape[:2]) / 400)))
    _polyline(canvas, np.asarray(room.exterior.coords), to_canvas, ROOM_BGR, thickness + 1)
    for hole in room.interiors:
        _polyline(canvas, np.asarray(hole.coords), to_canvas, HOLE_BGR, thickness)
    if seed_xy is not None:
        centre = to_canvas(np.array([seed_xy], dtype=np.float64))[0]
        cv2.drawMarker(
            canvas,
            (int(round(centre[0])), int(round(centre[1]))),
            SEED_BGR,
            markerType=cv2.MARKER_TILTED_CROSS,
            markerSize=max(12, 6 * thickness),
            thickness=thickness + 1,
        )
    _scale_bar(canvas, px_per_m, thickness)
    out = Path(path)
    ok = cv2.imwrite(str(out), canvas)
    if not ok:
        raise InputError("cannot write the picture", file=out)
    return int(canvas.shape[1]), int(canvas.shape[0])


def _grid_canvas(
    grid: OccupancyGrid, room: shapely.Polygon, margin_m: float
) -> tuple[NDArray[np.uint8], Transform, float]:
    xy = shapely.get_coordinates(room.exterior)
    u, v = grid.world_to_pixel(xy[:, 0], xy[:, 1])
    margin = int(math.ceil(margin_m / grid.resolution_m))
    c0 = max(0, int(math.floor(u.min())) - margin)
    r0 = max(0, int(math.floor(v.min())) - margin)
    c1 = min(grid.width, int(math.ceil(u.max())) + margin)
    r1 = min(grid.height, int(math.ceil(v.max())) + margin)
    if c0 >= c1 or r0 >= r1:  # the room lies off the map: show the whole map
        c0, r0, c1, r1 = 0, 0, grid.width, grid.height
    grey = np.full((r1 - r0, c1 - c0), UNKNOWN_GREY, dtype=np.uint8)
    grey[grid.free[r0:r1, c0:c1]] = FREE_GREY
    grey[grid.occupied[r0:r1, c0:c1]] = OCCUPIED_GREY
    side = max(r1 - r0, c1 - c0)
    zoom = max(1.0, math.floor(TARGET_SIDE_PX / side)) if side <= TARGET_SIDE_PX else MAX_SIDE_PX / side
    zoom = min(zoom, MAX_SIDE_PX / side)
    width, height = max(1, int(round((c1 - c0) * zoom))), max(1, int(round((r1 - r0) * zoom)))
    interp = cv2.INTER_NEAREST if zoom >= 1 else cv2.INTER_AREA
    grey = cast(NDArray[np.uint8], cv2.resize(grey, (width, height), interpolation=interp))
    canvas = cast(NDArray[np.uint8], cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    zx, zy = width / (c1 - c0), height / (r1 - r0)

    def to_canvas(pts: NDArray[np.float64]) -> NDArray[np.float64]:
        pu, pv = grid.world_to_pixel(pts[:, 0], pts[:, 1])
        return np.column_stack([(pu - c0) * zx, (pv - r0) * zy])

    return canvas, to_canvas, zx / grid.resolution_m


def _blank_canvas(room: shapely.Polygon, margin_m: float) -> tuple[NDArray[np.uint8], Transform, float]:
    x0, y0, x1, y1 = room.bounds
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    px_per_m = TARGET_SIDE_PX / max(x1 - x0, y1 - y0)
    width, height = max(1, int(round((x1 - x0) * px_per_m))), max(1, int(round((y1 - y0) * px_per_m)))
    canvas = np.full((height, width, 3), FREE_GREY, dtype=np.uint8)
    # a light 1 m grid
    for gx in np.arange(math.ceil(x0), x1, 1.0):
        c = int(round((gx - x0) * px_per_m))
        canvas[:, c : c + 1] = (230, 230, 230)
    for gy in np.arange(math.ceil(y0), y1, 1.0):
        r = int(round((y1 - gy) * px_per_m))
        canvas[r : r + 1, :] = (230, 230, 230)

    def to_canvas(pts: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.column_stack([(pts[:, 0] - x0) * px_per_m, (y1 - pts[:, 1]) * px_per_m])

    return canvas, to_canvas, px_per_m


_SHIFT = 4


def _cv_points(pts: NDArray[np.float64]) -> NDArray[np.int32]:
    # canvas coordinates are pixel edges; cv2 puts integer coordinates on pixel centres
    return np.round((pts - 0.5) * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def _polyline(
    canvas: NDArray[np.uint8], coords: NDArray[np.float64], to_canvas: Transform, colour: tuple[int, int, int],
    width: int
) -> None:
    if len(coords) < 2:
        return
    cv2.polylines(canvas, [_cv_points(to_canvas(coords[:, :2]))], True, colour, width, cv2.LINE_AA, _SHIFT)


def _fill(
    canvas: NDArray[np.uint8], polygon: shapely.Polygon, to_canvas: Transform, colour: tuple[int, int, int]
) -> None:
    rings = [polygon.exterior, *polygon.interiors]
    pts = [_cv_points(to_canvas(np.asarray(r.coords)[:, :2])) for r in rings]
    cv2.fillPoly(canvas, pts, colour, cv2.LINE_AA, _SHIFT)


def _scale_bar(canvas: NDArray[np.uint8], px_per_m: float, thickness: int) -> None:
    height, width = canvas.shape[:2]
    length_m = nice_length_m(width / 5 / px_per_m)
    length_px = int(round(length_m * px_per_m))
    pad = max(10, width // 40)
    x0, y0 = pad, height - pad
    cv2.rectangle(canvas, (x0 - 4, y0 - 28 - thickness), (x0 + length_px + 4, y0 + 6), (255, 255, 255), -1)
    cv2.line(canvas, (x0, y0), (x0 + length_px, y0), TEXT_BGR, thickness + 1)
    for x in (x0, x0 + length_px):
        cv2.line(canvas, (x, y0 - 6), (x, y0), TEXT_BGR, thickness)
    label = f"{length_m:g} m"
    cv2.putText(canvas, label, (x0, y0 - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, TEXT_BGR, 1, cv2.LINE_AA)


#: Room fills of ``rooms.png`` (BGR), used in turn.
ROOM_COLOURS_BGR = (
    (180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
    (75, 86, 140), (194, 119, 227), (34, 189, 188), (207, 190, 23), (127, 127, 127),
)
ROOMS_ALPHA = 0.4


def render_rooms(
    path: str | Path,
    grid: OccupancyGrid,
    rooms: list[tuple[str, shapely.Polygon, tuple[float, float]]],
    *,
    margin_m: float = 1.0,
) -> tuple[int, int]:
    """Draw labelled rooms ``(label, polygon, label point)`` (map metres) on the map to
    the PNG ``path``, each filled in its own colour; returns the picture's (width, height)."""
    if not rooms:
        raise InputError("no room to draw", file=Path(path))
    extent = shapely.box(*shapely.union_all([p for _, p, _ in rooms]).bounds)
    canvas, to_canvas, px_per_m = _grid_canvas(grid, extent, margin_m)
    overlay = canvas.copy()
    for i, (_, polygon, _) in enumerate(rooms):
        for part in shapely.get_parts(polygon):
            if isinstance(part, shapely.Polygon):
                _fill(overlay, part, to_canvas, ROOM_COLOURS_BGR[i % len(ROOM_COLOURS_BGR)])
    canvas = cast(NDArray[np.uint8], cv2.addWeighted(overlay, ROOMS_ALPHA, canvas, 1.0 - ROOMS_ALPHA, 0.0))
    thickness = max(1, int(round(min(canvas.shape[:2]) / 500)))
    for i, (_, polygon, _) in enumerate(rooms):
        for part in shapely.get_parts(polygon):
            if isinstance(part, shapely.Polygon):
                _polyline(canvas, np.asarray(part.exterior.coords), to_canvas,
                          ROOM_COLOURS_BGR[i % len(ROOM_COLOURS_BGR)], thickness)
    scale = max(0.4, min(1.0, min(canvas.shape[:2]) / 1500))
    for label, _, xy in rooms:
        centre = to_canvas(np.array([xy], dtype=np.float64))[0]
        (w, h), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        org = (int(round(centre[0] - w / 2)), int(round(centre[1] + h / 2)))
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT_BGR, 1, cv2.LINE_AA)
    _scale_bar(canvas, px_per_m, thickness)
    out = Path(path)
    if not cv2.imwrite(str(out), canvas):
        raise InputError("cannot write the picture", file=out)
    return int(canvas.shape[1]), int(canvas.shape[0])


@dataclass(frozen=True, eq=False)
class FloorRoom:
    """A room of ``floor.png``: its label and geometry (map metres) and, when it was
    planned, the stops and their dwell and, when audited, the audit's dose ratio raster
    (NaN outside the room); a failed room is filled grey."""

    label: str
    geometry: BaseGeometry
    ratio: NDArray[np.float64] | None = None
    transform: RasterTransform | None = None
    stops_xy: NDArray[np.float64] | None = None
    dwell_s: NDArray[np.float64] | None = None
    failed: bool = False


#: ``floor.png``'s failed rooms (BGR).
FAILED_BGR = (150, 150, 150)
LEGEND_H_PX = 56


def _canvas_to_world(grid: OccupancyGrid, to_canvas: Transform, shape: tuple[int, int]) -> NDArray[np.float64]:
    """Map metres of every canvas pixel's centre, shape ``(h * w, 2)`` (``to_canvas`` is
    affine: it is inverted from three points)."""
    ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    c = to_canvas(ref)
    m = np.column_stack([c[1] - c[0], c[2] - c[0]])  # canvas = c0 + m @ world
    inv = np.linalg.inv(m)
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    px = np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5]) - c[0]
    out: NDArray[np.float64] = px @ inv.T
    return out


def render_floor_dose(path: str | Path, grid: OccupancyGrid, rooms: list[FloorRoom], *, margin_m: float = 1.0) -> None:
    """``floor.png``: the floor map with every planned room's audited dose (the colours of
    ``dose.png``: dose / threshold, red under 1), its stops as white dots sized by dwell,
    every room's outline and label (a room planned without an audit keeps the map's greys),
    failed rooms filled grey, a colour bar and a scale
    bar. ``path`` is written by OpenCV (its suffix must be ``.png``)."""
    from planning.dose.render import RATIO_MAX, ratio_colours

    if not rooms:
        raise InputError("no room to draw", file=Path(path))
    extent = shapely.box(*shapely.union_all([r.geometry for r in rooms]).bounds)
    canvas, to_canvas, px_per_m = _grid_canvas(grid, extent, margin_m)
    h, w = canvas.shape[:2]
    world = _canvas_to_world(grid, to_canvas, (h, w))
    flat = canvas.reshape(-1, 3)
    for room in rooms:
        if room.ratio is None or room.transform is None:
            continue
        t = room.transform
        xmin, ymin, xmax, ymax = t.bounds_m()
        inside = np.flatnonzero((world[:, 0] >= xmin) & (world[:, 0] < xmax) & (world[:, 1] >= ymin)
                                & (world[:, 1] < ymax))
        row, col = t.cell_of(world[inside, 0], world[inside, 1])
        ok = (row >= 0) & (row < t.n_rows) & (col >= 0) & (col < t.n_cols)
        ratio = room.ratio[row[ok], col[ok]]
        lit = np.isfinite(ratio)
        flat[inside[ok][lit]] = ratio_colours(ratio[lit])
    canvas = flat.reshape(h, w, 3)
    thickness = max(1, int(round(min(h, w) / 500)))
    for room in rooms:
        for part in shapely.get_parts(room.geometry):
            if not isinstance(part, shapely.Polygon):
                continue
            if room.failed:
                _fill(canvas, part, to_canvas, FAILED_BGR)
            _polyline(canvas, np.asarray(part.exterior.coords), to_canvas, TEXT_BGR, thickness)
    for room in rooms:
        if room.stops_xy is None or room.dwell_s is None or len(room.stops_xy) == 0:
            continue
        centres = to_canvas(room.stops_xy)
        top = float(room.dwell_s.max()) or 1.0
        for (cx, cy), dwell in zip(centres, room.dwell_s, strict=True):
            r = int(round(2 + 4 * math.sqrt(max(float(dwell), 0.0) / top)))
            cv2.circle(canvas, (int(cx), int(cy)), r, (255, 255, 255), -1, cv2.LINE_AA)
            cv2.circle(canvas, (int(cx), int(cy)), r, TEXT_BGR, 1, cv2.LINE_AA)
    scale = max(0.4, min(1.0, min(h, w) / 1500))
    for room in rooms:
        point = room.geometry.representative_point()
        text = room.label + (" (failed)" if room.failed else " (not audited)" if room.ratio is None else "")
        centre = to_canvas(np.array([[point.x, point.y]], dtype=np.float64))[0]
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        org = (int(round(centre[0] - tw / 2)), int(round(centre[1] + th / 2)))
        cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT_BGR, 1, cv2.LINE_AA)
    _scale_bar(canvas, px_per_m, thickness)
    # the colour bar under the map: dose / threshold from 0 to RATIO_MAX
    legend = np.full((LEGEND_H_PX, w, 3), 255, dtype=np.uint8)
    bar_w = max(100, min(w - 40, 400))
    levels = np.linspace(0.0, RATIO_MAX, bar_w)
    legend[10:26, 20 : 20 + bar_w] = ratio_colours(levels)[None, :, :]
    for value in (0.0, 1.0, 2.0, RATIO_MAX):
        x = 20 + int(round(value / RATIO_MAX * (bar_w - 1)))
        cv2.line(legend, (x, 26), (x, 31), TEXT_BGR, 1)
        cv2.putText(legend, f"{value:g}", (x - 4, 45), cv2.FONT_HERSHEY_SIMPLEX, 0.4, TEXT_BGR, 1, cv2.LINE_AA)
    cv2.putText(legend, "dose / threshold (audited; red: under 1)", (min(w - 10, 30 + bar_w), 22),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, TEXT_BGR, 1, cv2.LINE_AA)
    picture = np.vstack([canvas, legend])
    out = Path(path)
    if not cv2.imwrite(str(out), picture):
        raise InputError("cannot write the picture", file=out)
    log.info("wrote %s (%d x %d px)", out, picture.shape[1], picture.shape[0])
