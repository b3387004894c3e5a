"""The ``bnb`` method: the point plan scaled by a certified lower bound on the dimmest
point of the region it doses, from branch and bound over a triangulation of that region.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose import cell_sight, sight
from planning.dose.cover_lp import InfeasibleError
from planning.dose.floor import build_floor
from planning.dose.irradiance import PAIR_BLOCK, point_irradiance
from planning.dose.lamp import LampModel
from planning.dose.methods import circumscribed_disc, plan_grid_lp
from planning.dose.plan_types import DosePlan, PlanSettings, Progress, Region, notify

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


def _split_longest(tri: FloatArray) -> FloatArray:
    """Halve each triangle (T, 3, 2) across its longest edge: (2T, 3, 2)."""
    e = np.roll(tri, -1, axis=1) - tri  # edge j: v_j -> v_{j+1}
    j = np.hypot(e[:, :, 0], e[:, :, 1]).argmax(axis=1)
    r = np.arange(len(tri))
    a = tri[r, j]
    b = tri[r, (j + 1) % 3]
    c = tri[r, (j + 2) % 3]
    m = 0.5 * (a + b)
    return np.concatenate([np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])


def _bnb_bounds(
    views: sight.ViewSet, t_s: FloatArray, tri: FloatArray, lamp: LampModel
) -> tuple[FloatArray, FloatArray]:
    """Per triangle: a certified lower bound on the dose (J/m^2) of every point, and the
    dose at its centroid (an upper bound on the minimum)."""
    n = len(tri)
    lb = np.zeros(n)
    cent = tri.mean(axis=1)
    nv = np.full(n, 3, dtype=np.int64)
    step = max(1, PAIR_BLOCK // max(1, n))
    for s0 in range(0, views.n_views, step):
        vv = np.arange(s0, min(views.n_views, s0 + step))
        pv = np.repeat(vv, n)
        pc = np.tile(np.arange(n), len(vv))
        ox, oy = views.origin_xy[pv, 0], views.origin_xy[pv, 1]
        dmin, dmax = cell_sight.polygon_distances(ox, oy, tri[pc], nv[pc])
        cand = np.flatnonzero(dmin >= lamp.shadow_radius_m)
        ok = cell_sight.cells_visible(views, pv[cand], tri[pc[cand]], nv[pc[cand]], ray=True)
        good = cand[ok]
        np.add.at(lb, pc[good], t_s[pv[good]] * lamp.floor_irradiance_w_m2(dmax[good]))
    ub = t_s @ point_irradiance(views, np.arange(views.n_views), cent, lamp)
    return lb, ub


def plan_bnb(
    room: Region, reachable: Region, settings: PlanSettings, progress: Progress | None
) -> DosePlan:
    """The point plan, scaled so that the certified dimmest point of its dosed region gets the dose."""
    lamp = settings.lamp
    fl = build_floor(room, reachable, settings, progress)
    point_plan, _, _ = plan_grid_lp(fl, settings, progress, method="point")
    xy, t_s = point_plan.stops_xy, point_plan.dwell_s
    views = sight.build_views(fl.boundary, xy)
    region = _dosed_region(views, xy, room, lamp)
    tris = shapely.get_parts(shapely.constrained_delaunay_triangles(region))
    tris = tris[shapely.area(tris) > 0]
    tri = shapely.get_coordinates(shapely.get_exterior_ring(tris)).reshape(-1, 4, 2)[:, :3]
    lb_min, ub, gap, evaluated, iterations = _branch_and_bound(views, t_s, tri, lamp, settings, progress)
    if lb_min <= 0:
        raise InfeasibleError("bnb: the certified minimum dose of the dosed region is zero")
    scale = lamp.dose_j_m2 / lb_min
    dwell = t_s * scale
    claimed = 100.0 * region.area / room.area
    unseen = shapely.difference(room, region)
    return DosePlan(
        method="bnb",
        stops_xy=xy,
        dwell_s=dwell,
        total_dwell_s=float(dwell.sum()),
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=100.0 * unseen.area / room.area,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=iterations,
        stats={
            "point_plan_dwell_s": point_plan.total_dwell_s,
            "certified_min_dose_j_m2": lb_min,
            "sampled_min_dose_j_m2": ub,
            "relative_gap": gap,
            "triangles_evaluated": evaluated,
            "scale": scale,
            "position_error_m": 0.0,
        },
    )


def _dosed_region(views: sight.ViewSet, xy: FloatArray, room: Region, lamp: LampModel) -> BaseGeometry:
    """The part of the room some stop ``xy`` sees outside its shadow disc."""
    vis = np.array([shapely.Polygon(views.polygon_ring_xy(i)) for i in range(views.n_views)], dtype=object)
    lit = shapely.difference(vis, circumscribed_disc(xy, lamp.shadow_radius_m))
    return shapely.intersection(shapely.union_all(lit), room)


def _branch_and_bound(
    views: sight.ViewSet, t_s: FloatArray, tri: FloatArray, lamp: LampModel, settings: PlanSettings,
    progress: Progress | None,
) -> tuple[float, float, float, int, int]:
    """Bounds on the least dose (J/m^2) over the triangles ``tri`` under dwell ``t_s``,
    splitting the dimmest until the relative gap is ``bnb_gap`` or the budget of
    triangles is spent: ``(certified lower bound, sampled upper bound, gap, triangles
    evaluated, iterations)``."""
    closed_lb: list[FloatArray] = []
    evaluated = 0
    ub = math.inf
    gap = math.inf
    lb_min = 0.0
    iterations = 0
    while tri.size:
        iterations += 1
        lb, cen = _bnb_bounds(views, t_s, tri, lamp)
        evaluated += len(tri)
        ub = min(ub, float(cen.min()))
        lb_open = float(lb.min())
        lb_min = min([lb_open] + [float(c.min()) for c in closed_lb if c.size])
        gap = (ub - lb_min) / ub if ub > 0 else math.inf
        notify(progress, "bnb", min(1.0, evaluated / settings.bnb_max_triangles))
        log.info("bnb iteration %d: %d triangles, min dose in [%.2f, %.2f] J/m^2", iterations, len(tri), lb_min, ub)
        if gap <= settings.bnb_gap or evaluated >= settings.bnb_max_triangles:
            break
        split = lb < ub * (1 - settings.bnb_gap)
        closed_lb.append(lb[~split])
        order = np.argsort(lb[split], kind="stable")
        cap = max(1, min(len(order), (settings.bnb_max_triangles - evaluated) // 2))
        todo = tri[split][order[:cap]]
        rest = tri[split][order[cap:]]
        if rest.size:
            closed_lb.append(lb[split][order[cap:]])
        tri = _split_longest(todo)
    return lb_min, ub, gap, evaluated, iterations
