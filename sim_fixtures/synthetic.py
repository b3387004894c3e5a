"""Synthetic map_server maps whose true free region is known exactly.

Each generator returns a :class:`SyntheticMap`: a trinary image (0 occupied, 205
unknown, 254 free, map_server's convention, row 0 at the top), its resolution and
origin, the *true free region* as a boolean mask and as a shapely Polygon in map
metres, and one seed point inside each room. ``SyntheticMap.write`` writes the
``.pgm`` (P5) and the map_server ``.yaml``.

Kinds: :func:`rectangle_room`, :func:`l_shape_room`, :func:`furniture_room` (boxes and
round pillars as islands), :func:`two_rooms` (joined by a door), :func:`noisy_room` (a
GMapping-like scan) and :func:`floor_map` (many rooms joined by doors along
corridors; 4000 x 4000 px at 0.05 m for the benchmark). Every kind takes ``seed``
(the numpy Generator seed: sizes, positions and noise are reproducible) and
``resolution_m``.

True free region
----------------
A map is built from a plan of whole cells: free rectangles (rooms, corridors, door
passages) minus islands (furniture boxes, pixel discs for round pillars). The true
free region is exactly that set of cells: ``free_mask`` (image order) and
``free_polygon``, the exact outline of those cells in map metres (same area). It is
what a perfect extraction should return: the rooms' free interior, islands as holes,
bounded by the inner face of the walls, without any of the scan noise. In the clean
kinds the free (254) pixels are exactly the true free region.

Noise (``noisy_room``, ``floor_map(noisy=True)``) stays within what an extraction with
a closing of radius r = 0.1 m (of the non-free cells, i.e. an opening of the free
cells) followed by dropping specks under 0.1 m^2 is meant to remove. With
``r_px = round(0.1 m / resolution)``:

* walls 1-3 px thick, the thickness changing in blocks of about 0.6 m (the outer face
  is jittered; the inner face is the true boundary and stays straight);
* speckle: single occupied pixels in free space, at least ``2 r_px + 2`` px from
  anything not free, from each other and from the seeds; single free pixels inside
  walls, away from the gaps;
* missing wall pixels: gaps through the whole thickness of walls between free space
  and the unknown, on straight stretches, at most ``2 r_px - 1`` px wide (< 0.2 m), at
  least ``2 r_px + 1`` px from corners, door jambs and other gaps (never through a wall
  between two free spaces: a discrete closing does not always shut those);
* laser streaks: 1 px wide free rays from a gap out into the unknown, stopping at the
  first pixel that is not unknown (they never cross a wall).

The cleaned free region then differs from the true one only in cells within r of its
boundary (corners rounded by the opening, shallow dents left at the gaps). The design
keeps the true region what such an extraction sees: islands are at least 0.15 m^2 and
at least 0.4 m from walls and from each other, doors at least 0.8 m wide, rooms and
corridors at least 1.8 m wide.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.affinity import affine_transform
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

log = logging.getLogger(__name__)

OCCUPIED: int = 0
UNKNOWN: int = 205
FREE: int = 254

#: The extraction parameters the noise is bounded by (see the module docstring).
CLOSING_RADIUS_M: float = 0.1
MIN_SPECK_AREA_M2: float = 0.1

OCCUPIED_THRESH: float = 0.65
FREE_THRESH: float = 0.196

_MIN_RESOLUTION_M = 0.01
_MAX_RESOLUTION_M = 0.1
_ISLAND_CLEARANCE_M = 0.4
_DOOR_WIDTH_M = (0.8, 1.2)
_CLEAN_WALL_PX = 2

Origin = tuple[float, float, float]


# --------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class Rect:
    """A block of whole cells: rows ``[r0, r1)``, columns ``[c0, c1)``."""

    r0: int
    r1: int
    c0: int
    c1: int

    def __post_init__(self) -> None:
        if not (self.r1 > self.r0 and self.c1 > self.c0):
            raise ValueError(f"empty rectangle {self}")

    @property
    def slices(self) -> tuple[slice, slice]:
        return slice(self.r0, self.r1), slice(self.c0, self.c1)

    def polygon_px(self) -> Polygon:
        """Outline in pixel-edge coordinates ``(u, v)`` = (column, row)."""
        return shapely.box(self.c0, self.r0, self.c1, self.r1)


@dataclass(frozen=True)
class Disc:
    """A round pillar: the cells whose centre lies within ``radius_px`` of the centre.

    The centre is in pixel-edge coordinates (``row_px``, ``col_px``).
    """

    row_px: float
    col_px: float
    radius_px: float

    def bounds(self) -> Rect:
        return Rect(
            math.floor(self.row_px - self.radius_px),
            math.ceil(self.row_px + self.radius_px) + 1,
            math.floor(self.col_px - self.radius_px),
            math.ceil(self.col_px + self.radius_px) + 1,
        )

    def cells(self) -> tuple[Rect, NDArray[np.bool_]]:
        """The bounding block and the disc's cells inside it."""
        box = self.bounds()
        rows = np.arange(box.r0, box.r1, dtype=np.float64)[:, None] + 0.5
        cols = np.arange(box.c0, box.c1, dtype=np.float64)[None, :] + 0.5
        inside = (rows - self.row_px) ** 2 + (cols - self.col_px) ** 2 <= self.radius_px**2
        return box, inside

    def polygon_px(self) -> Polygon:
        """Exact outline of the disc's cells: the union of one box per row."""
        box, inside = self.cells()
        rows = np.flatnonzero(inside.any(axis=1))
        first = inside[rows].argmax(axis=1)
        last = inside.shape[1] - inside[rows, ::-1].argmax(axis=1)
        boxes = shapely.box(box.c0 + first, box.r0 + rows, box.c0 + last, box.r0 + rows + 1)
        return _as_polygon(shapely.union_all(boxes))


