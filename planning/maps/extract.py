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
3. **Outline.** The region's exact pixel-edge outline is traced (:func:`trace_rings`):
   obstacles inside it (furniture, pillars) are holes; holes under ``min_area_m2``
   (specks) are filled and reported.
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
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from planning.errors import GeometryError, InputError, RoomError, ZoneError
from planning.maps.occupancy import OccupancyGrid
from planning.maps.simplify import CORNER_ALLOWANCE, SIMPLIFY_MODES, outline_distances, simplify_room

log = logging.getLogger(__name__)

#: Share of the free area a simplified room may lose before a warning.
LOST_SHARE_WARN = 0.02
#: Hausdorff distance: outline points at most this many cells apart are measured.
HAUSDORFF_STEP_CELLS = 2.0
#: ... but no more than about this many points in all besides the vertices (huge rooms).
HAUSDORFF_MAX_SAMPLES = 20_000
#: Clearance from blocked cells is computed on cells split in this many parts a side ...
CLEARANCE_SUBCELLS = 2
#: ... when the window then holds at most this many parts (else on whole cells).
CLEARANCE_MAX_SUBCELLS = 4_000_000
#: Reachable components smaller than this are numerical crumbs, not places to stop.
MIN_COMPONENT_M2 = 1e-4


@dataclass(frozen=True)
class Fidelity:
    """How far the room polygon is from the closed free region it was extracted from."""

    iou: float  #: intersection over union with the closed free region
    hausdorff_m: float  #: between the outlines (speck holes filled, see :func:`measure_fidelity`)
    area_gained_m2: float  #: in the polygon but not free
    area_lost_m2: float  #: free but not in the polygon
    reference_area_m2: float  #: area of the closed free region

    @property
    def lost_share(self) -> float:
        """Lost area as a share of the free area."""
        return self.area_lost_m2 / self.reference_area_m2 if self.reference_area_m2 > 0 else 0.0

    @property
    def gained_share(self) -> float:
        return self.area_gained_m2 / self.reference_area_m2 if self.reference_area_m2 > 0 else 0.0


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
    zone: shapely.Polygon | None = None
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
    zone: shapely.Polygon | None = None,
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
    cell_m2 = grid.cell_area_m2
    min_cells = min_area_m2 / cell_m2
    if zone is not None:
        mask, offset, selection = _select_zone(grid, free_closed, zone, zone_file, min_cells)
    else:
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
        offset = (x0, y0)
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
    warnings: list[str] = []
    if n_specks:
        log.info("%d speck hole(s) under %g m^2 filled (%.3f m^2)", n_specks, min_area_m2, specks_area)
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
    zone: shapely.Polygon,
    zone_file: str | None,
    min_cells: float,
) -> tuple[NDArray[np.bool_], tuple[int, int], str]:
    name = zone_file or "(zone polygon)"
    if not isinstance(zone, shapely.Polygon) or zone.is_empty or not zone.is_valid or not zone.area > 0:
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


# -- fidelity ---------------------------------------------------------------------------


def measure_fidelity(
    polygon: shapely.Polygon,
    reference: shapely.Polygon,
    outline: shapely.Polygon | None = None,
    *,
    step_m: float | None = None,
) -> Fidelity:
    """IoU and area gained/lost of ``polygon`` against ``reference``; the Hausdorff distance
    between the outlines of ``polygon`` and ``outline`` (default ``reference``).

    :func:`extract_room` passes the closed free region as ``reference`` and the same region
    with its speck holes filled as ``outline``: a filled speck is area gained, but its
    distance from the nearest wall is no measure of how far an outline moved. When
    ``outline`` is given it must be ``reference`` with some holes filled; the overlay is
    then done on it (fewer rings) and the filled holes' share inside ``polygon`` taken
    off. See :func:`outline_hausdorff` for ``step_m``.
    """
    if outline is None or outline is reference:
        other = reference
        inter = shapely.intersection(polygon, reference).area
    else:
        other = outline
        inter = shapely.intersection(polygon, outline).area
        ref_holes = _interior_rings(reference)
        out_holes = _interior_rings(outline)
        filled_rings = ref_holes[~np.isin(_first_points(ref_holes), _first_points(out_holes))]
        if len(filled_rings):
            specks = cast(NDArray[np.object_], shapely.polygons(filled_rings))  # an array of rings in
            shapely.prepare(polygon)
            inside = shapely.contains(polygon, specks)
            inter -= float(shapely.area(specks[inside]).sum())
            if (~inside).any():
                inter -= float(shapely.area(shapely.intersection(polygon, specks[~inside])).sum())
    union = polygon.area + reference.area - inter
    gained = polygon.area - inter
    lost = reference.area - inter
    hausdorff = outline_hausdorff(polygon, other, step_m=step_m)
    return Fidelity(
        iou=float(inter / union) if union > 0 else 0.0,
        hausdorff_m=hausdorff,
        area_gained_m2=float(max(gained, 0.0)),
        area_lost_m2=float(max(lost, 0.0)),
        reference_area_m2=float(reference.area),
    )


