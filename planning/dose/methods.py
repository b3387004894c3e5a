"""The planning methods on the floor LP: ``pessimistic`` and ``point``
(:func:`plan_grid_lp`: constraint generation, then the cells no single stop could dose
within ``max_cell_dwell_s`` left out, and the plan's statistics), and ``naive``
(:func:`plan_naive`: one stop, the paper's baseline). The lower bound and branch and
bound build on them (:mod:`planning.dose.lower_bound`, :mod:`planning.dose.bnb`).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose import sight
from planning.dose.cover_lp import InfeasibleError
from planning.dose.coverage import area_parts
from planning.dose.edge import edge_claim
from planning.dose.floor import Floor, unseen_cells
from planning.dose.generation import (
    OPEN_STRIDE,
    GenResult,
    Rows,
    doseable_rows,
    generate,
    ring_spacing_m,
    start_rows,
)
from planning.dose.irradiance import PAIR_BLOCK, point_irradiance
from planning.dose.plan_types import DosePlan, PlanSettings, Progress, Region

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Parts of a cell set listed in a plan's stats, largest first.
PARTS_LISTED = 10


def plan_grid_lp(
    fl: Floor, settings: PlanSettings, progress: Progress | None, *, method: str
) -> tuple[DosePlan, BoolArray, GenResult]:
    """pessimistic (whole cells) or point (cell centres): the plan, the rows it holds to
    the dose and the last constraint generation's result."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(settings.seed)
    rows = _grid_rows(fl, method)
    doseable, witness = doseable_rows(rows, fl.n_stops, rng, progress)
    t1 = time.perf_counter()
    if not np.any(doseable):
        raise InfeasibleError("no room cell can be dosed from any candidate stop (all shadowed or hidden)")
    start = start_rows(fl, rows, doseable)
    gen = generate(
        rows, fl, doseable, witness, start, settings, progress, method,
        refine=method == "pessimistic" and settings.refine_levels > 0,
        search=method == "pessimistic" and fl.search_m is not None,
    )
    n_cells = fl.cells.n_cells
    cap = settings.max_cell_dwell_s if method == "pessimistic" else None
    gen, live, costly, passes = _leave_out_costly(fl, rows, gen, doseable, witness, settings, progress, method, cap)
    # Make every constrained row hold exactly: absorb HiGHS's feasibility tolerance.
    worst = float(gen.dose_ratio[live].min())
    scale = max(1.0, 1.0 / worst) if worst > 0 else 1.0
    t = gen.t * scale
    keep = np.flatnonzero(t > 0)
    costly_idx = np.flatnonzero(costly)
    dosed_anyway = np.zeros(rows.n_rows, dtype=bool)
    if costly_idx.size:
        dosed_anyway[costly_idx] = rows.dose_ratio(t, costly_idx, settings.violation_tol)[costly_idx] >= 1.0
    floor_ok = (live | dosed_anyway)[:n_cells]
    claimed = 100.0 * float(fl.cells.area_m2[floor_ok].sum()) / fl.cells.room_area_m2
    unseen, unseen_pct = unseen_cells(fl, doseable)
    stats = _grid_stats(fl, gen, doseable, keep, scale, t1 - t0)
    if method == "pessimistic":
        edge = edge_claim(fl, t, floor_ok, doseable)
        if edge.area_m2 > 0:
            claimed += 100.0 * edge.area_m2 / fl.cells.room_area_m2
            unseen = _areal(shapely.difference(unseen, edge.claimed))
            unseen_pct = 100.0 * float(unseen.area) / fl.cells.room_area_m2
        stats.update({"edge_cells_split": edge.cells_split, "edge_subcells_tested": edge.subcells_tested,
                      "edge_claimed_m2": edge.area_m2, "edge_s": edge.seconds})
    stats["dearest_cells"] = _dearest(fl, gen, rows)
    left_out: BaseGeometry = shapely.Polygon()
    if cap is not None:
        left_out = _costly_stats(fl, costly_idx, dosed_anyway, cap, passes, stats)
    if fl.walls is not None:
        wall_ok = doseable[n_cells:]
        stats["walls"] = True
        stats["wall_pieces"] = fl.walls.n
        stats["wall_coverage_pct"] = 100.0 * float(fl.walls.length_m[wall_ok].sum()) / float(fl.walls.length_m.sum())
    total = float(t.sum())
    plan = DosePlan(
        method=method,
        stops_xy=fl.stops[keep],
        dwell_s=t[keep],
        total_dwell_s=total,
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=unseen_pct,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=gen.rounds,
        stats=stats,
        left_out=left_out,
    )
    return plan, live, gen


