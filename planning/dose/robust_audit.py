"""Independent audit of a plan as the robot really stops: anywhere within ``delta``.

:func:`planning.dose.audit.audit_dose` audits the dose *at the planned points*. A
robust plan (``PlanSettings.position_error_m = delta > 0``) claims more: the dose is
reached wherever the robot dwells within ``delta`` of each planned stop. This module
audits that claim, with the audit's own samples (:func:`~planning.dose.audit.sample_room`)
and exact visibility (:func:`~planning.dose.vispoly.visibility_polygon`) and nothing of
the planner's bound construction.

What is measured: each stop ``u`` is put in turn at ``K = 1 + ring_poses`` poses, its
planned point and ``ring_poses`` points equally spaced on the circle of radius
``delta`` around it (the first at angle 0). The dose at a sample is

    sum_u dwell_u * min_{p in poses(u)} E(|q - p|) * [p sees q]

Each stop's pose is independent of the others' (the robot arrives at each afresh), so
the worst case of the sum over every combination of poses is the sum of the per-stop
worst cases: the figure is the audit of the *worst* combination of sampled poses, for
every sample separately. With ``delta = 0`` all poses are the planned point and the
dose is :func:`~planning.dose.audit.audit_dose`'s, bit for bit (the same operations
in the same order).

Why the circle and its centre suffice. Let ``p*`` be a worst pose in the disc for a
sample ``q``, and ``b`` the point where the ray from ``q`` through ``p*`` leaves the
disc. ``|q - b| >= |q - p*|`` and the segment ``[q, b]`` contains ``[q, p*]``, so ``b``
sees ``q`` only if ``p*`` does; ``E`` decreases with distance beyond the shadow
radius, so ``b`` is no better for the robot than ``p*`` unless ``p*`` is in the shadow
radius (zero dose) — then ``q`` is within the shadow radius of the circle's nearest
point if it lies outside the disc, and within ``delta`` of the centre if it lies in
it (``delta`` is below the robot radius and, with the default lamp, below the shadow
radius). So the minimum over the disc is the minimum over the circle and the centre.

Sampling the circle gives an **upper estimate** of the true worst case: the true
minimum may fall between sampled poses. How far off:

* distance: the farthest sampled pose is within ``pi / ring_poses`` of the farthest
  direction, so at most ``delta (1 - cos(pi / ring_poses))`` nearer than the true
  farthest point (0.72 mm for 0.15 m and 32 poses). ``|d ln E / d d| = 3 d / (d^2 +
  h^2) <= 3 / (2 h)`` (1.23 /m for the default lamp height), so the dose is
  overestimated by at most ``3 delta (1 - cos(pi / ring_poses)) / (2 h)``
  (:func:`distance_error_bound`: 0.09 % for the defaults). The same ``0.72 mm`` holds
  for the shadow radius on the near side.
* shadows: the part of the circle a sample is hidden from is a union of arcs; one
  shorter than the ring spacing ``2 delta sin(pi / ring_poses)`` (2.9 cm for the
  defaults) may hold no sampled pose. Such an arc is cut either by one shadow line
  grazing the disc (a cap at most ``delta (1 - cos(pi / ring_poses))`` deep: the audit
  is then exact for a disc 0.72 mm smaller) or by a blocker whose shadow at the disc
  is narrower than the spacing (a shadow widens past its blocker, so narrower than
  the blocker: a scan's blocker is at least one 5 cm map cell across).

Poses the robot cannot take (outside the room or within
:data:`~planning.dose.vispoly.MIN_CLEARANCE_M` of a wall) are left out and counted
(:attr:`AsStoppedAudit.n_poses_skipped`); a stop in the reachable region with ``delta``
below the robot radius has none.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from planning.dose.audit import (
    DOSE_REL_TOL,
    AuditResult,
    RoomSamples,
    check_edge_levels,
    edge_samples,
    ratio_stats,
    sample_room,
    scanline_parity,
    stop_visibility,
    under_dosed_geometry,
    validate_plan,
    validate_room,
)
from planning.dose.lamp import LampModel
from planning.dose.vispoly import visibility_polygon
from planning.errors import InputError

log = logging.getLogger(__name__)

#: Poses on each stop's circle by default (plus the planned point): see the module
#: docstring for the error this leaves (0.72 mm of distance at delta = 0.15 m).
DEFAULT_RING_POSES = 32


@dataclass(frozen=True, eq=False)
class AsStoppedAudit:
    """The as-stopped audit: :attr:`audit` holds the dose of the worst sampled poses
    (an :class:`~planning.dose.audit.AuditResult`, so every figure of the point audit
    and :func:`~planning.dose.audit.coverage_breakdown` apply)."""

    audit: AuditResult
    position_error_m: float
    ring_poses: int
    #: poses per stop (1 + ring_poses; 1 when position_error_m is 0)
    poses_per_stop: int
    #: poses left out (outside the room or on a wall)
    n_poses_skipped: int
    #: bound on the relative dose overestimate from the distance sampling
    distance_error_rel: float

    @property
    def coverage_pct(self) -> float:
        return self.audit.coverage_pct


def distance_error_bound(lamp: LampModel, position_error_m: float, ring_poses: int) -> float:
    """Bound on the relative dose the sampled circle may overestimate by through the
    distance to the farthest pose (module docstring): ``3 delta (1 - cos(pi / M)) / (2 h)``."""
    if position_error_m <= 0:
        return 0.0
    return 3.0 * position_error_m * (1.0 - math.cos(math.pi / ring_poses)) / (2.0 * lamp.height_m)


def stop_poses(stop_xy: tuple[float, float], position_error_m: float, ring_poses: int) -> NDArray[np.float64]:
    """(K, 2) poses of one stop: the planned point, then ``ring_poses`` points on the
    circle of radius ``position_error_m`` (none when it is 0)."""
    x, y = stop_xy
    if position_error_m <= 0:
        return np.array([[x, y]], dtype=np.float64)
    a = 2.0 * math.pi * np.arange(ring_poses) / ring_poses
    ring = np.column_stack([x + position_error_m * np.cos(a), y + position_error_m * np.sin(a)])
    return np.vstack([[x, y], ring])


def _seen_subset(samples: RoomSamples, vis: shapely.Polygon, idx: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which samples ``idx`` (sorted) lie in ``vis``: the rule of
    :func:`~planning.dose.audit.visible_samples` (scan conversion for cell centres,
    ``contains_xy`` for clipped pieces), evaluated on the subset only."""
    out = np.empty(len(idx), dtype=bool)
    split = int(np.searchsorted(idx, samples.n_interior))
    if split:
        parity = scanline_parity(vis, samples.transform)
        out[:split] = parity[samples.grid_flat[idx[:split]]] == 1
    if split < len(idx):
        rest = idx[split:]
        shapely.prepare(vis)
        out[split:] = shapely.contains_xy(vis, samples.xy[rest, 0], samples.xy[rest, 1])
    return out


