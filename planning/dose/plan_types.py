"""What the dose planner is asked and what it answers: :class:`PlanSettings`,
:class:`DosePlan`, the methods' names (:data:`METHODS`), the types every stage of it
shares and its progress reports. :mod:`planning.dose.planner` is the public entry.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from planning.dose.lamp import LampModel
from planning.errors import InputError, PlanningError

FloatArray = NDArray[np.float64]
#: a room or reachable region, as :func:`planning.dose.planner.plan_dose` takes them
Region = shapely.Polygon | shapely.MultiPolygon
Progress = Callable[[str, float], None]

METHODS = ("pessimistic", "lower-bound", "point", "naive", "bnb")


class EmptyRoomError(PlanningError):
    """The room or the reachable region has no area, or holds no candidate stop."""


@dataclass(frozen=True)
class PlanSettings:
    """What to plan and how finely.

    ``eps_m``: stop lattice spacing; ``room_eps_m``: room-cell spacing; ``walls``: also
    dose the lowest wall points (pieces of ``room_eps_m``); ``lb_eps_m`` and
    ``lb_min_eps_m``: initial and finest stop-cell size of the lower bound;
    ``refine_levels``: times the stops in use get neighbours at half their spacing;
    ``search``: once the rows have converged, also look for better stops on a lattice
    of ``search_eps_m`` (default ``eps_m / 4``) over the whole reachable region, at most
    ``search_batch`` new candidates per pass (see :meth:`.floor.Floor.search`);
    ``open_room``: when the first rows of the LP show an open room (nearly every stop
    doses nearly every cell), price only every other lattice point each way and add
    candidates along the reachable region's boundary (every half lattice spacing, no
    closer than ``position_error_m``), and bound the search's candidates (see
    :meth:`.generation.Generation._open_room`); False plans it as any other room.
    ``max_rounds``: constraint-generation rounds before giving up; ``rows_per_round``:
    rows added per round at most; ``violation_tol``: relative dose shortfall tolerated
    before a row counts as violated; ``bnb_gap``: relative gap at which branch and bound
    stops; ``bnb_max_triangles``: its budget of triangles evaluated;
    ``lb_time_budget_s``: the lower bound's wall time, checked each time its pricing
    converges (inside a round too): the best bound so far is returned, valid, with
    ``stats["stopped_at_time_budget"]`` set.

    ``max_cell_dwell_s`` (``pessimistic``; default None: no limit): a floor cell that no
    candidate stop alone could dose within this dwell is not a constraint of the plan:
    on a scan, a cell in a nook seen whole only from a few distant stops can otherwise
    force days of dwell by itself. Such cells are reported (``stats["costly_cells"]``,
    ``"costly_area_m2"``, ``"costly_parts"``) and are in the claim only where the plan
    doses them anyway. Only cells that bind the plan are tested (by LP duality the
    others cost nothing), each against its exact value from every candidate stop.

    ``position_error_m`` (``delta``): how far from its planned point the robot may really
    dwell (arrival tolerance plus localisation error). ``pessimistic`` and
    ``lower-bound`` plan each stop as the disc of that radius (see
    :func:`.irradiance.cell_irradiance`); 0 plans for a robot that stops exactly on the point. The
    other methods plan for exact stops (``DosePlan.stats["position_error_m"]`` says what
    a plan honours). It must stay below ``lamp.robot_radius_m``: the disc has to lie
    inside the room, which a stop in the reachable region guarantees only then.
    Candidate stops stay where they were (in the reachable region, the robot radius
    from walls) and the disc is not clipped: the bound is taken over the whole disc, a
    part of it the robot cannot enter included, so it holds wherever in the disc the
    robot really stops (clipping to the reachable region could only make it cheaper,
    never safer).
    """

    method: str = "pessimistic"
    eps_m: float = 0.2
    room_eps_m: float = 0.025
    lamp: LampModel = field(default_factory=LampModel)
    walls: bool = False
    lb_eps_m: float = 0.2
    lb_min_eps_m: float = 0.025
    max_rounds: int = 60
    rows_per_round: int = 3000
    violation_tol: float = 1e-9
    bnb_gap: float = 1e-3
    bnb_max_triangles: int = 50_000
    lb_time_budget_s: float = 600.0
    refine_levels: int = 0
    search: bool = True
    search_eps_m: float | None = None
    search_batch: int = 200
    open_room: bool = True
    seed: int = 0
    position_error_m: float = 0.0
    max_cell_dwell_s: float | None = None
    #: Cap on the memory one grid may take while it is built (MiB); None: a quarter of
    #: this machine's memory (:func:`grids.default_max_grid_bytes`). Checked before any
    #: grid is allocated (:func:`.planner.check_grids`); it does not change the plan.
    max_grid_mib: float | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"unknown method; choose one of {', '.join(METHODS)}", field="method", value=self.method)
        for name in ("eps_m", "room_eps_m", "lb_eps_m", "lb_min_eps_m", "violation_tol", "bnb_gap", "lb_time_budget_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise InputError("must be a positive number", field=name, value=value)
        levels = self.refine_levels
        if not (isinstance(levels, int) and not isinstance(levels, bool) and 0 <= levels <= 6):
            raise InputError("must be an integer from 0 to 6", field="refine_levels", value=self.refine_levels)
        for name in ("max_rounds", "rows_per_round", "bnb_max_triangles", "search_batch"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise InputError("must be a positive integer", field=name, value=value)
        for flag in ("search", "open_room"):
            if not isinstance(getattr(self, flag), bool):
                raise InputError("must be true or false", field=flag, value=getattr(self, flag))
        if self.search_eps_m is not None and not (
            isinstance(self.search_eps_m, (int, float)) and not isinstance(self.search_eps_m, bool)
            and math.isfinite(self.search_eps_m) and 0 < self.search_eps_m <= self.eps_m
        ):
            raise InputError(
                "must be a positive number no larger than eps_m, or None (eps_m / 4)", field="search_eps_m",
                value=self.search_eps_m
            )
        if self.lb_min_eps_m > self.lb_eps_m:
            raise InputError("must not exceed lb_eps_m", field="lb_min_eps_m", value=self.lb_min_eps_m)
        if not isinstance(self.lamp, LampModel):
            raise InputError("must be a LampModel", field="lamp", value=self.lamp)
        if not isinstance(self.walls, bool):
            raise InputError("must be true or false", field="walls", value=self.walls)
        cap = self.max_cell_dwell_s
        if cap is not None and not (
            isinstance(cap, (int, float)) and not isinstance(cap, bool) and math.isfinite(cap) and cap > 0
        ):
            raise InputError(
                "must be a positive number of seconds, or None (no limit)", field="max_cell_dwell_s", value=cap
            )
        mib = self.max_grid_mib
        if mib is not None and not (
            isinstance(mib, (int, float)) and not isinstance(mib, bool) and math.isfinite(mib) and mib > 0
        ):
            raise InputError("must be a positive number of MiB, or None (a quarter of the machine's memory)",
                             field="max_grid_mib", value=mib)
        delta = self.position_error_m
        if not (
            isinstance(delta, (int, float)) and not isinstance(delta, bool) and math.isfinite(delta)
            and 0 <= delta < self.lamp.robot_radius_m
        ):
            raise InputError(
                f"must be a number >= 0 and below the robot radius ({self.lamp.robot_radius_m:g} m)",
                field="position_error_m", value=delta,
            )

    @property
    def search_spacing_m(self) -> float | None:
        """Spacing of the lattice searched for better stops (None: no search)."""
        if not self.search:
            return None
        return float(self.search_eps_m or self.eps_m / 4)


@dataclass(frozen=True)
class DosePlan:
    """A plan (or, with ``is_bound``, a lower bound) and how it was obtained.

    ``claimed_coverage_pct``: share of the room floor the method guarantees (pessimistic),
    constrains (point, lower-bound) or certifies (bnb, naive). ``unseen``: room area no
    stop can dose (pessimistic: wholly see and outside its shadow).
    """

    method: str
    stops_xy: FloatArray
    dwell_s: FloatArray
    total_dwell_s: float
    claimed_coverage_pct: float
    unseen: BaseGeometry
    unseen_pct: float
    is_bound: bool
    lower_bound_s: float | None
    solve_s: float
    eps_m: float
    room_eps_m: float
    iterations: int
    stats: dict[str, Any]
    #: floor cells left out of the plan by ``max_cell_dwell_s`` and not dosed anyway
    left_out: BaseGeometry = field(default_factory=shapely.Polygon)


def notify(progress: Progress | None, stage: str, fraction: float) -> None:
    if progress is not None:
        progress(stage, float(min(max(fraction, 0.0), 1.0)))
