"""Irradiance blocks, vectorized over (stop, element) pairs: the LP's entries.

Guaranteed (pessimistic) values of room cells (:func:`cell_irradiance`) and wall pieces
(:func:`wall_irradiance`) from stops, robust to a position error; a cheap upper bound
of the cells' values for pricing (:func:`cell_irradiance_bound`); point values
(:func:`point_irradiance`); and the lower bound's optimistic values of stop cells
(:func:`region_irradiance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from planning.dose import cell_sight, grids, sight
from planning.dose.lamp import LampModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: (stop, element) pairs evaluated per vectorized block (bounds temporary memory).
PAIR_BLOCK = 300_000


def cell_irradiance(
    views: sight.ViewSet, vi: IntArray, cells: grids.RoomCells, cidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Guaranteed floor irradiance (W/m^2) of cells ``cidx`` from views ``vi``: (S, C).

    With ``position_error_m = delta = 0``: the irradiance at the cell's farthest point if
    the whole cell is visible and outside the shadow disc, else 0.

    With ``delta > 0`` the stop is the disc ``D`` of radius ``delta`` around the view's
    origin ``o`` (the robot dwells somewhere in it), and the value is a lower bound on the
    irradiance at every point ``q`` of the cell from every lamp position ``p`` of ``D``:

    * distance: ``|p - q| <= |o - q| + delta <= dmax + delta`` (``dmax`` the farthest
      corner from ``o``), and the floor irradiance (inverse square with the lamp height,
      cosine incidence) falls with the distance, so ``E(dmax + delta)`` is at most the
      irradiance of every pair;
    * shadow: ``|p - q| >= dmin - delta``; the pair is counted only if
      ``dmin >= shadow_radius + delta``, so no pair is in the robot's shadow;
    * sight: only if every point of ``D`` sees every point of the cell, else 0: ``views``
      must then be the stops' disc views (:func:`disc_sight.disc_views`, built for the same
      ``delta``), in which a cell is wholly visible exactly when the whole disc sees it.

    Each factor is bounded separately at its worst over ``D x C``, so the product is
    never above the true minimum over the pairs (the tests check it against dense
    sampling of disc and cell). ``delta = 0`` gives the point value exactly.
    """
    vi = np.asarray(vi, dtype=np.int64)
    cidx = np.asarray(cidx, dtype=np.int64)
    out = np.zeros((len(vi), len(cidx)))
    delta = _check_disc(views, position_error_m)
    rs = lamp.shadow_radius_m + delta
    full = cidx < cells.n_full
    fpos = np.flatnonzero(full)
    ppos = np.flatnonzero(~full)
    if fpos.size:
        fc = cidx[fpos]
        uniq, inv = np.unique(cells.full_corners[fc], return_inverse=True)
        inv = inv.reshape(-1, 4)
        lxy = cells.lattice_xy[uniq]
        centre = cells.centre_xy[fc]
        half = 0.5 * cells.spacing_m
        step = max(1, PAIR_BLOCK // (4 * max(len(uniq), len(fc))))
        for s0 in range(0, len(vi), step):
            vv = vi[s0 : s0 + step]
            ox = views.origin_xy[vv, 0][:, None]
            oy = views.origin_xy[vv, 1][:, None]
            bx = np.maximum(np.abs(ox - centre[None, :, 0]) - half, 0.0)
            by = np.maximum(np.abs(oy - centre[None, :, 1]) - half, 0.0)
            dmin = np.hypot(bx, by)
            ok, dmax = cell_sight.lattice_cells_visible(views, vv, lxy, inv)
            ok &= dmin >= rs
            si, ci = np.nonzero(ok)
            out[s0 + si, fpos[ci]] = lamp.floor_irradiance_w_m2(dmax[si, ci] + delta)
    if ppos.size:
        verts, nv = cells.vertices(cidx[ppos])
        _generic_cell_block(
            views, vi, verts, nv, cells.centre_xy[cidx[ppos]], lamp, out, ppos, _floor_far, delta=delta
        )
    return out


def cell_irradiance_bound(
    views: sight.ViewSet, vi: IntArray, cells: grids.RoomCells, cidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """An upper bound on :func:`cell_irradiance` (W/m^2), (S, C), without its whole-cell
    sight test, for pricing: column generation computes exact columns only for stops whose
    bounded reduced cost is negative.

    Zero unless the cell's inner point (``centre_xy``, inside the convex cell) is visible,
    leniently: a wholly visible cell has a visible inner point. Full squares: the exact
    value otherwise (farthest corner, shadow by the nearest point). Pieces: the irradiance
    at the inner point, if it is outside the shadow disc (the farthest point of a convex
    cell is no nearer than any of its points, and its nearest point no farther). With a
    position error ``delta`` the same bounds with ``delta`` added to the distance and to
    the shadow radius, as in :func:`cell_irradiance`, whose robust value they bound.
    """
    vi = np.asarray(vi, dtype=np.int64)
    cidx = np.asarray(cidx, dtype=np.int64)
    out = np.zeros((len(vi), len(cidx)))
    if len(vi) == 0 or len(cidx) == 0:
        return out
    delta = float(position_error_m)  # plain or disc views: what a disc sees, its centre sees
    rs = lamp.shadow_radius_m + delta
    piece = cidx >= cells.n_full
    inner = cells.centre_xy[cidx]
    half = np.where(piece, 0.0, 0.5 * cells.spacing_m)[None, :]
    step = max(1, PAIR_BLOCK // len(cidx))
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        ox = views.origin_xy[vv, 0][:, None]
        oy = views.origin_xy[vv, 1][:, None]
        ax = np.abs(inner[None, :, 0] - ox)
        ay = np.abs(inner[None, :, 1] - oy)
        dmin = np.hypot(np.maximum(ax - half, 0.0), np.maximum(ay - half, 0.0))
        dfar = np.hypot(ax + half, ay + half)
        seen = sight.points_visible(views, vv[:, None], inner[None, :, 0], inner[None, :, 1], strict=False)
        ok = seen & (dmin >= rs)
        out[s0 : s0 + len(vv)] = np.where(ok, lamp.floor_irradiance_w_m2(dfar + delta), 0.0)
    return out


def _check_disc(views: sight.ViewSet, position_error_m: float) -> float:
    """The position error, checked against what ``views`` were built for: sight from a
    disc needs the disc views (a plain view would claim sight the disc does not have)."""
    delta = float(position_error_m)
    if views.disc_radius_m != delta:
        raise ValueError(
            f"views were built for a disc of {views.disc_radius_m:g} m, not the position error {delta:g} m "
            "(use disc_sight.disc_views)"
        )
    return delta


def _floor_far(
    lamp: LampModel, ox: FloatArray, oy: FloatArray, far_xy: FloatArray, far_d: FloatArray, pos: IntArray, delta: float
) -> FloatArray:
    return lamp.floor_irradiance_w_m2(far_d + delta)


def _generic_cell_block(
    views: sight.ViewSet,
    vi: IntArray,
    verts: FloatArray,
    nv: IntArray,
    inner_xy: FloatArray,
    lamp: LampModel,
    out: FloatArray,
    cols: IntArray,
    value: Callable[..., FloatArray],
    *,
    delta: float = 0.0,
) -> None:
    """Fill ``out[:, cols]`` with ``value(...)`` for wholly visible, unshadowed pairs.

    ``inner_xy``: a point of each cell; a cell whose point is hidden is not wholly visible.
    With a position error ``delta``: unshadowed and wholly visible from the whole disc of
    radius ``delta`` (see :func:`cell_irradiance`); ``value`` gets ``delta`` to bound its
    distance and incidence.
    """
    n = len(nv)
    step = max(1, PAIR_BLOCK // max(1, n))
    k = verts.shape[1]
    rs = lamp.shadow_radius_m + delta
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        seen = sight.points_visible(views, vv[:, None], inner_xy[None, :, 0], inner_xy[None, :, 1]).ravel()
        pair = np.flatnonzero(seen)
        pv = vv[pair // n]
        pc = pair % n
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        # Shadow: cheap accept when the inner point is far enough, exact distance otherwise.
        d_in = np.hypot(inner_xy[pc, 0] - ox, inner_xy[pc, 1] - oy)
        rad = np.sqrt(((verts[pc] - inner_xy[pc][:, None, :]) ** 2).sum(axis=2).max(axis=1))
        near = d_in - rad < rs
        okd = ~near
        if np.any(near):
            nn = np.flatnonzero(near)
            dmin, _ = cell_sight.polygon_distances(ox[nn], oy[nn], verts[pc[nn]], nv[pc[nn]])
            okd[nn] = dmin >= rs
        cand = np.flatnonzero(okd)
        if cand.size == 0:
            continue
        vis = cell_sight.cells_visible(views, pv[cand], verts[pc[cand]], nv[pc[cand]])
        good = cand[vis]
        if good.size == 0:
            continue
        # farthest vertex of each pair
        rel = verts[pc[good]] - np.stack([ox[good], oy[good]], axis=1)[:, None, :]
        d2 = np.where(np.arange(k)[None, :] < nv[pc[good]][:, None], (rel * rel).sum(axis=2), -1.0)
        j = d2.argmax(axis=1)
        far_xy = verts[pc[good], j]
        val = value(lamp, ox[good], oy[good], far_xy, np.sqrt(d2[np.arange(len(good)), j]), pc[good], delta)
        out[s0 + pair[good] // n, cols[pc[good]]] = val


def wall_irradiance(
    views: sight.ViewSet, vi: IntArray, walls: grids.WallPieces, widx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Guaranteed irradiance of the lowest wall point over wall pieces ``widx``: (S, W).

    Along a straight piece the lamp's distance to the wall's plane is constant, so the
    irradiance is least at the farthest end; the whole piece must be visible. With a
    position error ``delta`` (see :func:`robust_wall_irradiance_w_m2`): from the whole
    disc, distance plus ``delta`` and distance to the wall's plane minus ``delta``.
    """
    vi = np.asarray(vi, dtype=np.int64)
    widx = np.asarray(widx, dtype=np.int64)
    out = np.zeros((len(vi), len(widx)))
    verts, nv = walls.vertices(widx)
    normals = walls.normal_xy[widx]

    def value(
        lamp_: LampModel, ox: FloatArray, oy: FloatArray, far_xy: FloatArray, far_d: FloatArray, pos: IntArray,
        delta: float,
    ) -> FloatArray:
        return robust_wall_irradiance_w_m2(
            lamp_, ox - far_xy[:, 0], oy - far_xy[:, 1], normals[pos, 0], normals[pos, 1], delta
        )

    mid = 0.5 * (walls.a_xy[widx] + walls.b_xy[widx])
    _generic_cell_block(
        views, vi, verts, nv, mid, lamp, out, np.arange(len(widx)), value, delta=_check_disc(views, position_error_m)
    )
    return out


def robust_wall_irradiance_w_m2(
    lamp: LampModel, dx_m: FloatArray, dy_m: FloatArray, normal_x: FloatArray, normal_y: FloatArray, delta_m: float
) -> FloatArray:
    """A lower bound on the wall irradiance of :meth:`LampModel.wall_irradiance_w_m2` over
    every lamp position within ``delta_m`` of the given one (``(dx, dy)`` from the wall
    point to the lamp): ``E = P (n . v) / (4 pi (|v|^2 + h^2)^1.5)`` with the numerator
    at its least (``n . v - delta``) and the denominator at its largest (``|v| + delta``);
    zero where some position is inside the shadow radius or behind the wall. Equal to
    the point value at ``delta_m = 0``."""
    if delta_m <= 0:
        return lamp.wall_irradiance_w_m2(dx_m, dy_m, normal_x, normal_y)
    dx = np.asarray(dx_m, dtype=np.float64)
    dy = np.asarray(dy_m, dtype=np.float64)
    d = np.hypot(dx, dy)
    h = lamp.height_m
    r2 = (d + delta_m) ** 2 + h * h
    num = np.clip(np.asarray(normal_x) * dx + np.asarray(normal_y) * dy - delta_m, 0.0, None)
    e = lamp.power_w * num / (4.0 * math.pi * r2 * np.sqrt(r2))
    return np.where(d - delta_m < lamp.shadow_radius_m, 0.0, e)


def point_irradiance(
    views: sight.ViewSet, vi: IntArray, pts: FloatArray, lamp: LampModel, *, ray: bool = False
) -> FloatArray:
    """Floor irradiance at points ``pts`` (P, 2) from views ``vi``: (S, P), strict sight."""
    vi = np.asarray(vi, dtype=np.int64)
    out = np.zeros((len(vi), len(pts)))
    step = max(1, PAIR_BLOCK // max(1, len(pts)))
    for s0 in range(0, len(vi), step):
        vv = vi[s0 : s0 + step]
        ox = views.origin_xy[vv, 0][:, None]
        oy = views.origin_xy[vv, 1][:, None]
        d = np.hypot(pts[None, :, 0] - ox, pts[None, :, 1] - oy)
        vis = sight.points_visible(views, vv[:, None], pts[None, :, 0], pts[None, :, 1], ray=ray)
        out[s0 : s0 + len(vv)] = np.where(vis, lamp.floor_irradiance_w_m2(d), 0.0)
    return out


def region_irradiance(
    views: sight.ViewSet, vi: IntArray, regions: grids.StopCells, gidx: IntArray, lamp: LampModel,
    *, position_error_m: float = 0.0,
) -> FloatArray:
    """Optimistic irradiance at viewpoints ``vi`` (room points) from stop cells ``gidx``: (R, G).

    The best any stop in the cell could do: irradiance at the cell's nearest distance (but
    not inside the shadow radius) if some point of the cell sees the room point and some
    point of the cell is outside the shadow disc.

    With a position error ``delta`` the best any *robust* stop ``u`` of the cell could do:
    its guaranteed value is at most the irradiance from the point of its disc farthest
    from the room point, ``E(|u - v| + delta)``, and zero unless ``|u - v| >= shadow +
    delta``; over the cell that is at most ``E(max(dmin, shadow + delta) + delta)``, and
    zero when ``dmax < shadow + delta``. Sight: a robust stop's whole disc sees the room
    point, so for every offset ``e`` of length ``delta`` the point ``u + e`` of the cell
    shifted by ``e`` sees it; the cell counts only if, for each of eight such offsets
    (and for ``e = 0``), some point of the shifted cell sees the point (necessary, so
    never denying what a robust stop has). So every robust plan is feasible for the lower
    bound's LP at the same ``delta``.
    """
    vi = np.asarray(vi, dtype=np.int64)
    gidx = np.asarray(gidx, dtype=np.int64)
    out = np.zeros((len(vi), len(gidx)))
    n = len(gidx)
    if n == 0:
        return out
    verts, nv = regions.verts[gidx], regions.nv[gidx]
    delta = float(position_error_m)
    rs = lamp.shadow_radius_m + delta
    step = max(1, PAIR_BLOCK // n)
    for r0 in range(0, len(vi), step):
        vv = vi[r0 : r0 + step]
        pv = np.repeat(vv, n)
        pc = np.tile(np.arange(n), len(vv))
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        dmin, dmax = cell_sight.polygon_distances(ox, oy, verts[pc], nv[pc])
        cand = np.flatnonzero(dmax >= rs)
        if cand.size == 0:
            continue
        seen = cell_sight.regions_seen(views, pv[cand], verts[pc[cand]], nv[pc[cand]])
        if delta > 0:
            for e in _DISC_OFFSETS * delta:
                idx = np.flatnonzero(seen)
                if idx.size == 0:
                    break
                c = cand[idx]
                seen[idx] = cell_sight.regions_seen(views, pv[c], verts[pc[c]] + e, nv[pc[c]])
        good = cand[seen]
        out[r0 + good // n, pc[good]] = lamp.floor_irradiance_w_m2(np.maximum(dmin[good], rs) + delta)
    return out


#: Unit offsets (eight directions) a robust stop's disc reaches, for the lower bound's sight.
_DISC_OFFSETS = np.stack(
    [np.cos(np.arange(8) * math.pi / 4), np.sin(np.arange(8) * math.pi / 4)], axis=1
)