def _interior_rings(polygon: shapely.Polygon) -> NDArray[np.object_]:
    """The holes of ``polygon``, an array of LinearRings."""
    holes = shapely.get_interior_ring(polygon, np.arange(shapely.get_num_interior_rings(polygon)))
    return cast(NDArray[np.object_], holes)  # an array of indices in, an array out


def _first_points(rings: NDArray[np.object_]) -> NDArray[np.complex128]:
    """Each ring's first vertex as a complex number (an identity for rings of one polygon)."""
    xy = shapely.get_coordinates(shapely.get_point(rings, 0)) if len(rings) else np.zeros((0, 2))
    return xy[:, 0] + 1j * xy[:, 1]


def outline_hausdorff(a: BaseGeometry, b: BaseGeometry, *, step_m: float | None = None) -> float:
    """The Hausdorff distance between the outlines (all rings) of ``a`` and ``b``.

    Discrete: every vertex of each outline, plus points at most ``step_m`` apart along
    it (default: a hundredth of the larger bounding-box side; raised so that the points
    number at most about :data:`HAUSDORFF_MAX_SAMPLES` beyond the vertices), is measured
    to the other outline's segments through an STR tree. Exact when the farthest point
    is a vertex; otherwise low by at most half the step.
    """
    la, lb = shapely.boundary(a), shapely.boundary(b)
    if la.is_empty or lb.is_empty:
        return 0.0 if la.is_empty and lb.is_empty else math.inf
    if step_m is None:
        x0, y0, x1, y1 = shapely.union(shapely.envelope(a), shapely.envelope(b)).bounds
        step_m = max(x1 - x0, y1 - y0) / 100.0 or 1.0
    step_m = max(step_m, (la.length + lb.length) / HAUSDORFF_MAX_SAMPLES)
    return max(_directed_outline_distance(la, lb, step_m), _directed_outline_distance(lb, la, step_m))


def _directed_outline_distance(src: BaseGeometry, dst: BaseGeometry, step_m: float) -> float:
    dist = outline_distances(shapely.get_coordinates(shapely.segmentize(src, step_m)), dst)
    return float(dist.max()) if len(dist) else 0.0


# -- exact outlines ---------------------------------------------------------------------

#: How far (pixels) the two passes of an outline through a saddle corner are moved apart.
SADDLE_OFFSET_PX = 1e-5
_E, _S, _W, _N = 0, 1, 2, 3
_STEP = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)  # (du, dv) per direction


