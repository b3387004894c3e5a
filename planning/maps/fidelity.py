"""How far a room polygon is from the closed free region it was extracted from
(:class:`Fidelity`, :func:`measure_fidelity`): IoU, area gained and lost, and the
Hausdorff distance between the outlines (:func:`outline_hausdorff`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.maps.simplify import outline_distances

#: Hausdorff distance: no more than about this many points in all besides the vertices
#: are measured (huge rooms).
HAUSDORFF_MAX_SAMPLES = 20_000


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



def measure_fidelity(
    polygon: shapely.Polygon,
    reference: shapely.Polygon,
    outline: shapely.Polygon | None = None,
    *,
    step_m: float | None = None,
) -> Fidelity:
    """IoU and area gained/lost of ``polygon`` against ``reference``; the Hausdorff distance
    between the outlines of ``polygon`` and ``outline`` (default ``reference``).

    :func:`.extract.extract_room` passes the closed free region as ``reference`` and the same region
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