def _check_params(position_error_m: float, ring_poses: int) -> tuple[float, int]:
    if not (
        isinstance(position_error_m, (int, float)) and not isinstance(position_error_m, bool)
        and math.isfinite(position_error_m) and position_error_m >= 0
    ):
        raise InputError("must be a number >= 0 (metres)", field="position_error_m", value=position_error_m)
    if not (isinstance(ring_poses, int) and not isinstance(ring_poses, bool) and ring_poses >= 3):
        raise InputError("must be an integer >= 3", field="ring_poses", value=ring_poses)
    return float(position_error_m), ring_poses


def as_stopped_dose(
    room: shapely.Polygon,
    stops: NDArray[np.float64],
    dwell: NDArray[np.float64],
    lamp: LampModel,
    samples: RoomSamples,
    *,
    position_error_m: float,
    ring_poses: int = DEFAULT_RING_POSES,
    vis_of: dict[tuple[int, int], shapely.Polygon | None] | None = None,
    warn: bool = True,
) -> tuple[NDArray[np.float64], int]:
    """Dose (J/m^2) per sample of the worst sampled poses, and the poses skipped (the
    poses' visibility polygons kept in ``vis_of`` by (stop, pose) when given; None: a
    pose left out).

    Per stop: the samples the planned point sees (the point audit's rule); with
    ``position_error_m = 0`` their dose exactly as the point audit takes it. Else the
    minimum over the poses of ``E * [pose sees sample]``, taken as: zero unless every
    pose sees the sample (one exact visibility polygon per pose, tested on the samples
    still lit), and else the irradiance of the worst pose by distance, which is found
    directly (the ring pose nearest in angle to the farthest direction) instead of
    by evaluating ``E`` from every pose: the same minimum.
    """
    sx, sy = samples.xy[:, 0], samples.xy[:, 1]
    dose = np.zeros(samples.n_samples)
    skipped = 0
    step = 2.0 * math.pi / ring_poses
    for k in np.flatnonzero(dwell > 0):
        poses = stop_poses((float(stops[k, 0]), float(stops[k, 1])), position_error_m, ring_poses)
        p = (float(poses[0, 0]), float(poses[0, 1]))
        vis = stop_visibility(room, p, int(k), vis_of, (int(k), 0))
        seen = np.flatnonzero(_seen_subset(samples, vis, np.arange(samples.n_samples)))
        e = lamp.floor_irradiance_w_m2(np.hypot(sx[seen] - p[0], sy[seen] - p[1]))
        if len(poses) == 1:  # delta = 0: the point audit's dose
            dose[seen] += dwell[k] * e
            continue
        live = seen[e > 0]
        # E is zero inside the shadow radius and decreasing beyond it, so the worst
        # pose's irradiance is 0 if some pose is within the shadow radius, else that
        # of the farthest pose: the ring pose nearest in angle to the direction from
        # the sample to the stop (the nearest pose: to the opposite direction)
        theta = np.arctan2(p[1] - sy[live], p[0] - sx[live])
        far = np.rint(theta / step).astype(np.int64) % ring_poses + 1
        near = np.rint((theta + math.pi) / step).astype(np.int64) % ring_poses + 1
        d_far = np.hypot(sx[live] - poses[far, 0], sy[live] - poses[far, 1])
        d_near = np.hypot(sx[live] - poses[near, 0], sy[live] - poses[near, 1])
        ok = d_near >= lamp.shadow_radius_m
        live, e_live = live[ok], lamp.floor_irradiance_w_m2(d_far[ok])
        for j in range(1, len(poses)):  # sight: every pose must see the sample
            if len(live) == 0:
                break
            q = (float(poses[j, 0]), float(poses[j, 1]))
            key = (int(k), j)
            if vis_of is not None and key in vis_of:
                pose_vis = vis_of[key]
            else:
                try:
                    pose_vis = visibility_polygon(room, q)
                except InputError:
                    pose_vis = None
                if vis_of is not None:
                    vis_of[key] = pose_vis
            if pose_vis is None:
                skipped += 1  # not a pose the robot can take (its distance still counts)
                continue
            keep = _seen_subset(samples, pose_vis, live)
            live, e_live = live[keep], e_live[keep]
        dose[live] += dwell[k] * e_live
    if skipped and warn:
        log.warning("as-stopped audit: %d pose(s) outside the room or on a wall left out", skipped)
    return dose, skipped


