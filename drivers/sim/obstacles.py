"""Walls and blocks of the sim room: what the robot's footprint must keep clear of.

The room's walls (every ring of every part of its polygon) are segments in numpy arrays;
collision checks use those within ``_CACHE_MARGIN_M`` plus the robot radius of where
the robot was when the cache was last built, rebuilt after it moved that far (nothing
is computed while it stands). Blocks are discs that scenario events or
:meth:`~drivers.sim.world.SimWorld.add_block` put in the room.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import MultiPolygon, Polygon

#: The wall cache around the robot is rebuilt after it moved this far (m).
_CACHE_MARGIN_M = 1.0
#: Bisection steps to find the contact point of a refused translation.
_BISECT_STEPS = 6


def _room_segments(room: Polygon | MultiPolygon) -> NDArray[np.float64]:
    """All wall segments of the room (every ring of every part) as (N, 4) ax, ay, bx, by."""
    rings: list[NDArray[np.float64]] = []
    parts = room.geoms if isinstance(room, MultiPolygon) else [room]
    for part in parts:
        rings.append(np.asarray(part.exterior.coords, dtype=float))
        rings.extend(np.asarray(r.coords, dtype=float) for r in part.interiors)
    segs = np.concatenate([np.hstack([r[:-1, :2], r[1:, :2]]) for r in rings if len(r) >= 2])
    keep = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) > 1e-12
    return np.ascontiguousarray(segs[keep])


class _Segments:
    """Wall segments prepared for point-distance queries."""

    __slots__ = ("ax", "ay", "dx", "dy", "inv_l2", "xmin", "xmax", "ymin", "ymax")

    def __init__(self, segs: NDArray[np.float64]) -> None:
        self.ax = segs[:, 0].copy()
        self.ay = segs[:, 1].copy()
        self.dx = segs[:, 2] - segs[:, 0]
        self.dy = segs[:, 3] - segs[:, 1]
        l2 = self.dx * self.dx + self.dy * self.dy
        self.inv_l2 = np.divide(1.0, l2, out=np.zeros_like(l2), where=l2 > 0)
        self.xmin = np.minimum(segs[:, 0], segs[:, 2])
        self.xmax = np.maximum(segs[:, 0], segs[:, 2])
        self.ymin = np.minimum(segs[:, 1], segs[:, 3])
        self.ymax = np.maximum(segs[:, 1], segs[:, 3])

    def __len__(self) -> int:
        return len(self.ax)

    def subset(self, mask: NDArray[np.bool_]) -> _Segments:
        out = object.__new__(_Segments)
        for name in self.__slots__:
            setattr(out, name, getattr(self, name)[mask])
        return out

    def dist_point(self, px: float, py: float) -> NDArray[np.float64]:
        rx = px - self.ax
        ry = py - self.ay
        t = (rx * self.dx + ry * self.dy) * self.inv_l2
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return np.sqrt(ex * ex + ey * ey)

    def min_dist(self, px: float, py: float) -> float:
        rx = px - self.ax
        ry = py - self.ay
        t = (rx * self.dx + ry * self.dy) * self.inv_l2
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return math.sqrt(float((ex * ex + ey * ey).min()))

    def dist_points(self, px: NDArray[np.float64], py: NDArray[np.float64]) -> NDArray[np.float64]:
        """(M, K) distances of M points to the K segments."""
        rx = px[:, None] - self.ax
        ry = py[:, None] - self.ay
        t = np.clip((rx * self.dx + ry * self.dy) * self.inv_l2, 0.0, 1.0)
        ex = rx - t * self.dx
        ey = ry - t * self.dy
        return np.sqrt(ex * ex + ey * ey)


#: Dwell (s) a trigger may be short of its threshold and still fire: the float rounding
#: of a dry run's tick landed on it.
_DWELL_EPS_S = 1e-6



class Obstacles:
    """The walls of ``room`` (None = open floor) and the blocks, for a robot of radius
    ``radius_m``. Not locked: the world holds its lock around every call."""

    def __init__(self, room: Polygon | MultiPolygon | None, radius_m: float) -> None:
        self.radius_m = radius_m
        if room is not None:
            if not isinstance(room, (Polygon, MultiPolygon)) or room.is_empty or not room.is_valid:
                raise ValueError("room must be a valid, non-empty shapely Polygon or MultiPolygon")
            self._walls: _Segments | None = _Segments(_room_segments(room))
        else:
            self._walls = None
        self._local = self._walls
        self._cache_xy = (math.inf, math.inf)
        self._ref = (0.0, 0.0, -math.inf)  # (x, y, clearance lower bound) of the last check
        self._blocks: dict[str, tuple[float, float, float]] = {}
        self._discs = np.zeros((0, 3))

    def clearance_at(self, px: float, py: float) -> float:
        """A lower bound of the distance from a point to the nearest obstacle surface,
        exact when below the robot radius. Remembered as the reference for
        :meth:`free_move`'s shortcut."""
        best = math.inf
        if self._walls is not None:
            cx, cy = self._cache_xy
            off = math.hypot(px - cx, py - cy)
            if off > _CACHE_MARGIN_M:
                self._rebuild_cache(px, py)
                off = 0.0
            best = self.radius_m + _CACHE_MARGIN_M - off  # uncached walls are at least this far
            local = self._local
            if local is not None and len(local):
                best = min(best, local.min_dist(px, py))
        if len(self._discs):
            d = np.hypot(self._discs[:, 0] - px, self._discs[:, 1] - py) - self._discs[:, 2]
            best = min(best, float(d.min()))
        self._ref = (px, py, best)
        return best

    def _rebuild_cache(self, px: float, py: float) -> None:
        if self._walls is None:
            raise RuntimeError("no walls to cache (the world has no room)")
        reach = self.radius_m + _CACHE_MARGIN_M
        near = self._walls.dist_point(px, py) < reach
        self._local = self._walls.subset(near)
        self._cache_xy = (px, py)

    def free_move(self, x: float, y: float, nx: float, ny: float, radius: float, c_old: float | None = None) -> bool:
        """Whether a translation from (x, y) to (nx, ny) keeps a footprint of ``radius``
        clear (or moves it out of an overlap)."""
        rx, ry, rc = self._ref
        if rc - math.hypot(nx - rx, ny - ry) >= radius:
            return True  # the clearance known at the reference point suffices
        if c_old is None:
            c_old = self.clearance_at(x, y)
        c_new = self.clearance_at(nx, ny)
        if c_new >= radius:
            return True
        return c_new > c_old  # moving out of an overlap is allowed

    def contact_fraction(self, x: float, y: float, nx: float, ny: float, radius: float) -> float:
        """How far (0..1) along the refused translation from (x, y) to (nx, ny) the
        footprint is still clear (by bisection)."""
        lo, hi = 0.0, 1.0
        c_old = self.clearance_at(x, y)
        for _ in range(_BISECT_STEPS):
            mid = 0.5 * (lo + hi)
            if self.free_move(x, y, x + mid * (nx - x), y + mid * (ny - y), radius, c_old):
                lo = mid
            else:
                hi = mid
        return lo

    def clearance(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Distance from each point (M, 2) to the nearest wall or block surface.

        Exact up to ``radius_m`` plus a margin; larger values may be capped at it.
        """
        pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        reach = self.radius_m + _CACHE_MARGIN_M
        out = np.full(len(pts), reach)
        if self._walls is not None and len(pts):
            w = self._walls
            x0, y0 = pts.min(axis=0) - reach
            x1, y1 = pts.max(axis=0) + reach
            mask = (w.xmax >= x0) & (w.xmin <= x1) & (w.ymax >= y0) & (w.ymin <= y1)
            if mask.any():
                out = np.minimum(out, w.subset(mask).dist_points(pts[:, 0], pts[:, 1]).min(axis=1))
        if len(self._discs) and len(pts):
            d = np.hypot(
                pts[:, 0, None] - self._discs[:, 0], pts[:, 1, None] - self._discs[:, 1]
            ) - self._discs[:, 2]
            out = np.minimum(out, d.min(axis=1))
        return out

    def nearest(self, px: float, py: float) -> str:
        """``"wall"`` or ``"block 'name'"``: what is closest to a point."""
        best, what = math.inf, "nothing"
        if self._walls is not None:
            d = float(self._walls.dist_point(px, py).min())
            best, what = d, "wall"
        for name, (bx, by, br) in self._blocks.items():
            d = math.hypot(bx - px, by - py) - br
            if d < best:
                best, what = d, f"block {name!r}"
        return what

    def add_block(self, x_m: float, y_m: float, radius_m: float, name: str) -> None:
        """A disc obstacle (a block with the same name is replaced)."""
        self._blocks[name] = (x_m, y_m, radius_m)
        self._ref = (0.0, 0.0, -math.inf)
        self._discs = np.array(list(self._blocks.values()), dtype=float).reshape(-1, 3)

    def remove_block(self, name: str | None) -> None:
        """Remove one block by name, or every block."""
        if name is None:
            self._blocks.clear()
        else:
            self._blocks.pop(name, None)
        self._discs = np.array(list(self._blocks.values()), dtype=float).reshape(-1, 3)
        self._ref = (0.0, 0.0, -math.inf)

    def blocks(self) -> dict[str, tuple[float, float, float]]:
        return dict(self._blocks)
