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
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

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
