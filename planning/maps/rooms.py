"""Room segmentation: a floor's free space split into rooms, and the rooms file.

After Bormann et al., "Room Segmentation: Survey, Implementation, and Analysis" (ICRA
2016) and their ipa_room_segmentation; the code here is our own. :func:`segment_rooms`:

1. **Free space.** The free cells after the closing of :func:`planning.maps.extract.close_free`
   (so scan noise is gone); then every *island* (a 4-connected group of non-free cells that
   does not touch the map edge nor the wall around the floor, of at most
   ``furniture_max_m2``: furniture, pillars, specks) is filled, so furniture never splits a
   room nor makes a narrow passage the methods could take for a door. Islands are given
   back at the end: a room's floor area counts free cells only.
2. **Seeds** (room cores), on the Euclidean distance transform D of that filled free space
   (D > t is the free space eroded by a disc of radius t):

   * ``morphological``: the free space is eroded step by step (one cell of radius a step)
     up to a radius just over ``door_width_m / 2``: a door (any passage at most that
     wide) closes and the regions it joined separate. Every region that vanishes during
     the erosion is kept as a seed as it was just before it vanished (a narrow room or a
     closet keeps its own seed); what is left at the last step are the other seeds.
   * ``distance``: ipa's distance-transform method: the threshold t is chosen that gives
     the most regions of D > t of at least ``min_room_area_m2 / 4``; those regions are the
     seeds (no door width needed; on floors with wide doorways it finds them too), grown
     back level by level of D (:func:`_grow_by_levels`) so that a corridor gone at that
     threshold is still flooded from its own seed, not from the rooms' behind their doors.
   * ``voronoi``: ipa's Voronoi method: the generalized Voronoi graph of the free space
     (cells whose nearest wall points lie far apart on two sides); its *critical points*
     (the narrowest of its cells between opposite walls within :data:`VORONOI_WINDOW_PX`,
     at most ``door_width_m / 2`` from the walls, their two nearest wall points at least
     :data:`VORONOI_MIN_ANGLE_DEG` apart as seen from them) are doors, cut along the
     *critical line* joining those two wall points; the regions between the cuts are the
     seeds.

3. **Growing back** (wavefront, :func:`_grow`): the seeds spread over the filled free space
   one ring of cells a step (fronts from seeds eroded alike meet in the door; ``distance``
   grows level by level of D, a marker watershed), then
   **slivers**: a piece of a room cut off from its seed, or a room under
   ``min_room_area_m2`` of floor, never stays a room of its own; it is merged into the
   neighbour it shares the longest edge with (reported in :attr:`Segmentation.merged`);
   free cells no seed reached become rooms of their own when large enough.
4. **Rooms**: labelled ``room_01``, ``room_02``, ... in a deterministic order (from the top
   left of the map image), each an exact pixel-edge polygon in map metres (furniture
   inside it; islands larger than ``furniture_max_m2`` stay holes), its floor area, its
   centroid and a label point well inside it. :attr:`Segmentation.doors` lists each
   pair of touching rooms and the width of their shared edge.

The rooms file (``rooms.geojson``)
----------------------------------
A GeoJSON FeatureCollection in map metres, one Feature per room::

    {"type": "FeatureCollection", "features": [
      {"type": "Feature",
       "properties": {"label": "room_01", "area_m2": 23.41, "method": "morphological"},
       "geometry": {"type": "Polygon", "coordinates": [[[x, y], ...]]}}, ...]}

Only ``label`` (a non-empty string) and the geometry (Polygon or MultiPolygon) are read;
``area_m2`` (the polygon's area), ``floor_area_m2`` (its free cells), ``method`` and the
collection's ``uvc_rooms`` (the map, method and parameters that made it) are information. It is meant to be edited
by hand: to **merge** two rooms give them the same label (or union their polygons into
one Feature); to **split** a room draw two Features with their own labels and geometry;
to drop a room delete its Feature. Rooms must not overlap. A room polygon is used as a
*zone*: the room planned is the map's free cells inside it (:func:`room_for_seed`,
``--rooms FILE --seed X,Y``; :func:`room_by_label`, ``--rooms FILE --room LABEL``, how a
floor is planned room by room: ``RoomSpec(source=FLOOR, rooms=FILE, room_label=...)``),
so a polygon may run into the walls around it; a room in several parts is planned on its
largest free part (or the part holding the seed).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import shapely
from numpy.typing import NDArray
from scipy import ndimage
from shapely import affinity
from shapely.geometry import mapping
from shapely.geometry.base import BaseGeometry

from planning.errors import InputError, RoomError, ZoneError
from planning.maps.extract import Room, close_free, extract_room
from planning.maps.loader import geojson_polygons, read_json
from planning.maps.occupancy import OccupancyGrid
from planning.maps.outline import mask_polygons

log = logging.getLogger(__name__)

METHODS = ("morphological", "distance", "voronoi")
#: A Voronoi door: the angle at its critical point between its two nearest wall points ...
VORONOI_MIN_ANGLE_DEG = 150.0
#: ... and the half side (cells) of the window it is the narrowest point of the graph in
VORONOI_WINDOW_PX = 12
#: Room polygons of a rooms file may overlap by this much (m^2) before it is refused.
OVERLAP_TOLERANCE_M2 = 1e-6


@dataclass(frozen=True)
class SegmentedRoom:
    """One room of a segmentation, in map metres."""

    label: str
    polygon: shapely.Polygon  #: its cells (furniture inside it included)
    floor_area_m2: float  #: its free cells
    centroid_xy: tuple[float, float]
    label_xy: tuple[float, float]  #: the point of the room farthest from its walls

    @property
    def area_m2(self) -> float:
        return float(self.polygon.area)


@dataclass(frozen=True)
class Door:
    """Two touching rooms and their shared edge (the cut between them)."""

    rooms: tuple[str, str]
    width_m: float
    xy: tuple[float, float]  #: the middle of the shared edge's cells


@dataclass(frozen=True)
class Merge:
    """A sliver merged into a room: a room too small, or a piece cut off from its room
    (``into`` empty: a piece with no room next to it, dropped)."""

    area_m2: float  #: its free cells
    into: str
    xy: tuple[float, float]
    reason: str


@dataclass(frozen=True, eq=False)
class Segmentation:
    rooms: list[SegmentedRoom]
    doors: list[Door]
    merged: list[Merge]
    method: str
    #: image-order label of every cell: 0 none, i + 1 for ``rooms[i]`` (filled free space)
    labels: NDArray[np.int32] = field(repr=False)
    #: the filled free space segmented (closed free cells and the islands filled)
    free_filled: NDArray[np.bool_] = field(repr=False)
    islands_filled: int = 0
    seeds: int = 0
    threshold_m: float = 0.0  #: the erosion radius where the seeds were taken
    parameters: dict[str, float] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    def room(self, label: str) -> SegmentedRoom:
        for r in self.rooms:
            if r.label == label:
                return r
        raise KeyError(label)


@dataclass(frozen=True)
class RoomZone:
    """A room of a rooms file: its label and geometry (map metres)."""

    label: str
    geometry: shapely.Polygon | shapely.MultiPolygon

    @property
    def area_m2(self) -> float:
        return float(self.geometry.area)


# -- segmentation -----------------------------------------------------------------------


def segment_rooms(
    grid: OccupancyGrid,
    *,
    method: str = "morphological",
    door_width_m: float = 1.2,
    min_room_area_m2: float = 1.0,
    furniture_max_m2: float = 4.0,
    closing_radius_m: float = 0.1,
) -> Segmentation:
    """The rooms of ``grid``'s free space (module docstring). Deterministic."""
    source = str(grid.source) if grid.source is not None else None
    _check(method, door_width_m, min_room_area_m2, furniture_max_m2, closing_radius_m)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    res = grid.resolution_m
    cell_m2 = grid.cell_area_m2
    free = close_free(grid, closing_radius_m)
    if not free.any():
        raise ZoneError("the map has no free cell (after closing)", file=source)
    filled, n_islands = _fill_islands(free, math.floor(furniture_max_m2 / cell_m2))
    # work on the free cells' bounding box and a margin of 2 non-free cells
    rows, cols = np.nonzero(filled)
    r0, r1 = max(0, int(rows.min()) - 2), min(grid.height, int(rows.max()) + 3)
    c0, c1 = max(0, int(cols.min()) - 2), min(grid.width, int(cols.max()) + 3)
    window = np.pad(filled[r0:r1, c0:c1], 1)
    dist = cast(NDArray[np.float32], cv2.distanceTransform(window.view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE))
    timings["free_s"] = time.perf_counter() - t0
    min_cells = min_room_area_m2 / cell_m2
    if method == "morphological":
        radius_px = door_width_m / (2 * res) + 1.0
        seeds, n_seeds = _morphological_seeds(dist, radius_px)
        threshold_px = radius_px
    elif method == "distance":
        seeds, n_seeds, threshold_px = _distance_seeds(dist, max(1.0, min_cells / 4))
    else:
        seeds, n_seeds = _voronoi_seeds(window, dist, door_width_m / (2 * res) + 0.5)
        threshold_px = 0.0
    timings["seeds_s"] = time.perf_counter() - t0 - sum(timings.values())
    if n_seeds == 0:
        raise ZoneError(
            f"no room core is left: every free area is narrower than about {door_width_m:g} m "
            "(the door width); use a smaller door width",
            file=source, field="door_width_m", value=door_width_m,
        ) if method == "morphological" else ZoneError(
            f"no free area holds a room core of {min_room_area_m2 / 4:g} m^2", file=source,
            field="min_room_area_m2", value=min_room_area_m2,
        )
    grown = _grow_by_levels(seeds, dist, window, threshold_px) if method == "distance" else _grow(seeds, window)
    labels_win, merged_cells = _clean(grown, window, free[r0:r1, c0:c1], min_cells)
    timings["grow_s"] = time.perf_counter() - t0 - sum(timings.values())
    labels = np.zeros(grid.shape, dtype=np.int32)
    labels[r0:r1, c0:c1] = labels_win[1:-1, 1:-1]
    labels = _renumber(labels)
    rooms = _rooms(grid, labels, free)
    if not rooms:
        raise ZoneError(f"no free area of at least {min_room_area_m2:g} m^2 (the minimum room area)", file=source,
                        field="min_room_area_m2", value=min_room_area_m2)
    names = [r.label for r in rooms]
    merged = [
        Merge(area_m2=cells * cell_m2, into=names[into - 1] if into else "",
              xy=_cell_xy(grid, r0 + row - 1, c0 + col - 1), reason=reason)
        for cells, into, row, col, reason in _map_merges(merged_cells, labels_win, labels, r0, c0)
    ]
    doors = _doors(grid, labels, names)
    timings["rooms_s"] = time.perf_counter() - t0 - sum(timings.values())
    for m in merged:
        log.info("sliver of %.3f m^2 at (%.2f, %.2f) merged into %s (%s)", m.area_m2, *m.xy, m.into or "-", m.reason)
    return Segmentation(
        rooms=rooms,
        doors=doors,
        merged=merged,
        method=method,
        labels=labels,
        free_filled=filled,
        islands_filled=n_islands,
        seeds=n_seeds,
        threshold_m=threshold_px * res,
        parameters={
            "door_width_m": door_width_m,
            "min_room_area_m2": min_room_area_m2,
            "furniture_max_m2": furniture_max_m2,
            "closing_radius_m": closing_radius_m,
        },
        timings_s=timings,
    )