def audit_as_stopped(
    room: shapely.Polygon,
    stops_xy: ArrayLike,
    dwell_s: ArrayLike,
    lamp: LampModel,
    *,
    position_error_m: float,
    ring_poses: int = DEFAULT_RING_POSES,
    spacing_m: float = 0.02,
    samples: RoomSamples | None = None,
    edge_levels: int = 0,
) -> AsStoppedAudit:
    """Audit the dose a plan delivers to a robot that dwells anywhere within
    ``position_error_m`` of each stop (module docstring): the worst of ``1 +
    ring_poses`` poses per stop, per sample. The rest as
    :func:`~planning.dose.audit.audit_dose` (same samples, same rules, same result
    type, the same ``edge_levels``; no extra dose).

    Raises :class:`~planning.errors.InputError` naming the bad field and value.
    """
    t_start = time.perf_counter()
    room = validate_room(room)
    stops, dwell = validate_plan(stops_xy, dwell_s)
    delta, ring = _check_params(position_error_m, ring_poses)
    levels = check_edge_levels(edge_levels)
    if samples is None:
        samples = sample_room(room, spacing_m)
    elif samples.room is not room and not samples.room.equals(room):
        raise InputError("were taken from a different room", field="samples", value=samples)
    elif samples.spacing_m != spacing_m:
        raise InputError(
            f"were taken at spacing {samples.spacing_m} m, not {spacing_m} m", field="samples", value=samples
        )
    outside = np.flatnonzero(~shapely.contains_xy(room, stops[:, 0], stops[:, 1]))
    if len(outside):
        first = int(outside[0])
        raise InputError("lies outside the room", field=f"stops_xy[{first}]", value=tuple(stops[first].tolist()))
    vis: dict[tuple[int, int], shapely.Polygon | None] = {}  # for the refinement
    dose, skipped = as_stopped_dose(room, stops, dwell, lamp, samples, position_error_m=delta, ring_poses=ring,
                                    vis_of=vis if levels else None)

    threshold = lamp.dose_j_m2
    room_area = float(room.area)
    refined = edge_samples(
        samples, dose, threshold,
        lambda s: as_stopped_dose(room, stops, dwell, lamp, s, position_error_m=delta, ring_poses=ring, vis_of=vis,
                                  warn=False)[0],
        levels,
    )
    samples, dose = refined.samples, refined.dose_j_m2
    ratio = dose / threshold
    coverage_pct, min_ratio, p1_ratio = ratio_stats(ratio, samples.area_m2, room_area)
    under = ratio < 1.0 - DOSE_REL_TOL
    t = samples.transform
    raster = np.full((t.n_rows, t.n_cols), np.inf)
    np.minimum.at(raster, (samples.row, samples.col), ratio)
    raster[np.isinf(raster)] = np.nan
    audit_s = time.perf_counter() - t_start
    lit = int((dwell > 0).sum())
    log.info(
        "as-stopped audit: %d samples, %d stops x %d poses (delta %.3g m), coverage %.3f %%, %.2f s",
        samples.n_samples, lit, 1 if delta == 0 else 1 + ring, delta, coverage_pct, audit_s,
    )
    result = AuditResult(
        spacing_m=samples.spacing_m,
        coverage_pct=coverage_pct,
        min_ratio=min_ratio,
        p1_ratio=p1_ratio,
        under_dosed=under_dosed_geometry(samples, under),
        under_dosed_area_m2=float(samples.area_m2[under].sum()),
        room_area_m2=room_area,
        samples_xy=samples.xy,
        dose_j_m2=dose,
        sample_area_m2=samples.area_m2,
        n_samples=samples.n_samples,
        n_stops_lit=lit,
        total_dwell_s=float(dwell.sum()),
        audit_s=audit_s,
        raster=raster,
        raster_transform=t,
        threshold_j_m2=threshold,
        edge_levels=levels,
        edge_cells_refined=refined.cells_refined,
        finest_spacing_m=refined.finest_spacing_m,
        samples=samples,
    )
    return AsStoppedAudit(
        audit=result,
        position_error_m=delta,
        ring_poses=ring,
        poses_per_stop=1 if delta == 0 else 1 + ring,
        n_poses_skipped=skipped,
        distance_error_rel=distance_error_bound(lamp, delta, ring),
    )