def _areal(geom: BaseGeometry) -> BaseGeometry:
    """The polygons of ``geom`` (a difference of areas can come back as a collection)."""
    if isinstance(geom, (shapely.Polygon, shapely.MultiPolygon)):
        return geom
    parts = [p for p in shapely.get_parts(geom) if isinstance(p, (shapely.Polygon, shapely.MultiPolygon))]
    polys = [q for p in parts for q in shapely.get_parts(p) if not q.is_empty]
    return shapely.MultiPolygon(polys) if polys else shapely.Polygon()


def _grid_rows(fl: Floor, method: str) -> Rows:
    """The LP's rows: whole cells (and wall pieces) for pessimistic, cell centres for point."""
    r = fl.lamp.dose_j_m2
    if method == "pessimistic":
        return Rows(
            fl.n_rows, lambda s_idx, r_idx: fl.block(s_idx, r_idx) / r,
            np.concatenate([fl.cells.area_m2, np.zeros(fl.n_rows - fl.cells.n_cells)]),
            plan_ratio=fl.plan_dose_ratio,
            bound=lambda s_idx, r_idx: fl.block(s_idx, r_idx, bound=True) / r,
        )
    centres = fl.cells.centre_xy

    def block(stop_idx: IntArray, row_idx: IntArray) -> FloatArray:
        return point_irradiance(fl.views, stop_idx, centres[row_idx], fl.lamp) / r

    return Rows(fl.cells.n_cells, block, fl.cells.area_m2)


def _leave_out_costly(
    fl: Floor, rows: Rows, gen: GenResult, doseable: BoolArray, witness: IntArray, settings: PlanSettings,
    progress: Progress | None, method: str, cap: float | None,
) -> tuple[GenResult, BoolArray, BoolArray, int]:
    """With a cap on a cell's dwell (``max_cell_dwell_s``): leave out the binding cells no
    single stop doses within it and plan again, until none is left. Returns the last
    result, the rows the plan holds to the dose, the rows left out and the passes."""
    n_cells = fl.cells.n_cells
    live = doseable.copy()  # the rows the plan holds to the dose
    costly = np.zeros(rows.n_rows, dtype=bool)
    passes = 0
    while cap is not None:
        binding = gen.lp_rows[(gen.duals > 0) & (gen.lp_rows < n_cells)]
        new = _costly_rows(rows, fl.n_stops, np.flatnonzero(gen.t > 0), binding, cap)
        if new.size == 0:
            break
        passes += 1
        costly[new] = True
        live[new] = False
        if not np.any(live):
            raise InfeasibleError(
                f"no room cell can be dosed within max_cell_dwell_s = {cap:g} s from any candidate stop"
            )
        log.info("%d binding cell(s) need more than %g s from any one stop: left out, planning again", new.size, cap)
        # the stops found so far stay candidates; their columns are cached
        again = gen.lp_rows[live[gen.lp_rows]]
        if again.size == 0:
            again = start_rows(fl, rows, live)
        gen = generate(rows, fl, live, witness, again, settings, progress, method, refine=False, search=False)
    return gen, live, costly, passes