def _check(method: str, door_width_m: float, min_room_area_m2: float, furniture_max_m2: float,
           closing_radius_m: float) -> None:
    if method not in METHODS:
        raise InputError(f"must be one of {', '.join(METHODS)}", field="method", value=method)
    for name, value in (("door_width_m", door_width_m), ("min_room_area_m2", min_room_area_m2)):
        if not (math.isfinite(value) and value > 0):
            raise InputError("must be a positive number", field=name, value=value)
    for name, value in (("furniture_max_m2", furniture_max_m2), ("closing_radius_m", closing_radius_m)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError("must be a number >= 0", field=name, value=value)


def _fill_islands(free: NDArray[np.bool_], max_cells: int) -> tuple[NDArray[np.bool_], int]:
    """``free`` with every island of at most ``max_cells`` non-free cells made free.

    An island is a 4-connected group of non-free cells that does not touch the map edge
    (the walls around a floor touch the unknown outside, which touches the edge)."""
    nonfree = np.pad(~free, 1, constant_values=True)
    n, lab_mat, stats, _ = cv2.connectedComponentsWithStats(nonfree.view(np.uint8), connectivity=4,
                                                            ltype=cv2.CV_32S)
    lab = cast(NDArray[np.int32], lab_mat)  # ltype=CV_32S
    if n <= 2:
        return free.copy(), 0
    areas = stats[:, cv2.CC_STAT_AREA].astype(np.int64)
    areas[0] = -1
    outside = int(lab[0, 0])  # the padding: the map edge and all that touches it
    island = (areas <= max_cells) & (areas > 0)
    island[outside] = False
    filled = free | island[lab[1:-1, 1:-1]]
    return filled, int(island.sum())


def _morphological_seeds(dist: NDArray[np.float32], radius_px: float) -> tuple[NDArray[np.int32], int]:
    """Erosion step by step up to ``radius_px``: regions vanishing on the way are seeds as
    they were one step before; the regions of the last step are the others."""
    seeds = np.zeros(dist.shape, dtype=np.int32)
    count = 0
    steps = np.arange(1.0, radius_px, 1.0).tolist() + [radius_px]
    for i, t in enumerate(steps):
        n, lab = cv2.connectedComponents((dist > t).view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        if n <= 1:
            break
        last = i == len(steps) - 1
        if last:
            keep = np.ones(n, dtype=bool)
        else:  # nothing of it is left at the next step
            keep = np.bincount(lab[dist > steps[i + 1]], minlength=n) == 0
        keep[0] = False
        if not keep.any():
            continue
        ids = np.zeros(n, dtype=np.int32)
        ids[keep] = count + 1 + np.arange(int(keep.sum()), dtype=np.int32)
        new = ids[lab]
        seeds = np.where(new > 0, new, seeds)
        count += int(keep.sum())
    return seeds, count


def _distance_seeds(dist: NDArray[np.float32], min_cells: float) -> tuple[NDArray[np.int32], int, float]:
    """ipa's distance method: the threshold with the most regions of at least
    ``min_cells`` (the lowest of equals); its regions are the seeds."""
    best: tuple[int, float] = (0, 1.0)
    top = float(dist.max())
    for t in np.arange(1.0, top, 1.0):
        n, _, stats, _ = cv2.connectedComponentsWithStats((dist > t).view(np.uint8), connectivity=4,
                                                         ltype=cv2.CV_32S)
        count = int((stats[1:, cv2.CC_STAT_AREA] >= min_cells).sum())
        if count > best[0]:
            best = (count, float(t))
    if best[0] == 0:
        return np.zeros(dist.shape, dtype=np.int32), 0, 0.0
    t = best[1]
    n, lab_mat, stats, _ = cv2.connectedComponentsWithStats((dist > t).view(np.uint8), connectivity=4,
                                                            ltype=cv2.CV_32S)
    lab = cast(NDArray[np.int32], lab_mat)  # ltype=CV_32S
    keep = stats[:, cv2.CC_STAT_AREA] >= min_cells
    keep[0] = False
    ids = np.zeros(n, dtype=np.int32)
    ids[keep] = 1 + np.arange(int(keep.sum()), dtype=np.int32)
    return ids[lab], int(keep.sum()), t


def _voronoi_seeds(
    free: NDArray[np.bool_], dist: NDArray[np.float32], half_door_px: float
) -> tuple[NDArray[np.int32], int]:
    """ipa's Voronoi method: the free space cut at its *critical points*, the points of its
    generalized Voronoi graph (cells whose nearest wall points lie far apart on two sides)
    that are the narrowest within a door width among its cells between opposite walls
    (branches into corners left out), at most ``half_door_px`` from
    the walls, with their two nearest wall points on opposite sides (at least
    :data:`VORONOI_MIN_ANGLE_DEG` apart); the cut (a *critical line*) joins those two wall
    points. The free regions between the cuts are the seeds (cut cells join a neighbour
    when grown)."""
    _, feat = ndimage.distance_transform_edt(free, return_indices=True)
    fr, fc = feat[0].astype(np.float32), feat[1].astype(np.float32)
    h, w = free.shape
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    best_sep = np.zeros((h, w), dtype=np.float32)
    other_r, other_c = fr.copy(), fc.copy()
    for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        qr = np.roll(fr, (-dr, -dc), axis=(0, 1))
        qc = np.roll(fc, (-dr, -dc), axis=(0, 1))
        q_free = np.roll(free, (-dr, -dc), axis=(0, 1))
        sep = np.hypot(fr - qr, fc - qc) * (free & q_free)
        better = sep > best_sep
        best_sep = np.where(better, sep, best_sep)
        other_r, other_c = np.where(better, qr, other_r), np.where(better, qc, other_c)
    gvd = free & (best_sep >= np.maximum(2.0, dist))
    # the two nearest wall points on opposite sides of the cell
    ar, ac = fr - rows, fc - cols
    br, bc = other_r - rows, other_c - cols
    cos = (ar * br + ac * bc) / np.maximum(np.hypot(ar, ac) * np.hypot(br, bc), 1e-6)
    opposite = cos <= math.cos(math.radians(VORONOI_MIN_ANGLE_DEG))
    # narrowest among the graph's cells between opposite walls (not the branches into corners)
    on_graph = np.where(gvd & opposite, dist, np.float32(np.inf))
    k = 2 * int(math.ceil(min(half_door_px, VORONOI_WINDOW_PX))) + 1
    lowest = ndimage.minimum_filter(on_graph, size=k, mode="constant", cval=np.inf)
    critical = (dist <= half_door_px) & (dist >= 1.0) & (on_graph <= lowest)
    # one critical point per touching group: the narrowest (then the first)
    n, groups = cv2.connectedComponents(critical.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    cuts = np.zeros((h, w), dtype=np.uint8)
    if n > 1:
        cr, cc = np.nonzero(critical)
        g = groups[cr, cc]
        order = np.lexsort((cc, cr, dist[cr, cc], g))
        first = order[np.unique(g[order], return_index=True)[1]]
        for i in first.tolist():
            r, c = int(cr[i]), int(cc[i])
            p1 = (int(fc[r, c]), int(fr[r, c]))
            p2 = (int(other_c[r, c]), int(other_r[r, c]))
            cv2.line(cuts, p1, p2, 1, 1, cv2.LINE_8)
    parts = free & (cuts == 0)
    count, seeds = cv2.connectedComponents(parts.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    return cast(NDArray[np.int32], seeds), int(count - 1)


#: the 4-neighbourhood
_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=np.uint8)


def _grow(seeds: NDArray[np.int32], free: NDArray[np.bool_]) -> NDArray[np.int32]:
    """Every free cell labelled by a wavefront from the seeds: one ring of 4-neighbours a
    step, a cell reached by two fronts at once taking the larger label (deterministic);
    fronts from seeds eroded alike meet halfway through a door. Free cells of a part of
    the floor no seed lies in, and non-free cells, are 0."""
    if int(seeds.max()) > np.iinfo(np.uint16).max:
        raise InputError("too many room seeds (more than 65535)", field="seeds", value=int(seeds.max()))
    labels = np.where(free, seeds, 0).astype(np.uint16)
    todo = free & (labels == 0)
    while todo.any():
        spread = cast(NDArray[np.uint16], cv2.dilate(labels, _CROSS))
        reached = todo & (spread > 0)
        if not reached.any():
            break  # the rest lies in parts of the floor no seed is in
        labels[reached] = spread[reached]
        todo &= ~reached
    return labels.astype(np.int32)


def _grow_by_levels(seeds: NDArray[np.int32], dist: NDArray[np.float32], free: NDArray[np.bool_],
                    top_px: float) -> NDArray[np.int32]:
    """A flooding from the seeds by levels of the distance to the walls: from ``top_px``
    down one cell at a time, the wavefront of :func:`_grow` runs in the cells farther from
    the walls than the level, so a seed claims its part of the floor down to where it
    narrows before seeds behind a narrower door do (a marker watershed on -distance).

    At each level the new cells are grouped (4-connected): a group next to one room only
    is that room's at once; only groups next to several run the wavefront (the result is
    the wavefront's)."""
    if int(seeds.max()) > np.iinfo(np.uint16).max:
        raise InputError("too many room seeds (more than 65535)", field="seeds", value=int(seeds.max()))
    labels = np.where(free, seeds, 0).astype(np.uint16)
    big = np.uint16(np.iinfo(np.uint16).max)
    for level in np.arange(math.floor(top_px), -1.0, -1.0).tolist():
        todo = free & (dist > level) & (labels == 0)
        if not todo.any():
            continue
        n, groups = cv2.connectedComponents(todo.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        hi = cast(NDArray[np.uint16], cv2.dilate(labels, _CROSS))
        lo = cast(NDArray[np.uint16], cv2.erode(np.where(labels > 0, labels, big).astype(np.uint16), _CROSS))
        edge = todo & (hi > 0)
        g = groups[edge]
        most = np.zeros(n, dtype=np.int64)
        least = np.full(n, int(big), dtype=np.int64)
        np.maximum.at(most, g, hi[edge].astype(np.int64))
        np.minimum.at(least, g, lo[edge].astype(np.int64))
        single = (most > 0) & (most == least)
        single[0] = False
        take = todo & single[groups]
        labels[take] = most[groups[take]].astype(np.uint16)
        several = (most > 0) & (most != least)
        several[0] = False
        if several.any():
            rest = todo & several[groups]
            rows, cols = np.nonzero(rest)
            sl = (slice(max(0, int(rows.min()) - 1), int(rows.max()) + 2),
                  slice(max(0, int(cols.min()) - 1), int(cols.max()) + 2))
            window = labels[sl]
            window[...] = _grow(window.astype(np.int32), window.astype(bool) | rest[sl]).astype(np.uint16)
    return labels.astype(np.int32)


def _adjacency(labels: NDArray[np.int32]) -> NDArray[np.int64]:
    """Rows ``(a, b, count)``: 4-adjacent cell pairs with labels a != b, both > 0 (a < b)."""
    pairs = [
        np.stack([labels[:, :-1].ravel(), labels[:, 1:].ravel()]),
        np.stack([labels[:-1, :].ravel(), labels[1:, :].ravel()]),
    ]
    p = np.concatenate(pairs, axis=1).astype(np.int64)
    p = p[:, (p[0] != p[1]) & (p[0] > 0) & (p[1] > 0)]
    if p.shape[1] == 0:
        return np.zeros((0, 3), dtype=np.int64)
    p.sort(axis=0)
    uniq, counts = np.unique(p, axis=1, return_counts=True)
    return np.column_stack([uniq.T, counts])


def _pieces(grown: NDArray[np.int32], filled: NDArray[np.bool_]) -> tuple[NDArray[np.int32], list[int], list[str]]:
    """Every label split into its 4-connected pieces (each label's bounding box only);
    the largest piece of a label is its room (``owner``), the others are cut off. Free
    cells no seed reached (label 0) are pieces owned by no room."""
    pieces = np.zeros(grown.shape, dtype=np.int32)
    owner: list[int] = [0]
    reasons: list[str] = [""]
    base = 0
    unreached = filled & (grown == 0)
    boxes: list[tuple[int, tuple[slice, ...] | None]] = [(0, (slice(None), slice(None)) if unreached.any() else None)]
    boxes += list(enumerate(ndimage.find_objects(grown), start=1))
    for lab, sl in boxes:
        if sl is None:
            continue
        mask = (grown[sl] == lab) & filled[sl]
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
        if n <= 1:
            continue
        pieces[sl][mask] = comp[mask] + base
        main = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])) if lab > 0 else -1
        for k in range(1, n):
            owner.append(lab if k == main else 0)
            reasons.append("" if k == main else ("reached by no room" if lab == 0 else "cut off from its room"))
        base += n - 1
    return pieces, owner, reasons


def _clean(
    grown: NDArray[np.int32], filled: NDArray[np.bool_], free: NDArray[np.bool_], min_cells: float
) -> tuple[NDArray[np.int32], list[tuple[int, int, int, int, str]]]:
    """Each room one 4-connected piece of at least ``min_cells`` free cells: pieces cut off
    from their room and rooms too small are merged into the neighbour sharing the longest
    edge, smallest first; free cells no seed reached are a room when large enough, else
    merged too. A piece with no neighbour to merge into is dropped (into label 0).
    Returns the labels (of the pieces kept) and the merges ``(cells, into, row, col,
    reason)``, ``into`` a kept piece or 0 for a dropped one."""
    pieces, owner, reasons = _pieces(grown, filled)
    n_pieces = len(owner) - 1
    free_pad = np.pad(free, 1)
    floor = np.bincount(pieces[free_pad], minlength=n_pieces + 1).astype(np.int64)
    size = np.bincount(pieces.ravel(), minlength=n_pieces + 1).astype(np.int64)
    own = np.array(owner) > 0
    unreached = np.array([r == "reached by no room" for r in reasons])
    is_room = (own | unreached) & (floor >= min_cells)
    is_room[0] = False
    for i in np.nonzero(own & ~is_room)[0].tolist():
        reasons[i] = "under the minimum room area"
    parent = np.arange(n_pieces + 1)
    adj = _adjacency(pieces)
    boxes = ndimage.find_objects(pieces)
    merges: list[tuple[int, int, int, int, str]] = []
    # merge non-rooms, smallest first, into the neighbour (as merged so far) sharing most edge
    for i in sorted(np.nonzero(~is_room)[0][1:].tolist(), key=lambda j: (int(size[j]), j)):
        rows = adj[(adj[:, 0] == i) | (adj[:, 1] == i)]
        other = np.where(rows[:, 0] == i, rows[:, 1], rows[:, 0])
        roots = np.array([_find(parent, int(o)) for o in other.tolist()], dtype=np.int64)
        valid = roots != i
        sl = boxes[i - 1]
        assert sl is not None  # every piece has cells
        cells = np.argwhere(pieces[sl] == i)
        mid = cells[len(cells) // 2] + np.array([sl[0].start, sl[1].start])
        if not valid.any():
            merges.append((int(floor[i]), 0, int(mid[0]), int(mid[1]), "no room next to it"))
            continue
        totals = np.bincount(roots[valid], weights=rows[valid, 2], minlength=n_pieces + 1)
        target = int(np.argmax(totals))  # the lowest of equals
        parent[i] = target
        merges.append((int(floor[i]), target, int(mid[0]), int(mid[1]), reasons[i]))
    roots_all = np.array([0] + [_find(parent, j) for j in range(1, n_pieces + 1)], dtype=np.int64)
    kept = np.where(is_room[roots_all], roots_all, 0)
    out = kept[pieces].astype(np.int32)
    lonely = "joined a piece with no room next to it"
    resolved = [(c, int(kept[t]) if t else 0, r, col, why if kept[t] or not t else lonely)
                for c, t, r, col, why in merges]
    return out, resolved


def _find(parent: NDArray[np.int64], j: int) -> int:
    while parent[j] != j:
        j = int(parent[j])
    return j


def _renumber(labels: NDArray[np.int32]) -> NDArray[np.int32]:
    """Labels 1..n in the order of each room's first cell in the image (row by row)."""
    flat = labels.ravel()
    ids, first = np.unique(flat, return_index=True)
    keep = ids > 0
    ids, first = ids[keep], first[keep]
    order = ids[np.argsort(first, kind="stable")]
    lut = np.zeros(int(flat.max()) + 1, dtype=np.int32)
    lut[order] = 1 + np.arange(len(order), dtype=np.int32)
    return lut[labels]


def _map_merges(
    merges: list[tuple[int, int, int, int, str]], window_labels: NDArray[np.int32], labels: NDArray[np.int32],
    r0: int, c0: int,
) -> list[tuple[int, int, int, int, str]]:
    """The merges with the window's piece ids turned into the final room numbers (0: dropped)."""
    if not merges:
        return []
    inner = window_labels[1:-1, 1:-1]
    ids, first = np.unique(inner.ravel(), return_index=True)
    rows, cols = np.unravel_index(first, inner.shape)
    final = {int(i): int(labels[r0 + r, c0 + c]) for i, r, c in zip(ids.tolist(), rows.tolist(), cols.tolist(),
                                                                   strict=True)}
    return [(cells, final.get(into, 0) if into else 0, row, col, why) for cells, into, row, col, why in merges]


def _cell_xy(grid: OccupancyGrid, row: int, col: int) -> tuple[float, float]:
    x, y = grid.cell_to_world(row, col)
    return float(x), float(y)


def room_label_name(index: int, count: int) -> str:
    return f"room_{index + 1:0{max(2, len(str(count)))}d}"


def _rooms(grid: OccupancyGrid, labels: NDArray[np.int32], free: NDArray[np.bool_]) -> list[SegmentedRoom]:
    n = int(labels.max())
    affine = grid.pixel_to_world_affine()
    floor = np.bincount(labels[free], minlength=n + 1)
    objects = ndimage.find_objects(labels)
    out: list[SegmentedRoom] = []
    for i in range(1, n + 1):
        sl = objects[i - 1]
        assert sl is not None  # renumbered: every label 1..n has cells
        mask = labels[sl] == i
        polys = mask_polygons(mask, (sl[1].start, sl[0].start))
        poly_px = max(polys.geoms, key=lambda p: p.area)  # one piece (cleaned), kept safe
        polygon = affinity.affine_transform(poly_px, affine)
        inner = cv2.distanceTransform(np.pad(mask, 1).view(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        pr, pc = np.unravel_index(int(np.argmax(inner)), inner.shape)
        c = polygon.centroid
        out.append(SegmentedRoom(
            label=room_label_name(i - 1, n),
            polygon=polygon,
            floor_area_m2=float(floor[i]) * grid.cell_area_m2,
            centroid_xy=(float(c.x), float(c.y)),
            label_xy=_cell_xy(grid, sl[0].start + int(pr), sl[1].start + int(pc)),
        ))
    return out


def _doors(grid: OccupancyGrid, labels: NDArray[np.int32], names: list[str]) -> list[Door]:
    """Each pair of touching rooms, the width of their cut (the longer side of the box
    around the cells of one next to the other: a staircase cut is not longer) and its
    middle."""
    adj = _adjacency(labels)
    boxes = ndimage.find_objects(labels)
    doors: list[Door] = []
    for a, b, _ in adj.tolist():
        sa, sb = boxes[a - 1], boxes[b - 1]
        assert sa is not None and sb is not None
        r0 = max(0, max(sa[0].start, sb[0].start) - 1)
        r1 = min(labels.shape[0], min(sa[0].stop, sb[0].stop) + 1)
        c0 = max(0, max(sa[1].start, sb[1].start) - 1)
        c1 = min(labels.shape[1], min(sa[1].stop, sb[1].stop) + 1)
        win = labels[r0:r1, c0:c1]
        near_b = cv2.dilate((win == b).view(np.uint8), _CROSS).astype(bool)
        rows, cols = np.nonzero((win == a) & near_b)
        doors.append(Door(
            rooms=(names[a - 1], names[b - 1]),
            width_m=float(max(np.ptp(rows), np.ptp(cols)) + 1) * grid.resolution_m,
            xy=_cell_xy(grid, r0 + int(np.median(rows)), c0 + int(np.median(cols))),
        ))
    return doors


# -- the rooms file ---------------------------------------------------------------------


def rooms_feature_collection(seg: Segmentation, *, map_source: str | None = None) -> dict[str, Any]:
    """The segmentation as a rooms file (module docstring); ``uvc_rooms`` (a foreign member,
    information only) says which map, method and parameters made it."""
    features = [
        {
            "type": "Feature",
            "properties": {
                "label": r.label,
                "area_m2": round(r.area_m2, 4),
                "floor_area_m2": round(r.floor_area_m2, 4),
                "method": seg.method,
            },
            "geometry": mapping(r.polygon),
        }
        for r in seg.rooms
    ]
    made = {"map": map_source, "method": seg.method, "parameters": dict(seg.parameters)}
    return {"type": "FeatureCollection", "uvc_rooms": made, "features": features}


def write_rooms_geojson(path: str | Path, seg: Segmentation, *, map_source: str | None = None) -> None:
    out = Path(path)
    try:
        out.write_text(json.dumps(rooms_feature_collection(seg, map_source=map_source)) + "\n", encoding="utf-8")
    except OSError as err:
        raise InputError(f"cannot write: {err.strerror}", file=out) from err


def load_rooms_geojson(path: str | Path) -> list[RoomZone]:
    """The rooms of a rooms file, Features of one label merged (union), in file order.

    Raises :class:`RoomError` (one line: file, field, value) for anything else than a
    FeatureCollection of labelled valid polygons that do not overlap."""
    file = Path(path)
    doc = read_json(file)
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        kind = doc.get("type") if isinstance(doc, dict) else type(doc).__name__
        raise RoomError("a rooms file must be a GeoJSON FeatureCollection", file=file, field="type", value=kind)
    features = doc.get("features")
    if not isinstance(features, list) or not features:
        raise RoomError("must be a non-empty list of rooms", file=file, field="features", value=features)
    parts: dict[str, list[BaseGeometry]] = {}
    for i, feature in enumerate(features):
        where = f"features[{i}]"
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise RoomError("not a GeoJSON Feature", file=file, field=where)
        props = feature.get("properties")
        label = props.get("label") if isinstance(props, dict) else None
        if not isinstance(label, str) or not label.strip():
            raise RoomError("every room needs a label (a non-empty string)", file=file,
                            field=f"{where}.properties.label", value=label)
        parts.setdefault(label.strip(), []).append(_feature_geometry(feature.get("geometry"), file, where))
    zones: list[RoomZone] = []
    for label, geoms in parts.items():
        geom = shapely.union_all(geoms) if len(geoms) > 1 else geoms[0]
        geom = shapely.make_valid(geom) if not geom.is_valid else geom
        polys = [p for p in shapely.get_parts(geom) if isinstance(p, shapely.Polygon) and p.area > 0]
        union: shapely.Polygon | shapely.MultiPolygon = polys[0] if len(polys) == 1 else shapely.MultiPolygon(polys)
        zones.append(RoomZone(label=label, geometry=union))
    _check_overlaps(zones, file)
    return zones


def _feature_geometry(geom: Any, file: Path, where: str) -> shapely.Polygon | shapely.MultiPolygon:
    parts = geojson_polygons(geom, file, f"{where}.geometry")
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)


def _check_overlaps(zones: Sequence[RoomZone], file: Path) -> None:
    geoms = np.array([z.geometry for z in zones], dtype=object)
    tree = shapely.STRtree(geoms)
    a, b = tree.query(geoms, predicate="intersects")
    pick = a < b
    for i, j in zip(a[pick].tolist(), b[pick].tolist(), strict=True):
        overlap = float(shapely.intersection(geoms[i], geoms[j]).area)
        if overlap > OVERLAP_TOLERANCE_M2:
            raise RoomError(
                f"rooms {zones[i].label!r} and {zones[j].label!r} overlap by {overlap:.3f} m^2; "
                "give them one label to merge them, or cut one",
                file=file, field="features",
            )


def zones_of(seg: Segmentation) -> list[RoomZone]:
    return [RoomZone(label=r.label, geometry=r.polygon) for r in seg.rooms]


def room_zones(grid: OccupancyGrid, rooms: str | Path, closing_radius_m: float = 0.1) -> tuple[list[RoomZone], str]:
    """The rooms of ``--rooms``: a rooms file, or ``"auto"`` (``grid`` segmented now with
    the defaults of :func:`segment_rooms`); and how to name where they came from."""
    if str(rooms) == "auto":
        seg = segment_rooms(grid, closing_radius_m=closing_radius_m)
        return zones_of(seg), f"the automatic segmentation ({seg.method}, {len(seg.rooms)} rooms)"
    return load_rooms_geojson(rooms), str(rooms)


def room_for_seed(
    grid: OccupancyGrid,
    seed_xy: tuple[float, float],
    zones: Sequence[RoomZone],
    *,
    rooms_source: str,
    **extract_kwargs: Any,
) -> Room:
    """The room holding ``seed_xy``: the map's free cells inside that room's polygon
    (:func:`planning.maps.extract.extract_room` with the polygon as its zone; of a room
    in several parts, the part holding the seed). :attr:`Room.selection` names the room
    and where it came from."""
    point = shapely.Point(seed_xy)
    hits = [z for z in zones if z.geometry.covers(point)]
    if not hits:
        near = min(zones, key=lambda z: z.geometry.distance(point))
        raise ZoneError(
            f"no room of {rooms_source} holds the seed (nearest: {near.label}, "
            f"{near.geometry.distance(point):.2f} m away)",
            field="seed", value=seed_xy,
        )
    zone = hits[0]
    geom = zone.geometry
    part = [p for p in geom.geoms if p.covers(point)][0] if isinstance(geom, shapely.MultiPolygon) else geom
    room = extract_room(grid, zone=part, zone_file=rooms_source, **extract_kwargs)
    why = f"holding the seed ({seed_xy[0]:g}, {seed_xy[1]:g})"
    return replace(_name_room(room, zone, rooms_source, why), seed_xy=(float(seed_xy[0]), float(seed_xy[1])))


def room_by_label(
    grid: OccupancyGrid, label: str, zones: Sequence[RoomZone], *, rooms_source: str, **extract_kwargs: Any
) -> Room:
    """The room labelled ``label``: the map's free cells inside its polygon (the largest
    free part of it). How a floor's rooms are planned one by one from a rooms file."""
    for zone in zones:
        if zone.label == label:
            room = extract_room(grid, zone=zone.geometry, zone_file=rooms_source, **extract_kwargs)
            return _name_room(room, zone, rooms_source, "by its label")
    known = ", ".join(z.label for z in zones[:12]) + (", ..." if len(zones) > 12 else "")
    raise ZoneError(f"no room of {rooms_source} has this label (it has {known})", field="room", value=label)


def _name_room(room: Room, zone: RoomZone, rooms_source: str, why: str) -> Room:
    rest = room.selection.removeprefix(f"zone {rooms_source}").strip()  # e.g. "(largest of 2 free parts ...)"
    selection = f"room {zone.label} of {rooms_source} ({zone.area_m2:.2f} m^2), {why}" + (
        f"; its free cells {rest}" if rest else ""
    )
    return replace(room, selection=selection)