def as_stopped_summary(
    result: AsStoppedAudit | None, *, is_map: bool, doseable_coverage_pct: float | None
) -> dict[str, float | int | None]:
    """The summary keys of an as-stopped audit (all None without one):
    ``audited_as_stopped_coverage_pct`` (the room or, for a map room, every free
    cell), ``audited_free_as_stopped_coverage_pct`` (the same figure, map rooms only,
    as ``audited_free_coverage_pct`` is for the point audit),
    ``audited_doseable_as_stopped_coverage_pct`` (the cells some stop can dose,
    ``doseable_coverage_pct`` of the caller's breakdown of this audit),
    ``as_stopped_poses_per_stop`` and ``as_stopped_distance_error_pct`` (bound on the
    dose the sampled circle may overestimate, % of the dose)."""
    if result is None:
        return {
            "audited_as_stopped_coverage_pct": None,
            "audited_free_as_stopped_coverage_pct": None,
            "audited_doseable_as_stopped_coverage_pct": None,
            "as_stopped_poses_per_stop": None,
            "as_stopped_distance_error_pct": None,
        }
    return {
        "audited_as_stopped_coverage_pct": result.coverage_pct,
        "audited_free_as_stopped_coverage_pct": result.coverage_pct if is_map else None,
        "audited_doseable_as_stopped_coverage_pct": doseable_coverage_pct,
        "as_stopped_poses_per_stop": result.poses_per_stop,
        "as_stopped_distance_error_pct": 100.0 * result.distance_error_rel,
    }


def as_stopped_text(s: Mapping[str, Any]) -> str:
    """The ``uvc plan`` line of the as-stopped audit, from the summary ``s``."""
    text = (
        f"{s['audited_as_stopped_coverage_pct']:.2f} %"
        + (" of the free cells" if s.get("audited_free_as_stopped_coverage_pct") is not None else "")
        + f" audited for a robot stopping anywhere within {s['position_error_m']:g} m of each stop"
        f" (worst of {s['as_stopped_poses_per_stop']} poses per stop"
    )
    doseable = s.get("audited_doseable_as_stopped_coverage_pct")
    if doseable is not None:
        text += f"; {doseable:.3f} % of the doseable cells"
    return text + ")"