def _grid_stats(
    fl: Floor, gen: GenResult, doseable: BoolArray, keep: IntArray, scale: float, doseable_s: float
) -> dict[str, Any]:
    """A grid plan's statistics: its grids, its LP and where the time went."""
    n_cells = fl.cells.n_cells
    lattice_m = fl.lattice_m
    return {
        "n_room_cells": n_cells,
        "n_full_cells": fl.cells.n_full,
        "n_pieces": n_cells - fl.cells.n_full,
        "n_candidate_stops": fl.n_stops,
        "n_grid_stops": fl.n_lattice,
        "n_stops_used": int(keep.size),
        "rows_in_lp": gen.rows_used,
        "rows_doseable": int(doseable.sum()),
        "grid_s": fl.grid_s,
        "views_s": fl.views_s,
        "doseable_s": doseable_s,
        "lp_s": gen.lp_s,
        "lp_solves": gen.lp_solves,
        "rows_s": gen.rows_s,
        "eval_s": gen.eval_s,
        "columns_evaluated": gen.columns_evaluated or len(fl.fine_cols),
        "exact_pairs": gen.exact_pairs,
        "lp_cold_restarts": gen.cold_restarts,
        "search_s": gen.search_s,
        "search_passes": gen.search_passes,
        "n_search_stops": fl.n_searched,
        "open_room": gen.open_room,
        "open_lattice_m": lattice_m * OPEN_STRIDE if gen.open_room else None,
        "ring_spacing_m": ring_spacing_m(lattice_m, fl.delta_m) if gen.open_room else None,
        "n_ring_stops": fl.n_ring,
        "priced_stops": int(np.count_nonzero(gen.priced)),
        "coarse_columns": len(fl.coarse_cols),
        "tolerance_scale": scale,
        "cell_area_error_m2": abs(float(fl.cells.area_m2.sum()) - fl.cells.room_area_m2),
        "position_error_m": fl.delta_m,
        "stops_too_close_for_disc": fl.n_too_close,
        "disc_views": 0 if fl.dviews is None else fl.dviews.n_views,
        "disc_views_s": fl.dviews_s,
    }


def _costly_stats(
    fl: Floor, costly_idx: IntArray, dosed_anyway: BoolArray, cap: float, passes: int, stats: dict[str, Any]
) -> BaseGeometry:
    """The cells left out by ``max_cell_dwell_s`` into ``stats``; returns those the plan
    does not dose anyway (the plan's ``left_out``)."""
    left_out: BaseGeometry = shapely.Polygon()
    left = costly_idx[~dosed_anyway[costly_idx]]
    if left.size:
        left_out = shapely.union_all(fl.cells.geometries(left))
    stats.update({
        "max_cell_dwell_s": cap,
        "costly_passes": passes,
        "costly_cells": int(costly_idx.size),
        "costly_area_m2": float(fl.cells.area_m2[costly_idx].sum()),
        "costly_dosed_anyway_m2": float(fl.cells.area_m2[costly_idx[dosed_anyway[costly_idx]]].sum()),
        "costly_parts": [p.to_json() for p in area_parts(left_out, reachable=fl.reachable)[:PARTS_LISTED]],
    })
    return left_out


