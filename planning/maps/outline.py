"""Exact outlines of cell masks: the pixel-edge rings of a mask (:func:`trace_rings`),
its polygons (:func:`mask_polygons`) and boundary (:func:`mask_boundary`), and the polygon
with holes of one 4-connected region (:func:`component_polygon`), in pixel-edge
coordinates.
"""

from __future__ import annotations

from typing import cast

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from planning.errors import GeometryError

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
