"""An audit's coverage broken down for a map room: over the floor some stop can dose and
over the free cells the simplified outline leaves out (:func:`coverage_breakdown`), and
an area's connected parts, largest first (:func:`area_parts`). Like
:mod:`planning.dose.audit`, it imports nothing of the LP planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose.audit import DOSE_REL_TOL, AuditResult


@dataclass(frozen=True)
class AreaPart:
    """One connected part of an area (e.g. the floor no stop can dose), map metres."""

    area_m2: float
    x_m: float  #: centroid
    y_m: float
    #: distance from the part to the region stops may be in (None when not given)
    distance_to_reachable_m: float | None = None

    def to_json(self) -> dict[str, float | None]:
        return {
            "area_m2": self.area_m2,
            "x": self.x_m,
            "y": self.y_m,
            "distance_to_reachable_m": self.distance_to_reachable_m,
        }


@dataclass(frozen=True)
class CoverageBreakdown:
    """An audit's coverage split by where the samples lie (see :func:`coverage_breakdown`).

    Percentages are area shares of audit samples with the dose (same rule as
    :attr:`AuditResult.coverage_pct`); None when the part holds no sample.
    """

    #: coverage of the samples outside ``not_doseable`` (the cells some stop can dose)
    doseable_coverage_pct: float | None
    doseable_area_m2: float
    #: area of the ``not_doseable`` geometry (the planner's own cells, not samples)
    not_doseable_area_m2: float
    #: its connected parts, largest first
    not_doseable_parts: list[AreaPart]
    #: samples outside ``outline`` (free cells the simplified outline leaves out)
    outside_outline_area_m2: float | None
    outside_outline_coverage_pct: float | None


def area_parts(
    geom: BaseGeometry | None, *, reachable: BaseGeometry | None = None
) -> list[AreaPart]:
    """The polygon parts of ``geom`` (a union, so its parts are its connected pieces)
    with area and centroid, largest first, each with its distance to ``reachable``."""
    if geom is None or geom.is_empty:
        return []
    parts = shapely.get_parts(geom)
    parts = parts[(shapely.get_type_id(parts) == 3) & (shapely.area(parts) > 0)]
    if len(parts) == 0:
        return []
    areas = shapely.area(parts)
    centres = shapely.get_coordinates(shapely.centroid(parts))
    dist = None if reachable is None or reachable.is_empty else shapely.distance(parts, reachable)
    order = np.argsort(-areas, kind="stable")
    return [
        AreaPart(
            area_m2=float(areas[k]),
            x_m=float(centres[k, 0]),
            y_m=float(centres[k, 1]),
            distance_to_reachable_m=None if dist is None else float(dist[k]),
        )
        for k in order
    ]


def _covered_pct(audit: AuditResult, select: NDArray[np.bool_]) -> tuple[float | None, float]:
    weight = audit.sample_area_m2[select]
    total = float(weight.sum())
    if total <= 0:
        return None, 0.0
    covered = audit.dose_j_m2[select] >= audit.threshold_j_m2 * (1.0 - DOSE_REL_TOL)
    return 100.0 * float(weight[covered].sum()) / total, total


def coverage_breakdown(
    audit: AuditResult,
    *,
    not_doseable: BaseGeometry | None = None,
    outline: shapely.Polygon | None = None,
    reachable: BaseGeometry | None = None,
) -> CoverageBreakdown:
    """Split ``audit``'s coverage: over the samples outside ``not_doseable`` (the floor
    no stop can dose, e.g. :attr:`planning.dose.planner.DosePlan.unseen`), and over the samples
    outside ``outline`` (a map room's simplified polygon: the free cells it leaves out).

    A sample belongs to ``not_doseable`` when its point lies strictly inside it, and to
    the outline when its point lies in or on it. Vectorized over the samples.
    """
    xy = audit.samples_xy
    if not_doseable is not None and not not_doseable.is_empty:
        shapely.prepare(not_doseable)
        doseable = ~shapely.contains_xy(not_doseable, xy[:, 0], xy[:, 1])
        nd_area = float(not_doseable.area)
    else:
        doseable = np.ones(len(xy), dtype=bool)
        nd_area = 0.0
    doseable_pct, doseable_m2 = _covered_pct(audit, doseable)
    out_m2 = out_pct = None
    if outline is not None:
        shapely.prepare(outline)
        outside = ~shapely.intersects_xy(outline, xy[:, 0], xy[:, 1])
        out_pct, out_m2 = _covered_pct(audit, outside)
    return CoverageBreakdown(
        doseable_coverage_pct=doseable_pct,
        doseable_area_m2=doseable_m2,
        not_doseable_area_m2=nd_area,
        not_doseable_parts=area_parts(not_doseable, reachable=reachable),
        outside_outline_area_m2=out_m2,
        outside_outline_coverage_pct=out_pct,
    )