Island = Rect | Disc


@dataclass
class _RoomPlan:
    rects: list[Rect]
    islands: list[Island] = field(default_factory=list)


@dataclass
class _Plan:
    height_px: int
    width_px: int
    rooms: list[_RoomPlan]
    #: Free cells that belong to no room: door passages, corridors.
    passages: list[Rect] = field(default_factory=list)

    def free_rects(self) -> list[Rect]:
        return [r for room in self.rooms for r in room.rects] + list(self.passages)

    def islands(self) -> list[Island]:
        return [i for room in self.rooms for i in room.islands]


def _paint(mask: NDArray[np.bool_], item: Island, value: bool) -> None:
    if isinstance(item, Rect):
        mask[item.slices] = value
    else:
        box, inside = item.cells()
        mask[box.slices][inside] = value


def _shifted(item: Island, dr: int, dc: int) -> Island:
    if isinstance(item, Rect):
        return Rect(item.r0 + dr, item.r1 + dr, item.c0 + dc, item.c1 + dc)
    return Disc(item.row_px + dr, item.col_px + dc, item.radius_px)


def _bbox(rects: Sequence[Rect]) -> Rect:
    return Rect(min(r.r0 for r in rects), max(r.r1 for r in rects), min(r.c0 for r in rects), max(r.c1 for r in rects))


def _room_window(room: _RoomPlan) -> tuple[Rect, NDArray[np.bool_]]:
    """The room's bounding block and its free interior (islands removed) inside it."""
    box = _bbox(room.rects)
    mask = np.zeros((box.r1 - box.r0, box.c1 - box.c0), dtype=bool)
    for rect in room.rects:
        _paint(mask, _shifted(rect, -box.r0, -box.c0), True)
    for island in room.islands:
        _paint(mask, _shifted(island, -box.r0, -box.c0), False)
    return box, mask


def _as_polygon(geom: BaseGeometry) -> Polygon:
    if isinstance(geom, Polygon) and geom.is_valid and not geom.is_empty:
        return geom
    raise ValueError(f"plan does not give one valid polygon (got {geom.geom_type})")


def _polygon_px(rects: Sequence[Rect], islands: Sequence[Island]) -> Polygon:
    free = shapely.union_all([r.polygon_px() for r in rects])
    if islands:
        free = free.difference(shapely.union_all([i.polygon_px() for i in islands]))
    return _as_polygon(shapely.normalize(free))


# ---------------------------------------------------------------------- the result
def pixel_to_world_affine(height_px: int, resolution_m: float, origin: Origin) -> list[float]:
    """``[a, b, d, e, xoff, yoff]`` mapping pixel-edge ``(u, v)`` to map metres.

    map_server's convention: the origin is the pose of the lower-left corner of the
    image (row ``height - 1``), the grid rotated by the yaw about that corner.
    """
    x0, y0, yaw = origin
    c, s = math.cos(yaw), math.sin(yaw)
    r = resolution_m
    # grid frame: gx = u r, gy = (h - v) r; world = origin + R(yaw) (gx, gy)
    return [c * r, s * r, s * r, -c * r, x0 - s * r * height_px, y0 + c * r * height_px]