def _costly_rows(rows: Rows, n_stops: int, used: IntArray, cand: IntArray, cap_s: float) -> IntArray:
    """The rows of ``cand`` that no candidate stop alone doses within ``cap_s``: whose exact
    dose ratio per second is below ``1 / cap_s`` from every stop. The stops in use settle
    most rows; the rest are tested against every stop whose upper bound could pass."""
    thr = 1.0 / cap_s
    if cand.size == 0:
        return cand
    ok = np.zeros(len(cand), dtype=bool)
    if used.size:
        ok |= rows.block(used, cand).max(axis=0) >= thr
    rest = np.flatnonzero(~ok)
    if rest.size:
        maybe = rows.upper(np.arange(n_stops), cand[rest]) >= thr
        stops = np.flatnonzero(maybe.any(axis=1))
        step = max(1, PAIR_BLOCK // max(1, rest.size))
        for s0 in range(0, len(stops), step):  # blocks of stops, vectorized over rows
            ok[rest] |= (rows.block(stops[s0 : s0 + step], cand[rest]) >= thr).any(axis=0)
    return cand[~ok]


def _dearest(fl: Floor, gen: GenResult, rows: Rows, n: int = 3) -> list[dict[str, Any]]:
    """The rows that cost the plan most dwell, by LP duality: with every requirement 1,
    the total dwell is the sum of the duals, so a row's dual is its share of it. A cell
    seen whole only from a few distant stops can force hours on its own; this says where.
    """
    total = float(gen.duals.sum())
    if not total > 0:
        return []
    out: list[dict[str, Any]] = []
    for i in np.argsort(-gen.duals, kind="stable")[:n]:
        if gen.duals[i] <= 0:
            break
        row = int(gen.lp_rows[i])
        maybe = np.flatnonzero(rows.upper(np.arange(fl.n_stops), np.array([row]))[:, 0] > 0)
        seen = rows.doses(maybe, np.array([row]))[:, 0] if maybe.size else np.zeros(0, dtype=bool)
        if row < fl.cells.n_cells:
            x, y = (float(v) for v in fl.cells.centre_xy[row])
            area, kind = float(fl.cells.area_m2[row]), "floor"
        else:
            if fl.walls is None:
                raise RuntimeError("a wall row without wall pieces")
            w = row - fl.cells.n_cells
            x, y = (float(v) for v in 0.5 * (fl.walls.a_xy[w] + fl.walls.b_xy[w]))
            area, kind = 0.0, "wall"
        out.append({
            "x": x, "y": y, "kind": kind, "area_m2": area,
            "dwell_share": float(gen.duals[i]) / total, "dwell_s": float(gen.duals[i]),
            "stops_seeing": int(seen.sum()), "candidate_stops": int(fl.n_stops),
        })
    return out


def plan_naive(room: Region, reachable: Region, settings: PlanSettings) -> DosePlan:
    lamp = settings.lamp
    p = reachable.representative_point()
    xy = np.array([[p.x, p.y]])
    views = sight.build_views(sight.Boundary.from_polygon(room), xy)
    far = views.farthest_m(0)
    dwell = lamp.dwell_for_dose_s(far)
    vis = shapely.Polygon(views.polygon_ring_xy(0))
    shadow = circumscribed_disc(xy, lamp.shadow_radius_m, sides=1024)[0]  # never under-counts the shadow
    dosed = shapely.intersection(shapely.difference(vis, shadow), room)
    claimed = 100.0 * dosed.area / room.area
    unseen = shapely.difference(room, dosed)
    return DosePlan(
        method="naive",
        stops_xy=xy,
        dwell_s=np.array([dwell]),
        total_dwell_s=float(dwell),
        claimed_coverage_pct=claimed,
        unseen=unseen,
        unseen_pct=100.0 * unseen.area / room.area,
        is_bound=False,
        lower_bound_s=None,
        solve_s=0.0,
        eps_m=settings.eps_m,
        room_eps_m=settings.room_eps_m,
        iterations=0,
        stats={"farthest_visible_m": far, "visible_area_m2": views.polygon_area_m2(0), "position_error_m": 0.0},
    )


def circumscribed_disc(xy: FloatArray, radius_m: float, sides: int = 64) -> NDArray[np.object_]:
    """Regular polygons containing the discs of ``radius_m`` around each point."""
    ang = (np.arange(sides) + 0.5) * 2 * math.pi / sides
    rr = radius_m / math.cos(math.pi / sides)
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) * rr
    pts = xy[:, None, :] + ring[None]
    discs: NDArray[np.object_] = shapely.polygons(pts)
    return discs