def trace_rings(mask: NDArray[np.bool_]) -> list[NDArray[np.float64]]:
    """The exact pixel-edge outlines of the True cells of ``mask`` (4-connected).

    Returns closed rings ``(n, 2)`` of ``(u, v)`` pixel-edge coordinates without collinear
    vertices. Outer boundaries have positive shoelace area in ``(u, v)``, hole boundaries
    negative. Where two True cells touch only at a corner (a saddle) the outline passes
    between them (they are not connected), and each of its two passes through that
    corner is moved :data:`SADDLE_OFFSET_PX` toward its cell, so rings are simple and
    never touch: the polygon of one region is valid by construction.
    """
    h, w = mask.shape
    p = np.zeros((h + 2, w + 2), dtype=bool)
    p[1:-1, 1:-1] = mask
    stride = w + 3  # vertices per row of the padded lattice
    # horizontal edges at v = i between padded rows i-1 and i, u from j to j+1
    hi, hj = np.nonzero(p[1:, :] != p[:-1, :])
    hi = hi + 1
    below = p[hi, hj]
    h_start = np.where(below, hi * stride + hj, hi * stride + hj + 1)
    h_dir = np.where(below, _E, _W)
    # vertical edges at u = j between padded columns j-1 and j, v from i to i+1
    vi, vj = np.nonzero(p[:, 1:] != p[:, :-1])
    vj = vj + 1
    left = p[vi, vj - 1]
    v_start = np.where(left, vi * stride + vj, (vi + 1) * stride + vj)
    v_dir = np.where(left, _S, _N)
    start = np.concatenate([h_start, v_start]).astype(np.int64)
    direction = np.concatenate([h_dir, v_dir]).astype(np.int64)
    if len(start) == 0:
        return []
    step = _STEP[direction]
    end = start + step[:, 0] + step[:, 1] * stride
    # successor: the first edge leaving the end vertex turning right, straight, then left
    key = start * 4 + direction
    order = np.argsort(key)
    sorted_key = key[order]
    nxt = np.full(len(start), -1, dtype=np.int64)
    for turn in (1, 0, 3):
        todo = np.nonzero(nxt < 0)[0]
        want = end[todo] * 4 + (direction[todo] + turn) % 4
        pos = np.minimum(np.searchsorted(sorted_key, want), len(sorted_key) - 1)
        hit = sorted_key[pos] == want
        nxt[todo[hit]] = order[pos[hit]]
    if (nxt < 0).any():  # pragma: no cover - impossible for a lattice boundary
        raise GeometryError("outline tracing failed: an edge has no successor")
    # vertex of each edge's start; at a saddle (two edges leave the vertex) both passes
    # are moved SADDLE_OFFSET_PX toward the cell they go round, so rings never touch
    xy = np.column_stack([(start % stride - 1), (start // stride - 1)]).astype(np.float64)
    sorted_vertex = sorted_key // 4
    twin = sorted_vertex[1:] == sorted_vertex[:-1]
    saddle = np.zeros(len(start), dtype=bool)
    saddle[order[1:][twin]] = True
    saddle[order[:-1][twin]] = True
    if saddle.any():
        prev = np.empty_like(nxt)
        prev[nxt] = np.arange(len(nxt))
        e = np.nonzero(saddle)[0]
        xy[e] += SADDLE_OFFSET_PX * (_STEP[direction[e]] - _STEP[direction[prev[e]]])
    # rings in successor order; a vertex is kept where the direction turns
    ring_order, lengths = _order_cycles(nxt)
    first = np.cumsum(lengths) - lengths
    prev_in_ring = np.arange(len(ring_order)) - 1
    prev_in_ring[first] = first + lengths - 1
    d = direction[ring_order]
    corner = d != d[prev_in_ring]
    ring_id = np.repeat(np.arange(len(lengths)), lengths)
    kept = ring_order[corner]
    kept_ring = ring_id[corner]
    per_ring = np.bincount(kept_ring, minlength=len(lengths))
    ring_end = np.cumsum(per_ring)
    # close each ring by repeating its first vertex after its last
    closed = np.insert(kept, ring_end, kept[ring_end - per_ring])
    return np.split(xy[closed], ring_end[:-1] + np.arange(1, len(lengths)))


def _order_cycles(nxt: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The cycles of the permutation ``nxt``: all elements, cycle after cycle, each in
    successor order; and the length of each cycle."""
    m = len(nxt)
    graph = coo_matrix((np.ones(m, dtype=np.int8), (np.arange(m), nxt)), shape=(m, m)).tocsr()
    n_cycles, label = connected_components(graph, directed=True, connection="weak")
    head = np.full(n_cycles, m, dtype=np.int64)
    np.minimum.at(head, label, np.arange(m))
    # list ranking by pointer jumping: hops from each element to the one before its head
    is_tail = nxt == head[label]
    succ = np.where(is_tail, np.arange(m), nxt)
    dist = np.where(is_tail, 0, 1).astype(np.int64)
    while True:
        moving = succ != succ[succ]
        if not moving.any():
            break
        dist = dist + dist[succ]
        succ = succ[succ]
    length = np.bincount(label, minlength=n_cycles)
    position = length[label] - 1 - dist
    return np.lexsort((position, label)), length


def component_polygon(
    mask: NDArray[np.bool_], offset: tuple[int, int] = (0, 0)
) -> tuple[shapely.Polygon, NDArray[np.float64]]:
    """The exact outline of one 4-connected region as a valid polygon in pixel-edge coordinates.

    ``offset = (col0, row0)`` of the mask in the grid. Also returns the area in cells of
    each hole, in the order of ``polygon.interiors``.
    """
    rings = trace_rings(mask)
    if not rings:
        raise GeometryError("the region has no cell")
    off = np.array(offset, dtype=np.float64)
    areas = np.array([_shoelace(r) for r in rings])
    shell_i = int(np.argmax(areas))
    if (areas > 0).sum() != 1:
        raise GeometryError(f"the region is not 4-connected ({int((areas > 0).sum())} outer outlines)")
    # rings reversed: clockwise shell in pixel (u, v) so that it is counter-clockwise in
    # map metres (the pixel -> world transform mirrors); valid by construction (trace_rings)
    others = [i for i in range(len(rings)) if i != shell_i]
    ring_geoms = _linearrings([rings[i][::-1] + off for i in [shell_i, *others]])
    polygon = shapely.polygons(ring_geoms[0], holes=ring_geoms[1:] if others else None)
    return polygon, -areas[others]


def _shoelace(ring: NDArray[np.float64]) -> float:
    x, y = ring[:-1, 0], ring[:-1, 1]
    x1, y1 = ring[1:, 0], ring[1:, 1]
    return 0.5 * float(np.sum(x * y1 - x1 * y))


def mask_boundary(mask: NDArray[np.bool_], offset: tuple[int, int] = (0, 0)) -> shapely.MultiLineString:
    """Every outline of the True cells of ``mask`` as lines in pixel-edge coordinates."""
    rings = trace_rings(mask)
    if not rings:
        return shapely.MultiLineString()
    coords = np.vstack(rings) + np.array(offset, dtype=np.float64)
    index = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
    lines = cast(NDArray[np.object_], shapely.linestrings(coords, indices=index))  # one per index
    return cast(shapely.MultiLineString, shapely.multilinestrings(lines))  # all of them, one geometry


def _linearrings(rings: list[NDArray[np.float64]]) -> NDArray[np.object_]:
    """LinearRings from closed coordinate arrays, built in one call."""
    coords = np.vstack(rings)
    index = np.repeat(np.arange(len(rings)), [len(r) for r in rings])
    return cast(NDArray[np.object_], shapely.linearrings(coords, indices=index))  # one per index


def mask_polygons(mask: NDArray[np.bool_], offset: tuple[int, int] = (0, 0)) -> shapely.MultiPolygon:
    """The True cells of ``mask`` as valid polygons with holes (pixel-edge coordinates),
    one per 4-connected region. Each hole goes to the smallest outer ring containing it.
    """
    rings = trace_rings(mask)
    if not rings:
        return shapely.MultiPolygon()
    off = np.array(offset, dtype=np.float64)
    areas = np.array([_shoelace(r) for r in rings])
    shell_i = np.nonzero(areas > 0)[0]
    hole_i = np.nonzero(areas < 0)[0]
    ring_geoms = _linearrings([rings[i] + off for i in shell_i] + [rings[i] + off for i in hole_i])
    shells = cast(NDArray[np.object_], shapely.polygons(ring_geoms[: len(shell_i)]))  # an array of rings in
    owner = np.zeros(len(hole_i), dtype=np.int64)
    if len(hole_i):
        probe = shapely.points([rings[i][0] + off for i in hole_i])
        # a hole's first vertex lies on its own outline, strictly inside its owner
        tree = shapely.STRtree(shells)
        hit_hole, hit_shell = tree.query(probe, predicate="within")
        order = np.lexsort((areas[shell_i][hit_shell], hit_hole))
        first = np.unique(hit_hole[order], return_index=True)[1]
        owner[hit_hole[order][first]] = hit_shell[order][first]
    group = np.concatenate([np.arange(len(shell_i)), owner])
    order = np.argsort(group, kind="stable")  # each group: its shell first, then its holes
    polygons = cast(NDArray[np.object_], shapely.polygons(ring_geoms[order], indices=group[order]))  # one per group
    return shapely.MultiPolygon(list(polygons))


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
