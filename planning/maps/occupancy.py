"""The occupancy grid: free / occupied / unknown masks and exact cell <-> world transforms.

Conventions (ROS map_server's):

* Arrays are indexed ``[row, col]`` in *image* order: row 0 is the top of the image,
  i.e. the largest map-frame y (before the origin's yaw is applied).
* ``origin`` is the map-frame pose ``(x_m, y_m, yaw_rad)`` of the lower-left corner of
  the lower-left cell (image row ``height - 1``, column 0). The grid is rotated by
  ``yaw_rad`` about that corner.
* Pixel-edge coordinates ``(u, v)``: ``u`` = column, ``v`` = row, both continuous, with
  integer values on cell edges; cell ``(row, col)`` spans ``u in [col, col+1]``,
  ``v in [row, row+1]`` and has its centre at ``(col + 0.5, row + 0.5)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """A map_server map, decoded.

    ``free``, ``occupied`` and ``unknown`` are boolean arrays of shape
    ``(height, width)`` that partition the grid (every cell is exactly one of them).
    """

    free: NDArray[np.bool_]
    occupied: NDArray[np.bool_]
    unknown: NDArray[np.bool_]
    resolution_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    origin_yaw_rad: float = 0.0
    source: Path | None = None
    #: map_server's occupancy values (-1 unknown, 0..100), in image order, when the
    #: mode gives more than three classes (``scale`` and ``raw``); else None.
    values: NDArray[np.int16] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not (self.free.shape == self.occupied.shape == self.unknown.shape):
            raise ValueError("free, occupied and unknown masks differ in shape")
        if not self.resolution_m > 0:
            raise ValueError(f"resolution_m must be positive, got {self.resolution_m}")

    @property
    def height(self) -> int:
        return int(self.free.shape[0])

    @property
    def width(self) -> int:
        return int(self.free.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    # -- transforms -------------------------------------------------------------
    def pixel_to_world_affine(self) -> tuple[float, float, float, float, float, float]:
        """``[a, b, d, e, xoff, yoff]`` for ``shapely.affinity.affine_transform``.

        Maps pixel-edge coordinates ``(u, v)`` to map-frame metres ``(x, y)``:
        ``x = a*u + b*v + xoff``, ``y = d*u + e*v + yoff``.
        """
        r = self.resolution_m
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        h = self.height
        # local (grid-frame) coordinates: gx = u * r, gy = (h - v) * r
        # world = origin + R(yaw) @ (gx, gy)
        a, b = c * r, s * r  # x = c*gx - s*gy = c*r*u + s*r*v - s*r*h
        d, e = s * r, -c * r  # y = s*gx + c*gy = s*r*u - c*r*v + c*r*h
        xoff = self.origin_x_m - s * r * h
        yoff = self.origin_y_m + c * r * h
        return (a, b, d, e, xoff, yoff)

    def pixel_to_world(self, u: ArrayLike, v: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixel-edge coordinates -> map-frame metres (vectorized)."""
        a, b, d, e, xoff, yoff = self.pixel_to_world_affine()
        u_arr = np.asarray(u, dtype=np.float64)
        v_arr = np.asarray(v, dtype=np.float64)
        return a * u_arr + b * v_arr + xoff, d * u_arr + e * v_arr + yoff

    def world_to_pixel(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Map-frame metres -> continuous pixel-edge coordinates (exact inverse)."""
        r = self.resolution_m
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        dx = np.asarray(x, dtype=np.float64) - self.origin_x_m
        dy = np.asarray(y, dtype=np.float64) - self.origin_y_m
        gx = c * dx + s * dy
        gy = -s * dx + c * dy
        return gx / r, self.height - gy / r

    def cell_to_world(self, row: ArrayLike, col: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Centre of cell ``(row, col)`` in map-frame metres (vectorized)."""
        return self.pixel_to_world(np.asarray(col, dtype=np.float64) + 0.5, np.asarray(row, dtype=np.float64) + 0.5)

    def world_to_cell(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The ``(row, col)`` of the cell holding each point (may lie outside the grid)."""
        u, v = self.world_to_pixel(x, y)
        return np.floor(v).astype(np.int64), np.floor(u).astype(np.int64)

    def contains_cell(self, row: ArrayLike, col: ArrayLike) -> NDArray[np.bool_]:
        row_arr, col_arr = np.asarray(row), np.asarray(col)
        return (row_arr >= 0) & (row_arr < self.height) & (col_arr >= 0) & (col_arr < self.width)

    @property
    def cell_area_m2(self) -> float:
        return self.resolution_m**2