@dataclass(frozen=True, eq=False)
class SyntheticMap:
    """A generated map and its ground truth (see the module docstring)."""

    kind: str
    seed: int
    #: Trinary image in map_server's convention (0 occupied, 205 unknown, 254 free),
    #: whatever ``negate`` is; ``write`` inverts it when ``negate``.
    image: NDArray[np.uint8]
    resolution_m: float
    origin: Origin
    #: True free region, image order (row 0 at the top).
    free_mask: NDArray[np.bool_]
    #: True free region in map metres: the exact outline of ``free_mask``.
    free_polygon: Polygon
    #: One point inside each room, map metres, in the order of ``room_polygons``.
    seeds_xy: tuple[tuple[float, float], ...]
    #: Each room's free interior in map metres (door passages and corridors excluded).
    room_polygons: tuple[Polygon, ...]
    negate: bool = False
    #: Image order: ``i + 1`` on the free cells of ``room_polygons[i]``, 0 elsewhere
    #: (corridors, door passages, islands, walls).
    room_labels: NDArray[np.int32] | None = field(default=None, repr=False)
    #: Image order: ``i + 1`` on the cells of the islands (furniture) of room ``i``.
    island_labels: NDArray[np.int32] | None = field(default=None, repr=False)

    @property
    def height_px(self) -> int:
        return int(self.image.shape[0])

    @property
    def width_px(self) -> int:
        return int(self.image.shape[1])

    @property
    def cell_area_m2(self) -> float:
        return self.resolution_m**2

    def pixel_to_world(
        self, u: NDArray[np.float64], v: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        a, b, d, e, xoff, yoff = pixel_to_world_affine(self.height_px, self.resolution_m, self.origin)
        return a * u + b * v + xoff, d * u + e * v + yoff

    def cell_centres_xy(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Map-frame centres of all cells, arrays of the image's shape."""
        v, u = np.mgrid[0 : self.height_px, 0 : self.width_px].astype(np.float64) + 0.5
        return self.pixel_to_world(u, v)

    def stored_image(self) -> NDArray[np.uint8]:
        """The pixel values as written to the PGM (inverted when ``negate``)."""
        return (255 - self.image).astype(np.uint8) if self.negate else self.image

    def yaml_text(self, image_name: str) -> str:
        x0, y0, yaw = self.origin
        return (
            f"image: {image_name}\n"
            f"resolution: {self.resolution_m!r}\n"
            f"origin: [{x0!r}, {y0!r}, {yaw!r}]\n"
            f"negate: {int(self.negate)}\n"
            f"occupied_thresh: {OCCUPIED_THRESH!r}\n"
            f"free_thresh: {FREE_THRESH!r}\n"
        )

    def write(self, directory: str | Path, name: str) -> Path:
        """Write ``name.pgm`` (binary P5) and ``name.yaml``; return the YAML's path."""
        folder = Path(directory)
        folder.mkdir(parents=True, exist_ok=True)
        pixels = np.ascontiguousarray(self.stored_image())
        header = f"P5\n{self.width_px} {self.height_px}\n255\n".encode("ascii")
        (folder / f"{name}.pgm").write_bytes(header + pixels.tobytes())
        yaml_path = folder / f"{name}.yaml"
        yaml_path.write_text(self.yaml_text(f"{name}.pgm"), encoding="utf-8")
        log.info("wrote %s (%d x %d px)", yaml_path, self.width_px, self.height_px)
        return yaml_path


# ------------------------------------------------------------------- rendering
def _check_resolution(resolution_m: float) -> float:
    value = float(resolution_m)
    if not (math.isfinite(value) and _MIN_RESOLUTION_M <= value <= _MAX_RESOLUTION_M):
        raise ValueError(
            f"resolution_m must lie in [{_MIN_RESOLUTION_M}, {_MAX_RESOLUTION_M}] m, got {resolution_m!r}"
        )
    return value


def _check_origin(origin: Sequence[float]) -> Origin:
    values = tuple(float(v) for v in origin)
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"origin must be three finite numbers (x_m, y_m, yaw_rad), got {origin!r}")
    return (values[0], values[1], values[2])


def _px(length_m: float, resolution_m: float) -> int:
    return max(1, int(round(length_m / resolution_m)))


def _closing_radius_px(resolution_m: float) -> int:
    return max(1, int(round(CLOSING_RADIUS_M / resolution_m)))


def _distance_to(mask: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Chessboard distance of every cell to the nearest cell of ``mask``."""
    return cast(NDArray[np.float32], cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_C, 3))  # CV_32F


def _render_clean(free: NDArray[np.bool_], islands: NDArray[np.bool_]) -> NDArray[np.uint8]:
    image = np.full(free.shape, UNKNOWN, dtype=np.uint8)
    walls = (_distance_to(free) <= _CLEAN_WALL_PX) & ~free
    image[walls | islands] = OCCUPIED
    image[free] = FREE
    return image


def _seed_cell(mask: NDArray[np.bool_]) -> tuple[int, int]:
    """The cell of ``mask`` farthest from everything outside it (row, col)."""
    padded = np.pad(mask, 1).astype(np.uint8)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
    row, col = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(row), int(col)


def _room_seed(room: _RoomPlan) -> tuple[int, int]:
    box, window = _room_window(room)
    row, col = _seed_cell(window)
    return box.r0 + row, box.c0 + col


def _finish(
    kind: str,
    seed: int,
    plan: _Plan,
    resolution_m: float,
    origin: Origin,
    rng: np.random.Generator | None,
) -> SyntheticMap:
    """Rasterize the plan, draw walls (and noise when ``rng`` is given)."""
    shape = (plan.height_px, plan.width_px)
    free = np.zeros(shape, dtype=bool)
    for rect in plan.free_rects():
        free[rect.slices] = True
    islands = np.zeros(shape, dtype=bool)
    for island in plan.islands():
        _paint(islands, island, True)
    free &= ~islands

    seed_cells = [_room_seed(room) for room in plan.rooms]
    if rng is None:
        image = _render_clean(free, islands)
    else:
        image = _render_noisy(free, seed_cells, resolution_m, rng)

    affine = pixel_to_world_affine(plan.height_px, resolution_m, origin)

    def to_world(poly: Polygon) -> Polygon:
        return orient(affine_transform(poly, affine), sign=1.0)

    free_polygon = to_world(_polygon_px(plan.free_rects(), plan.islands()))
    room_labels = np.zeros(shape, dtype=np.int32)
    island_labels = np.zeros(shape, dtype=np.int32)
    for i, room in enumerate(plan.rooms):
        for rect in room.rects:
            room_labels[rect.slices] = i + 1
        for island in room.islands:
            if isinstance(island, Rect):
                island_labels[island.slices] = i + 1
            else:
                box, inside = island.cells()
                island_labels[box.slices][inside] = i + 1
    room_labels[island_labels > 0] = 0
    rooms = tuple(to_world(_polygon_px(room.rects, room.islands)) for room in plan.rooms)
    a, b, d, e, xoff, yoff = affine
    seeds = tuple(
        (a * (c + 0.5) + b * (r + 0.5) + xoff, d * (c + 0.5) + e * (r + 0.5) + yoff) for r, c in seed_cells
    )
    return SyntheticMap(
        kind=kind,
        seed=seed,
        image=image,
        resolution_m=resolution_m,
        origin=origin,
        free_mask=free,
        free_polygon=free_polygon,
        seeds_xy=seeds,
        room_polygons=rooms,
        room_labels=room_labels,
        island_labels=island_labels,
    )


# ---------------------------------------------------------------------- noise
def _lattice_pick(
    candidates: NDArray[np.bool_], spacing_px: int, probability: float, rng: np.random.Generator
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Random candidate cells, pairwise more than ``spacing_px`` apart (chessboard).

    One random position per lattice cell of side ``2 * spacing_px``, restricted to the
    first ``spacing_px`` rows and columns of it, kept if it is a candidate and with
    ``probability``.
    """
    step = 2 * spacing_px
    height, width = candidates.shape
    off_r, off_c = (int(v) for v in rng.integers(0, step, size=2))
    n_r, n_c = (height + off_r) // step + 1, (width + off_c) // step + 1
    rows = (np.arange(n_r)[:, None] * step - off_r + rng.integers(0, spacing_px, size=(n_r, n_c))).ravel()
    cols = (np.arange(n_c)[None, :] * step - off_c + rng.integers(0, spacing_px, size=(n_r, n_c))).ravel()
    keep = rng.random(rows.size) < probability
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width) & keep
    rows, cols = rows[inside], cols[inside]
    hit = candidates[rows, cols]
    return rows[hit], cols[hit]


_NORMALS: tuple[tuple[int, int], ...] = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _inner_face(free: NDArray[np.bool_], walls: NDArray[np.bool_]) -> NDArray[np.int8]:
    """For each wall cell with exactly one free 4-neighbour, the index into ``_NORMALS``
    of its outward normal (away from that neighbour); -1 elsewhere."""
    padded = np.pad(free, 1)
    # free neighbour above -> normal (1, 0) points down, and so on.
    neighbour = (
        padded[:-2, 1:-1],  # above
        padded[2:, 1:-1],  # below
        padded[1:-1, :-2],  # left
        padded[1:-1, 2:],  # right
    )
    count = np.sum(neighbour, axis=0)
    face = np.full(free.shape, -1, dtype=np.int8)
    for index, has in enumerate(neighbour):
        face[walls & has & (count == 1)] = index
    return face


def _cut_gaps(
    image: NDArray[np.uint8],
    free: NDArray[np.bool_],
    resolution_m: float,
    rng: np.random.Generator,
) -> list[tuple[float, float, int]]:
    """Cut gaps through straight wall stretches; return (row, col, normal index) of
    each gap's centre on the inner face."""
    r_px = _closing_radius_px(resolution_m)
    max_gap_px = 2 * r_px - 1
    margin = 2 * r_px + 1
    face = _inner_face(free, image == OCCUPIED)
    rows, cols = np.nonzero(face >= 0)
    if rows.size == 0:
        return []
    wanted = max(1, int(rows.size * resolution_m / 4.0))  # about one gap per 4 m of wall
    order = rng.permutation(rows.size)[: 4 * wanted]
    blocked = np.zeros(image.shape, dtype=bool)
    height, width = image.shape
    gaps: list[tuple[float, float, int]] = []
    for i in order:
        if len(gaps) >= wanted:
            break
        r, c = int(rows[i]), int(cols[i])
        normal = int(face[r, c])
        dr, dc = _NORMALS[normal]
        tr, tc = abs(dc), abs(dr)  # tangent
        width_px = int(rng.integers(1, max_gap_px + 1))
        k = np.arange(-margin, width_px + margin)
        run_r, run_c = r + k * tr, c + k * tc
        if run_r.min() < 0 or run_c.min() < 0 or run_r.max() >= height or run_c.max() >= width:
            continue
        if not np.all(face[run_r, run_c] == normal) or blocked[run_r, run_c].any():
            continue
        # through the whole wall: the occupied run from the inner face outward, which
        # must end in the unknown (a gap into another free space could stay open)
        depth = np.arange(0, 5)
        j = np.arange(width_px)[:, None]
        cr = r + j * tr + depth[None, :] * dr
        cc = c + j * tc + depth[None, :] * dc
        if cr.min() < 0 or cc.min() < 0 or cr.max() >= height or cc.max() >= width:
            continue
        values = image[cr, cc]
        solid = np.cumprod(values == OCCUPIED, axis=1).astype(bool)
        run = solid.sum(axis=1)
        if run.max() >= depth.size or not np.all(values[np.arange(width_px), run] == UNKNOWN):
            continue
        image[cr[solid], cc[solid]] = FREE
        lo_r, hi_r = min(run_r.min(), r + 3 * dr), max(run_r.max(), r + 3 * dr)
        lo_c, hi_c = min(run_c.min(), c + 3 * dc), max(run_c.max(), c + 3 * dc)
        blocked[max(0, lo_r - margin) : hi_r + margin + 1, max(0, lo_c - margin) : hi_c + margin + 1] = True
        gaps.append((r + 0.5 + (width_px - 1) / 2 * tr, c + 0.5 + (width_px - 1) / 2 * tc, normal))
    return gaps


def _draw_streak(
    image: NDArray[np.uint8],
    free: NDArray[np.bool_],
    start: tuple[float, float],
    normal: int,
    resolution_m: float,
    rng: np.random.Generator,
) -> int:
    """A 1 px free ray from a gap into the unknown; returns the number of cells drawn."""
    dr, dc = _NORMALS[normal]
    angle = math.atan2(dr, dc) + float(rng.uniform(-math.pi / 4, math.pi / 4))
    length_px = float(rng.uniform(0.5, 4.0)) / resolution_m
    t = np.arange(0.0, length_px, 0.5)
    rows = np.floor(start[0] + t * math.sin(angle)).astype(np.int64)
    cols = np.floor(start[1] + t * math.cos(angle)).astype(np.int64)
    height, width = image.shape
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    first_out = int(np.argmin(inside)) if not inside.all() else rows.size
    rows, cols = rows[:first_out], cols[:first_out]
    values = image[rows, cols]
    unknown = values == UNKNOWN
    if not unknown.any():
        return 0
    begin = int(np.argmax(unknown))
    # before the unknown: only the gap just cut and the wall next to it, no room
    if begin == 0 or free[rows[:begin], cols[:begin]].any():
        return 0
    tail = unknown[begin:]
    end = begin + (int(np.argmin(tail)) if not tail.all() else tail.size)
    image[rows[begin:end], cols[begin:end]] = FREE
    return end - begin


def _render_noisy(
    free: NDArray[np.bool_],
    seed_cells: Sequence[tuple[int, int]],
    resolution_m: float,
    rng: np.random.Generator,
) -> NDArray[np.uint8]:
    """Walls 1-3 px thick, speckle, gaps and laser streaks (module docstring)."""
    height, width = free.shape
    r_px = _closing_radius_px(resolution_m)
    spacing = 2 * r_px + 2

    block = _px(0.6, resolution_m)
    coarse = rng.integers(1, 4, size=(height // block + 1, width // block + 1)).astype(np.float32)
    thickness = np.repeat(np.repeat(coarse, block, axis=0), block, axis=1)[:height, :width]
    walls = (_distance_to(free) <= thickness) & ~free

    image = np.full(free.shape, UNKNOWN, dtype=np.uint8)
    image[walls] = OCCUPIED
    image[free] = FREE

    gaps = _cut_gaps(image, free, resolution_m, rng)
    streak_cells = 0
    for row, col, normal in gaps:
        if rng.random() < 0.7:
            streak_cells += _draw_streak(image, free, (row, col), normal, resolution_m, rng)

    # free speckle in walls, away from the gaps
    near_gap = np.zeros(free.shape, dtype=bool)
    for row, col, _ in gaps:
        r, c = int(row), int(col)
        near_gap[max(0, r - 2 * spacing) : r + 2 * spacing + 1, max(0, c - 2 * spacing) : c + 2 * spacing + 1] = True
    wall_rows, wall_cols = _lattice_pick((image == OCCUPIED) & ~near_gap, spacing, 0.6, rng)
    image[wall_rows, wall_cols] = FREE

    # occupied speckle in free space, away from walls, islands and seeds
    room_for_speck = cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_C, 3) > spacing
    for r, c in seed_cells:
        room_for_speck[max(0, r - spacing) : r + spacing + 1, max(0, c - spacing) : c + spacing + 1] = False
    speck_rows, speck_cols = _lattice_pick(room_for_speck, spacing, 0.08, rng)
    image[speck_rows, speck_cols] = OCCUPIED
    log.debug(
        "noise: %d gaps, %d streak cells, %d wall specks, %d free specks",
        len(gaps),
        streak_cells,
        wall_rows.size,
        speck_rows.size,
    )
    return image


# ------------------------------------------------------------------ room shapes
def _uniform_px(rng: np.random.Generator, lo_m: float, hi_m: float, resolution_m: float) -> int:
    return _px(float(rng.uniform(lo_m, hi_m)), resolution_m)


def _place_islands(room: _RoomPlan, count: int, resolution_m: float, rng: np.random.Generator) -> None:
    """Add up to ``count`` boxes and pillars, clear of the walls and of each other.

    Works in the room's bounding block; islands are stored in map cells.
    """
    clearance = _px(_ISLAND_CLEARANCE_M, resolution_m)
    kernel = np.ones((2 * clearance + 1, 2 * clearance + 1), dtype=np.uint8)
    box, interior = _room_window(room)
    shape = interior.shape
    allowed = ~cv2.dilate(
        (~interior).astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1
    ).astype(bool)
    rows, cols = np.nonzero(allowed)
    if rows.size == 0:
        return
    attempts = 0
    while count > 0 and attempts < 60 * count:
        attempts += 1
        i = int(rng.integers(rows.size))
        r, c = int(rows[i]), int(cols[i])
        island: Island
        if rng.random() < 0.4:
            radius_px = float(rng.uniform(0.25, 0.45)) / resolution_m
            island = Disc(r + 0.5, c + 0.5, radius_px)
        else:
            h = _uniform_px(rng, 0.4, 1.6, resolution_m)
            w = _uniform_px(rng, 0.4, 1.6, resolution_m)
            island = Rect(r, r + h, c, c + w)
        bounds = island.bounds() if isinstance(island, Disc) else island
        if bounds.r0 < 0 or bounds.c0 < 0 or bounds.r1 > shape[0] or bounds.c1 > shape[1]:
            continue
        cells = np.zeros(shape, dtype=bool)
        _paint(cells, island, True)
        if not allowed[cells].all():
            continue
        room.islands.append(_shifted(island, box.r0, box.c0))
        allowed &= ~cv2.dilate(cells.astype(np.uint8), kernel).astype(bool)
        count -= 1


def _single_room_plan(
    rects_m: Callable[[np.random.Generator, float], list[tuple[int, int, int, int]]],
    margin_m: float,
    resolution_m: float,
    rng: np.random.Generator,
) -> _Plan:
    """A plan holding one room made of rectangles given relative to its corner."""
    margin = _px(margin_m, resolution_m)
    rects = [Rect(margin + r0, margin + r1, margin + c0, margin + c1) for r0, r1, c0, c1 in rects_m(rng, resolution_m)]
    height = max(r.r1 for r in rects) + margin
    width = max(r.c1 for r in rects) + margin
    return _Plan(height, width, [_RoomPlan(rects)])


def _rectangle_rects(
    lo_m: float, hi_m: float
) -> Callable[[np.random.Generator, float], list[tuple[int, int, int, int]]]:
    def rects(rng: np.random.Generator, resolution_m: float) -> list[tuple[int, int, int, int]]:
        h = _uniform_px(rng, lo_m, hi_m, resolution_m)
        w = _uniform_px(rng, lo_m, hi_m, resolution_m)
        return [(0, h, 0, w)]

    return rects


def _l_shape_rects(rng: np.random.Generator, resolution_m: float) -> list[tuple[int, int, int, int]]:
    """An outer rectangle with one corner cut away, both arms at least 2 m wide."""
    h = _uniform_px(rng, 5.0, 10.0, resolution_m)
    w = _uniform_px(rng, 5.0, 10.0, resolution_m)
    arm = _px(2.0, resolution_m)
    cut_h = int(rng.integers(arm, h - arm + 1))
    cut_w = int(rng.integers(arm, w - arm + 1))
    corner = int(rng.integers(4))  # which corner is cut: 0 top-left, 1 top-right, 2 bottom-left, 3 bottom-right
    top = corner < 2
    left = corner % 2 == 0
    # full-height band on the side away from the cut, and the remaining band
    if left:
        full = (0, h, cut_w, w)
        part = (cut_h, h, 0, cut_w) if top else (0, h - cut_h, 0, cut_w)
    else:
        full = (0, h, 0, w - cut_w)
        part = (cut_h, h, w - cut_w, w) if top else (0, h - cut_h, w - cut_w, w)
    return [full, part]


# -------------------------------------------------------------------- the kinds
def rectangle_room(
    seed: int = 0, *, resolution_m: float = 0.05, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> SyntheticMap:
    """A clean rectangular room, 3-9 m a side."""
    res = _check_resolution(resolution_m)
    rng = np.random.default_rng(seed)
    plan = _single_room_plan(_rectangle_rects(3.0, 9.0), 0.5, res, rng)
    return _finish("rectangle", seed, plan, res, _check_origin(origin), None)


def l_shape_room(
    seed: int = 0, *, resolution_m: float = 0.05, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> SyntheticMap:
    """A clean L-shaped room, 5-10 m outer sides, arms at least 2 m wide."""
    res = _check_resolution(resolution_m)
    rng = np.random.default_rng(seed)
    plan = _single_room_plan(_l_shape_rects, 0.5, res, rng)
    return _finish("l_shape", seed, plan, res, _check_origin(origin), None)


def furniture_room(
    seed: int = 0, *, resolution_m: float = 0.05, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> SyntheticMap:
    """A clean room, 5-10 m a side, with 2-6 islands: boxes and round pillars."""
    res = _check_resolution(resolution_m)
    rng = np.random.default_rng(seed)
    plan = _single_room_plan(_rectangle_rects(5.0, 10.0), 0.5, res, rng)
    _place_islands(plan.rooms[0], int(rng.integers(2, 7)), res, rng)
    return _finish("furniture", seed, plan, res, _check_origin(origin), None)


def two_rooms(
    seed: int = 0, *, resolution_m: float = 0.05, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> SyntheticMap:
    """Two clean rooms side by side, sharing a wall, joined by a door 0.8-1.2 m wide."""
    res = _check_resolution(resolution_m)
    rng = np.random.default_rng(seed)
    margin = _px(0.5, res)
    wall = _CLEAN_WALL_PX
    h_a, w_a = _uniform_px(rng, 3.0, 8.0, res), _uniform_px(rng, 3.0, 7.0, res)
    h_b, w_b = _uniform_px(rng, 3.0, 8.0, res), _uniform_px(rng, 3.0, 7.0, res)
    door = _uniform_px(rng, *_DOOR_WIDTH_M, res)
    # vertical offset of room B so that the shared stretch still takes the door
    shared_min = door + 2 * _px(0.3, res)
    low = -(h_b - shared_min)
    high = h_a - shared_min
    offset = int(rng.integers(low, high + 1))
    top = margin + max(0, -offset)
    a = Rect(top, top + h_a, margin, margin + w_a)
    b = Rect(top + offset, top + offset + h_b, a.c1 + wall, a.c1 + wall + w_b)
    lo, hi = max(a.r0, b.r0) + _px(0.3, res), min(a.r1, b.r1) - _px(0.3, res) - door
    door_r0 = int(rng.integers(lo, hi + 1))
    passage = Rect(door_r0, door_r0 + door, a.c1, b.c0)
    plan = _Plan(max(a.r1, b.r1) + margin, b.c1 + margin, [_RoomPlan([a]), _RoomPlan([b])], [passage])
    return _finish("two_rooms", seed, plan, res, _check_origin(origin), None)


def noisy_room(
    seed: int = 0, *, resolution_m: float = 0.05, origin: Sequence[float] = (0.0, 0.0, 0.0)
) -> SyntheticMap:
    """A GMapping-like scan of one room (rectangle or L, 0-3 islands), with noise.

    Walls 1-3 px, speckle, missing wall pixels and laser streaks into the unknown
    outside, all within the bounds of the module docstring.
    """
    res = _check_resolution(resolution_m)
    rng = np.random.default_rng(seed)
    shape_rects = _l_shape_rects if rng.random() < 0.5 else _rectangle_rects(4.0, 10.0)
    plan = _single_room_plan(shape_rects, 2.5, res, rng)
    _place_islands(plan.rooms[0], int(rng.integers(0, 4)), res, rng)
    return _finish("noisy_room", seed, plan, res, _check_origin(origin), rng)


def floor_map(
    width_px: int = 4000,
    height_px: int = 4000,
    resolution_m: float = 0.05,
    seed: int = 0,
    *,
    noisy: bool = True,
    origin: Sequence[float] | None = None,
    furniture_share: float = 0.33,
    kind: str = "floor",
) -> SyntheticMap:
    """A whole floor filling the map: bands of rooms on both sides of corridors.

    Horizontal corridors (1.8-2.4 m) each have a row of rooms (4-7 m deep, 3-8 m wide)
    on either side, every room with one door onto its corridor; a spine corridor on
    the left joins all corridors, so the free region is one connected polygon. About
    a third of the rooms (``furniture_share``) hold one or two islands. ``origin``
    defaults to the map's centre at (0, 0), as GMapping writes it. ``room_polygons`` and
    ``room_labels`` are the rooms alone (corridors and door passages are no room).
    """
    res = _check_resolution(resolution_m)
    margin = _px(1.0, res)
    wall = max(2, _px(0.15, res))
    band_min_px = 2 * _px(7.0, res) + _px(2.4, res) + 4 * wall + 2 * margin
    if int(width_px) != width_px or int(height_px) != height_px:
        raise ValueError(f"width_px and height_px must be integers, got {width_px!r}, {height_px!r}")
    if height_px < band_min_px or width_px < band_min_px:
        raise ValueError(
            f"floor_map needs at least {band_min_px} x {band_min_px} px at {res} m, got {width_px} x {height_px}"
        )
    rng = np.random.default_rng(seed)
    if origin is None:
        origin = (-width_px * res / 2, -height_px * res / 2, 0.0)
    pose = _check_origin(origin)

    spine = Rect(margin + wall, height_px - margin - wall, margin + wall, margin + wall + _px(2.0, res))
    passages: list[Rect] = [spine]
    rooms: list[_RoomPlan] = []
    left = spine.c1 + wall
    right = width_px - margin - wall
    door_margin = _px(0.3, res)

    def room_row(r0: int, r1: int, door_row: tuple[int, int]) -> None:
        c = left
        while right - c >= _px(3.0, res):
            w = _uniform_px(rng, 3.0, 8.0, res)
            if right - (c + w + wall) < _px(3.0, res):
                w = right - c  # the last room takes the rest of the row
            room = _RoomPlan([Rect(r0, r1, c, c + w)])
            door = min(_uniform_px(rng, *_DOOR_WIDTH_M, res), w - 2 * door_margin)
            d0 = int(rng.integers(c + door_margin, c + w - door_margin - door + 1))
            passages.append(Rect(door_row[0], door_row[1], d0, d0 + door))
            if rng.random() < furniture_share:
                _place_islands(room, int(rng.integers(1, 3)), res, rng)
            rooms.append(room)
            c += w + wall

    row = margin + wall
    bottom = height_px - margin - wall
    band_px = 2 * _px(4.0, res) + _px(2.4, res) + 2 * wall  # the smallest band
    while bottom - row >= band_px:
        remaining = bottom - row
        corridor = _uniform_px(rng, 1.8, 2.4, res)
        depth_a = _uniform_px(rng, 4.0, 7.0, res)
        depth_b = _uniform_px(rng, 4.0, 7.0, res)
        if remaining - (depth_a + depth_b + corridor + 3 * wall) < band_px:
            # the last band: its two room rows share what is left of the floor
            rooms_px = remaining - corridor - 2 * wall
            depth_a = rooms_px // 2
            depth_b = rooms_px - depth_a
        corridor_r0 = row + depth_a + wall
        corridor_r1 = corridor_r0 + corridor
        end = corridor_r1 + wall + depth_b
        passages.append(Rect(corridor_r0, corridor_r1, spine.c0, right))
        room_row(row, row + depth_a, (row + depth_a, corridor_r0))
        room_row(corridor_r1 + wall, end, (corridor_r1, corridor_r1 + wall))
        row = end + wall

    plan = _Plan(int(height_px), int(width_px), rooms, passages)
    return _finish(kind, seed, plan, res, pose, rng if noisy else None)


#: The office floor of the room-segmentation benchmark: 37 x 37 m (1,369 m^2, of which
#: about 1,150 m^2 free), 20-30 rooms.
OFFICE_FLOOR_SIDE_M = 37.0


def office_floor(seed: int = 0, *, resolution_m: float = 0.05, noisy: bool = True) -> SyntheticMap:
    """A GMapping-like scan of an office floor of 1,369 m^2 (about 1,150 m^2 free): rooms 3-8 m wide and
    4-7 m deep along corridors 1.8-2.4 m wide, one door 0.8-1.2 m wide each, two rooms in
    three furnished (1-2 boxes or pillars each); :func:`floor_map` at 37 x 37 m.
    ``room_polygons`` / ``room_labels`` are the generator's rooms (the ground truth of a
    room segmentation), ``island_labels`` each room's furniture."""
    res = _check_resolution(resolution_m)
    side = int(round(OFFICE_FLOOR_SIDE_M / res))
    return floor_map(side, side, res, seed, noisy=noisy, furniture_share=0.67, kind="office_floor")


# ------------------------------------------------------------------ fixtures
@dataclass(frozen=True)
class FixtureSpec:
    """One fixture map: the file stem and how it is made."""

    name: str
    make: Callable[..., SyntheticMap]
    kwargs: dict[str, Any]
    negate: bool = False
    note: str = ""

    def build(self) -> SyntheticMap:
        result = self.make(**self.kwargs)
        if self.negate:
            result = dataclasses.replace(result, negate=True)
        return result


FIXTURES: tuple[FixtureSpec, ...] = (
    FixtureSpec("rectangle", rectangle_room, {"seed": 1}),
    FixtureSpec("l_shape", l_shape_room, {"seed": 2}),
    FixtureSpec("furniture", furniture_room, {"seed": 3}),
    FixtureSpec("two_rooms", two_rooms, {"seed": 4}),
    FixtureSpec("noisy_room", noisy_room, {"seed": 5}),
    FixtureSpec(
        "floor",
        floor_map,
        {"width_px": 1000, "height_px": 720, "resolution_m": 0.05, "seed": 6, "noisy": True},
    ),
    FixtureSpec(
        "l_shape_yaw",
        l_shape_room,
        {"seed": 7, "origin": (2.0, -1.5, math.pi / 6)},
        note="origin yaw = pi/6 (30 deg)",
    ),
    FixtureSpec("two_rooms_negate", two_rooms, {"seed": 8}, negate=True, note="negate = 1 (image inverted)"),
)


def _readme(built: Sequence[tuple[FixtureSpec, SyntheticMap]]) -> str:
    lines = [
        "# Synthetic maps",
        "",
        "Made by `sim_fixtures/synthetic.py`; regenerate them all, byte for byte, from the repo root with",
        "",
        "```sh",
        "python -m sim_fixtures.synthetic -o sim_fixtures/maps/synthetic",
        "```",
        "",
        "Each map is a map_server pair (`NAME.pgm`, binary P5, and `NAME.yaml`), trinary pixels",
        "(0 occupied, 205 unknown, 254 free; inverted when `negate: 1`). The true free region",
        "of every map (what a perfect extraction returns) and the noise bounds are defined in the",
        "module docstring of `sim_fixtures/synthetic.py`; `tests/test_synthetic.py` checks that",
        "these files equal what the generator makes for the seeds below.",
        "",
        "| file | generator | arguments | size px | m / px | origin | negate | true free m^2 | rooms | note |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for spec, result in built:
        args = ", ".join(f"{k}={v!r}" for k, v in spec.kwargs.items())
        origin = "[" + ", ".join(f"{v:.6g}" for v in result.origin) + "]"
        lines.append(
            f"| `{spec.name}` | `{spec.make.__name__}` | `{args}` | {result.width_px} x {result.height_px} "
            f"| {result.resolution_m:g} | {origin} | {int(result.negate)} | {result.free_polygon.area:.2f} "
            f"| {len(result.room_polygons)} | {spec.note} |"
        )
    lines += ["", "Seeds are numpy `default_rng` seeds; same seed, same map.", ""]
    return "\n".join(lines)


def write_fixtures(directory: str | Path, specs: Sequence[FixtureSpec] = FIXTURES) -> list[Path]:
    """Write every fixture map and a README.md into ``directory``."""
    folder = Path(directory)
    built = [(spec, spec.build()) for spec in specs]
    paths = [result.write(folder, spec.name) for spec, result in built]
    (folder / "README.md").write_text(_readme(built), encoding="utf-8")
    return paths


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sim_fixtures.synthetic", description="Write the synthetic fixture maps."
    )
    parser.add_argument("-o", "--out", type=Path, default=Path("sim_fixtures/maps/synthetic"), help="output folder")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    write_fixtures(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
