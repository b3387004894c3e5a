"""Room extraction: occupancy grid -> the room polygon (with holes) and the reachable region.

Pipeline (:func:`extract_room`):

1. **Closing.** The non-free mask (occupied or unknown) is closed morphologically with a
   disk of ``closing_radius_m`` (the map border counts as non-free, so the map edge is a
   wall): gaps in walls narrower than about twice the radius (missing wall pixels) and
   thin false-free laser streaks disappear. The free mask itself is never closed, which
   would erase thin walls and join rooms.
2. **Selection.** Free cells are grouped in 4-connected regions. ``seed_xy`` picks the
   region holding that point; ``zone`` keeps the free cells inside a drawn polygon and
   its largest part; by default the largest region not touching the map edge (a region
   touching the edge is open to the unmapped outside, like a floor plan's margin), or the
   largest of all when every region touches the edge. :attr:`Room.selection` says which.
3. **Outline.** The region's exact pixel-edge outline is traced
   (:func:`planning.maps.outline.trace_rings`): obstacles inside it (furniture, pillars)
   are holes; holes under ``min_area_m2`` (specks) are filled and reported.
4. **Simplification** (:mod:`planning.maps.simplify`) and **fidelity** against the closed
   free region: IoU, Hausdorff distance, area gained and lost; a warning when the room
   loses more than :data:`LOST_SHARE_WARN` of its free area.

:func:`reachable_region` erodes a room by the robot radius and keeps it clear of the
grid's occupied (and optionally unknown) cells; each separate component is reported.
:func:`room_reachable` is the region plans use: the erosion of the room's exact outline
(which excludes every non-free cell already).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError, InputError, RoomError, ZoneError
from planning.maps.fidelity import Fidelity, measure_fidelity
from planning.maps.occupancy import OccupancyGrid
from planning.maps.outline import component_polygon, mask_polygons
from planning.maps.simplify import CORNER_ALLOWANCE, SIMPLIFY_MODES, SimplifyResult, simplify_room

log = logging.getLogger(__name__)

#: Share of the free area a simplified room may lose before a warning.
LOST_SHARE_WARN = 0.02
#: Hausdorff distance: outline points at most this many cells apart are measured.
HAUSDORFF_STEP_CELLS = 2.0
#: Clearance from blocked cells is computed on cells split in this many parts a side ...
CLEARANCE_SUBCELLS = 2
#: ... when the window then holds at most this many parts (else on whole cells).
CLEARANCE_MAX_SUBCELLS = 4_000_000
#: Reachable components smaller than this are numerical crumbs, not places to stop.
MIN_COMPONENT_M2 = 1e-4


@dataclass(frozen=True)
class Room:
    """A room in map metres, how it was selected and how faithful it is."""

    polygon: shapely.Polygon  #: the room (valid, with holes), simplified
    exact: shapely.Polygon  #: the closed free region's exact pixel-edge outline
    selection: str  #: how the region was chosen, a human sentence
    fidelity: Fidelity | None  #: None when the room was given as a polygon
    warnings: list[str] = field(default_factory=list)
    simplify: str = "none"
    tolerance_m: float = 0.0
    source: str = ""
    seed_xy: tuple[float, float] | None = None
    zone: shapely.Polygon | shapely.MultiPolygon | None = None
    specks_filled: int = 0
    specks_area_m2: float = 0.0
    closing_radius_m: float = 0.0

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)

    @property
    def vertex_count(self) -> int:
        """Vertices of all rings (each ring's closing point counted once)."""
        return polygon_vertex_count(self.polygon)

    @property
    def hole_count(self) -> int:
        return len(self.polygon.interiors)


@dataclass(frozen=True)
class Reachable:
    """Where the robot's centre can be: the room eroded by the robot radius, clear of obstacles."""

    region: shapely.MultiPolygon
    components: list[shapely.Polygon]  #: largest first
    area_m2: float
    robot_radius_m: float
    avoid_unknown: bool = False

    @property
    def component_areas_m2(self) -> list[float]:
        return [float(c.area) for c in self.components]


def polygon_vertex_count(polygon: shapely.Polygon) -> int:
    rings = [polygon.exterior, *polygon.interiors]
    return int(sum(len(r.coords) - 1 for r in rings if not r.is_empty))


# -- extraction -------------------------------------------------------------------------


def extract_room(
    grid: OccupancyGrid,
    *,
    seed_xy: tuple[float, float] | None = None,
    zone: shapely.Polygon | shapely.MultiPolygon | None = None,
    zone_file: str | None = None,
    closing_radius_m: float = 0.1,
    min_area_m2: float = 0.1,
    simplify: str = "rectilinear",
    tolerance_m: float = 0.1,
) -> Room:
    """The room of ``grid`` picked by ``seed_xy``, ``zone`` or by default the largest region.

    Raises :class:`ZoneError` when nothing can be selected (no free cell, seed outside the
    map or not on a free cell, zone touching no free cell), :class:`InputError` for bad
    parameters and :class:`GeometryError` when simplification leaves nothing.
    """
    source = str(grid.source) if grid.source is not None else None
    _check_params(closing_radius_m, min_area_m2, simplify, tolerance_m)
    if seed_xy is not None and zone is not None:
        raise InputError("give a seed or a zone, not both", field="seed_xy/zone")
    if not grid.free.any():
        raise ZoneError("the map has no free cell", file=source)
    clock = _StageClock()
    free_closed = _closed_free(grid, closing_radius_m, source, clock)
    cell_m2 = grid.cell_area_m2
    min_cells = min_area_m2 / cell_m2
    mask, offset, selection = _select_region(
        grid, free_closed, seed_xy, zone, zone_file, closing_radius_m, min_area_m2, min_cells
    )
    del free_closed

    clock.done("selection")
    exact_px, hole_cells = component_polygon(mask, offset)
    clock.done("outline")
    affine = grid.pixel_to_world_affine()
    exact = _to_world(exact_px, affine)
    speck = hole_cells < min_cells
    n_specks = int(speck.sum())
    specks_area = float(hole_cells[speck].sum()) * cell_m2
    unsimplified = exact
    if n_specks:
        holes = cast(NDArray[np.object_], shapely.get_interior_ring(exact, np.nonzero(~speck)[0]))
        unsimplified = shapely.polygons(exact.exterior, holes=holes)

    result = simplify_room(unsimplified, mode=simplify, tolerance_m=tolerance_m, other_axes_rad=(grid.origin_yaw_rad,))
    clock.done("simplification")
    polygon = result.polygon
    fidelity = measure_fidelity(polygon, exact, unsimplified, step_m=HAUSDORFF_STEP_CELLS * grid.resolution_m)
    clock.done("fidelity")
    if n_specks:
        log.info("%d speck hole(s) under %g m^2 filled (%.3f m^2)", n_specks, min_area_m2, specks_area)
    warnings = _room_warnings(result, fidelity, simplify, tolerance_m)
    for warning in warnings:
        log.info(warning)
    return Room(
        polygon=polygon,
        exact=exact,
        selection=selection,
        fidelity=fidelity,
        warnings=warnings,
        simplify=simplify,
        tolerance_m=tolerance_m if simplify != "none" else 0.0,
        source=source or "",
        seed_xy=None if seed_xy is None else (float(seed_xy[0]), float(seed_xy[1])),
        zone=zone,
        specks_filled=n_specks,
        specks_area_m2=specks_area,
        closing_radius_m=closing_radius_m,
    )


def _closed_free(
    grid: OccupancyGrid, closing_radius_m: float, source: str | None, clock: _StageClock
) -> NDArray[np.bool_]:
    """The free cells after closing (:func:`close_free`); :class:`ZoneError` if none is left."""
    free_closed = close_free(grid, closing_radius_m)
    clock.done("closing")
    if not free_closed.any():
        raise ZoneError(
            f"no free cell is left after closing with radius {closing_radius_m:g} m "
            "(every free area is narrower than the closing); use a smaller closing radius",
            file=source,
            field="closing_radius_m",
            value=closing_radius_m,
        )
    return free_closed


def _select_region(
    grid: OccupancyGrid, free_closed: NDArray[np.bool_], seed_xy: tuple[float, float] | None,
    zone: shapely.Polygon | shapely.MultiPolygon | None, zone_file: str | None, closing_radius_m: float,
    min_area_m2: float,
    min_cells: float,
) -> tuple[NDArray[np.bool_], tuple[int, int], str]:
    """The selected region of the closed free cells: its mask, the mask's offset in the
    grid and how it was selected (:attr:`Room.selection`)."""
    if zone is not None:
        return _select_zone(grid, free_closed, zone, zone_file, min_cells)
    n, labels_mat, stats_mat, _ = cv2.connectedComponentsWithStats(
        free_closed.view(np.uint8), connectivity=4, ltype=cv2.CV_32S
    )
    labels = cast(NDArray[np.int32], labels_mat)  # ltype=CV_32S
    stats = cast(NDArray[np.int32], stats_mat)
    if seed_xy is not None:
        label = _select_seed(grid, free_closed, labels, stats, seed_xy, closing_radius_m, min_cells)
        selection = f"seed ({seed_xy[0]:g}, {seed_xy[1]:g})"
    else:
        label, selection = _select_default(grid, stats, n, min_area_m2, min_cells)
    x0, y0, w, h = (int(v) for v in stats[label, :4])
    mask = labels[y0 : y0 + h, x0 : x0 + w] == label
    return mask, (x0, y0), selection


def _room_warnings(result: SimplifyResult, fidelity: Fidelity, simplify: str, tolerance_m: float) -> list[str]:
    """What the simplification did that a user should know (holes closed, pieces dropped,
    an outline that strays or loses too much)."""
    warnings: list[str] = []
    if result.holes_dropped:
        warnings.append(f"simplification closed {result.holes_dropped} hole(s) smaller than the tolerance")
    if result.pieces_dropped:
        warnings.append(
            f"simplification split the room; {result.pieces_dropped} piece(s) of "
            f"{result.pieces_dropped_area_m2:.3f} m^2 dropped"
        )
    if simplify == "rectilinear" and fidelity.hausdorff_m > tolerance_m * CORNER_ALLOWANCE * (1 + 1e-6):
        warnings.append(
            f"the simplified outline strays up to {fidelity.hausdorff_m:.3f} m "
            f"({fidelity.hausdorff_m / tolerance_m:.1f} x the tolerance) from the room's; "
            "use a smaller tolerance"
        )
    if fidelity.lost_share > LOST_SHARE_WARN:
        warnings.append(
            f"the room loses {fidelity.area_lost_m2:.2f} m^2 ({100 * fidelity.lost_share:.1f} %) of its "
            f"free area to simplification ({simplify}, tolerance {tolerance_m:g} m); "
            "use a smaller tolerance or another mode"
        )
    return warnings


class _StageClock:
    """Debug log of how long each stage of an extraction took."""

    def __init__(self) -> None:
        self.last = time.perf_counter()

    def done(self, stage: str) -> None:
        now = time.perf_counter()
        log.debug("%s: %.3f s", stage, now - self.last)
        self.last = now


def room_from_polygon(polygon: BaseGeometry, *, source: str) -> Room:
    """A room given directly as a polygon in map metres (e.g. GeoJSON): validated, used as is."""
    if isinstance(polygon, shapely.MultiPolygon) and len(polygon.geoms) == 1:
        polygon = polygon.geoms[0]
    if not isinstance(polygon, shapely.Polygon):
        raise RoomError("expected one Polygon", file=source, field="geometry", value=polygon.geom_type)
    if polygon.is_empty:
        raise RoomError("the polygon is empty", file=source, field="geometry")
    coords = shapely.get_coordinates(polygon)
    if not np.isfinite(coords).all():
        raise RoomError("coordinates must be finite numbers", file=source, field="coordinates")
    if not polygon.is_valid:
        raise RoomError(
            f"the polygon is not valid ({shapely.is_valid_reason(polygon)})", file=source, field="geometry"
        )
    if not polygon.area > 0:
        raise RoomError("the polygon has no area", file=source, field="geometry")
    return Room(
        polygon=polygon,
        exact=polygon,
        selection=f"polygon from {source}",
        fidelity=None,
        warnings=[],
        simplify="none",
        tolerance_m=0.0,
        source=source,
    )


def _check_params(closing_radius_m: float, min_area_m2: float, simplify: str, tolerance_m: float) -> None:
    if not (math.isfinite(closing_radius_m) and closing_radius_m >= 0):
        raise InputError("must be a number >= 0", field="closing_radius_m", value=closing_radius_m)
    if not (math.isfinite(min_area_m2) and min_area_m2 >= 0):
        raise InputError("must be a number >= 0", field="min_area_m2", value=min_area_m2)
    if simplify not in SIMPLIFY_MODES:
        raise InputError(f"must be one of {', '.join(SIMPLIFY_MODES)}", field="simplify", value=simplify)
    if simplify != "none" and not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise InputError("must be a positive number", field="tolerance_m", value=tolerance_m)


def close_free(grid: OccupancyGrid, closing_radius_m: float) -> NDArray[np.bool_]:
    """Free cells after closing the non-free mask with a disk of ``closing_radius_m``."""
    k = int(round(closing_radius_m / grid.resolution_m))
    if k <= 0:
        return grid.free.copy()
    nonfree = (~grid.free).view(np.uint8)
    padded = cv2.copyMakeBorder(nonfree, k, k, k, k, cv2.BORDER_CONSTANT, value=1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel, borderType=cv2.BORDER_REPLICATE)
    free: NDArray[np.bool_] = closed[k:-k, k:-k] == 0
    return free


def _map_bounds_text(grid: OccupancyGrid) -> str:
    xs, ys = grid.pixel_to_world(np.array([0, grid.width, grid.width, 0]), np.array([0, 0, grid.height, grid.height]))
    return f"the map spans x {xs.min():.2f}..{xs.max():.2f} m, y {ys.min():.2f}..{ys.max():.2f} m"


def _select_seed(
    grid: OccupancyGrid,
    free_closed: NDArray[np.bool_],
    labels: NDArray[np.int32],
    stats: NDArray[np.int32],
    seed_xy: tuple[float, float],
    closing_radius_m: float,
    min_cells: float,
) -> int:
    x, y = float(seed_xy[0]), float(seed_xy[1])
    value = (x, y)
    source = str(grid.source) if grid.source is not None else None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ZoneError("the seed must be finite numbers", file=source, field="seed", value=value)
    row, col = (int(a) for a in grid.world_to_cell(x, y))
    if not grid.contains_cell(row, col):
        raise ZoneError(
            f"the seed is outside the map ({_map_bounds_text(grid)})", file=source, field="seed", value=value
        )
    if not free_closed[row, col]:
        if grid.occupied[row, col]:
            what = "an occupied cell"
        elif grid.unknown[row, col]:
            what = "an unknown cell"
        else:
            what = (
                f"a free cell that the closing (radius {closing_radius_m:g} m) removed as a thin gap; "
                "pick a point farther from walls"
            )
        raise ZoneError(f"the seed is on {what}, not in free space", file=source, field="seed", value=value)
    label = int(labels[row, col])
    cells = int(stats[label, cv2.CC_STAT_AREA])
    if cells < min_cells:
        raise ZoneError(
            f"the free region at the seed has only {cells * grid.cell_area_m2:.3f} m^2, under the "
            f"minimum room area {min_cells * grid.cell_area_m2:g} m^2",
            file=source,
            field="seed",
            value=value,
        )
    return label


def _select_default(
    grid: OccupancyGrid, stats: NDArray[np.int32], n: int, min_area_m2: float, min_cells: float
) -> tuple[int, str]:
    source = str(grid.source) if grid.source is not None else None
    areas = stats[1:n, cv2.CC_STAT_AREA].astype(np.int64)
    x0, y0 = stats[1:n, cv2.CC_STAT_LEFT], stats[1:n, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[1:n, cv2.CC_STAT_WIDTH], y0 + stats[1:n, cv2.CC_STAT_HEIGHT]
    at_edge = (x0 == 0) | (y0 == 0) | (x1 == grid.width) | (y1 == grid.height)
    big = areas >= min_cells
    regions = n - 1
    if not big.any():
        raise ZoneError(
            f"no free region reaches the minimum room area {min_area_m2:g} m^2 (largest "
            f"{areas.max() * grid.cell_area_m2:.3f} m^2 of {regions} region(s))",
            file=source,
            field="min_area_m2",
            value=min_area_m2,
        )
    inner = big & ~at_edge
    if inner.any():
        idx = int(np.argmax(np.where(inner, areas, -1)))
        note = f"largest free region ({regions} region(s)"
        if at_edge[big].any():
            note += f"; {int((at_edge & big).sum())} touching the map edge passed over"
        return idx + 1, note + ")"
    idx = int(np.argmax(areas))
    return idx + 1, f"largest free region ({regions} region(s), all touching the map edge)"


def _select_zone(
    grid: OccupancyGrid,
    free_closed: NDArray[np.bool_],
    zone: shapely.Polygon | shapely.MultiPolygon,
    zone_file: str | None,
    min_cells: float,
) -> tuple[NDArray[np.bool_], tuple[int, int], str]:
    name = zone_file or "(zone polygon)"
    if (not isinstance(zone, (shapely.Polygon, shapely.MultiPolygon)) or zone.is_empty or not zone.is_valid
            or not zone.area > 0):
        reason = shapely.is_valid_reason(zone) if isinstance(zone, shapely.Geometry) else type(zone).__name__
        raise ZoneError(f"the zone must be one valid polygon with an area ({reason})", file=zone_file, field="zone")
    inv = _world_to_pixel_affine(grid)
    zone_px = affinity.affine_transform(zone, inv)
    u0, v0, u1, v1 = zone_px.bounds
    c0, r0 = max(0, int(math.floor(u0))), max(0, int(math.floor(v0)))
    c1, r1 = min(grid.width, int(math.ceil(u1))), min(grid.height, int(math.ceil(v1)))
    zb = zone.bounds
    zone_text = f"x {zb[0]:.2f}..{zb[2]:.2f} m, y {zb[1]:.2f}..{zb[3]:.2f} m"
    if c0 >= c1 or r0 >= r1:
        raise ZoneError(
            f"the zone ({zone_text}) lies outside the map ({_map_bounds_text(grid)})", file=zone_file, field="zone"
        )
    inside = rasterize_polygon(zone_px, (r0, c0, r1, c1))
    mask = free_closed[r0:r1, c0:c1] & inside
    if not mask.any():
        raise ZoneError(
            f"the zone ({zone_text}) touches no free cell of the map (after closing)", file=zone_file, field="zone"
        )
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = int(np.argmax(areas)) + 1
    if areas[best - 1] < min_cells:
        raise ZoneError(
            f"the free area inside the zone has at most {areas.max() * grid.cell_area_m2:.3f} m^2 in one "
            f"piece, under the minimum room area {min_cells * grid.cell_area_m2:g} m^2",
            file=zone_file,
            field="zone",
        )
    x0, y0, w, h = (int(v) for v in stats[best, :4])
    selection = f"zone {name}"
    if n > 2:
        dropped_m2 = (int(areas.sum()) - int(areas[best - 1])) * grid.cell_area_m2
        selection += f" (largest of {n - 1} free parts inside it; {n - 2} dropped, {dropped_m2:.3f} m^2)"
    return labels[y0 : y0 + h, x0 : x0 + w] == best, (c0 + x0, r0 + y0), selection


def rasterize_polygon(polygon_px: BaseGeometry, window: tuple[int, int, int, int]) -> NDArray[np.bool_]:
    """Cells of ``window = (row0, col0, row1, col1)`` whose centre lies inside the polygon.

    ``polygon_px`` (a Polygon or MultiPolygon) is in pixel-edge coordinates; it is first
    clipped to the window. cv2's fill (8 bits of sub-pixel precision) decides cells on the
    outline.
    """
    r0, c0, r1, c1 = window
    out = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
    clipped = shapely.clip_by_rect(polygon_px, c0 - 1, r0 - 1, c1 + 1, r1 + 1)
    shift = 8
    scale = float(1 << shift)
    origin = np.array([c0 + 0.5, r0 + 0.5])

    def ring_pts(ring: shapely.LinearRing) -> NDArray[np.int32]:
        xy = np.asarray(ring.coords)[:, :2] - origin
        px: NDArray[np.int32] = np.round(xy * scale).astype(np.int32).reshape(-1, 1, 2)
        return px

    for part in shapely.get_parts(clipped):
        if not isinstance(part, shapely.Polygon) or part.is_empty:
            continue
        cv2.fillPoly(out, [ring_pts(part.exterior)], 1, lineType=cv2.LINE_8, shift=shift)
        holes = [ring_pts(r) for r in part.interiors]
        if holes:
            cv2.fillPoly(out, holes, 0, lineType=cv2.LINE_8, shift=shift)
    return out.astype(bool)


def _world_to_pixel_affine(grid: OccupancyGrid) -> tuple[float, float, float, float, float, float]:
    a, b, d, e, xoff, yoff = grid.pixel_to_world_affine()
    det = a * e - b * d
    ia, ib, id_, ie = e / det, -b / det, -d / det, a / det
    return (ia, ib, id_, ie, -(ia * xoff + ib * yoff), -(id_ * xoff + ie * yoff))


def _to_world(polygon: shapely.Polygon, affine: tuple[float, float, float, float, float, float]) -> shapely.Polygon:
    """Pixel-edge polygon -> map metres (the pixel -> world map mirrors, see component_polygon)."""
    return affinity.affine_transform(polygon, affine)


# -- reachable region -------------------------------------------------------------------


def reachable_region(
    room: shapely.Polygon,
    grid: OccupancyGrid | None = None,
    *,
    robot_radius_m: float = 0.4,
    avoid_unknown: bool = False,
) -> Reachable:
    """Where the robot's centre can go: ``room`` eroded by ``robot_radius_m``, at least that
    far from every occupied cell of ``grid`` (and unknown cell, with ``avoid_unknown``).

    Separate components are passages the robot cannot pass; they are listed largest
    first. Raises :class:`GeometryError` when nothing is reachable.
    """
    if not (math.isfinite(robot_radius_m) and robot_radius_m > 0):
        raise InputError("must be a positive number", field="robot_radius_m", value=robot_radius_m)
    region: BaseGeometry = shapely.buffer(room, -robot_radius_m, quad_segs=8)
    if grid is not None and not region.is_empty:
        blocked = grid.occupied | grid.unknown if avoid_unknown else grid.occupied
        region = _clear_of(region, room, grid, blocked, robot_radius_m)
    parts = [p for p in shapely.get_parts(region) if isinstance(p, shapely.Polygon) and p.area >= MIN_COMPONENT_M2]
    if not parts:
        what = "occupied" + (" or unknown" if avoid_unknown else "")
        raise GeometryError(
            f"nothing is reachable: no point of the room ({room.area:.2f} m^2) is {robot_radius_m:g} m "
            f"from its walls{' and ' + what + ' cells' if grid is not None else ''}; the robot does not fit"
        )
    parts.sort(key=lambda p: p.area, reverse=True)
    multi = shapely.MultiPolygon(parts)
    return Reachable(
        region=multi,
        components=parts,
        area_m2=float(multi.area),
        robot_radius_m=robot_radius_m,
        avoid_unknown=avoid_unknown,
    )


def room_reachable(room: Room, *, robot_radius_m: float = 0.4, avoid_unknown: bool = False) -> Reachable:
    """Where the robot's centre can go in ``room`` as planned on: its exact outline
    (:attr:`Room.exact`) eroded by ``robot_radius_m``.

    For a room extracted from a grid every cell that is not free (occupied, unknown,
    or free but cut off by the closing) lies outside the exact outline, so the erosion
    alone keeps the robot radius from each of them, unknown ones included whatever
    ``avoid_unknown`` says; the grid clearance of :func:`reachable_region` (conservative
    by up to a cell diagonal) would only take more off. A polygon room is eroded as given.
    """
    return reachable_region(room.exact, None, robot_radius_m=robot_radius_m, avoid_unknown=avoid_unknown)


def _clear_of(
    region: BaseGeometry,
    room: shapely.Polygon,
    grid: OccupancyGrid,
    blocked: NDArray[np.bool_],
    radius_m: float,
) -> BaseGeometry:
    """``region`` minus every point closer than ``radius_m`` to a ``blocked`` cell.

    Only blocked cells near the room's bounding box matter (a point of the eroded room is
    at least the radius from anything outside the room). The clearance is taken on the
    grid: a cell is kept when the distance from its centre to the nearest blocked cell's
    centre is at least the radius plus one cell diagonal, so every point of a kept cell
    is at least the radius from every point of every blocked cell (conservative: at most
    about 1.4 cells more is taken off than the exact offset would).
    """
    inv = _world_to_pixel_affine(grid)
    u0, v0, u1, v1 = affinity.affine_transform(room, inv).bounds
    margin = int(math.ceil(radius_m / grid.resolution_m)) + 3
    c0, r0 = max(0, int(math.floor(u0)) - margin), max(0, int(math.floor(v0)) - margin)
    c1, r1 = min(grid.width, int(math.ceil(u1)) + margin), min(grid.height, int(math.ceil(v1)) + margin)
    if c0 >= c1 or r0 >= r1:
        return region
    crop = blocked[r0:r1, c0:c1]
    if not crop.any():
        return region
    # cells split in sub x sub parts when the window is small enough: a finer margin
    sub = CLEARANCE_SUBCELLS if crop.size * CLEARANCE_SUBCELLS**2 <= CLEARANCE_MAX_SUBCELLS else 1
    if sub > 1:
        crop = np.repeat(np.repeat(crop, sub, axis=0), sub, axis=1)
    dist = cv2.distanceTransform((~crop).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    clear = dist >= sub * radius_m / grid.resolution_m + math.sqrt(2.0)
    if not clear.any():
        return shapely.Polygon()
    clear_px = affinity.affine_transform(mask_polygons(clear), (1 / sub, 0, 0, 1 / sub, c0, r0))
    clear_world = affinity.affine_transform(clear_px, grid.pixel_to_world_affine())
    return shapely.intersection(region, clear_world)
