"""The mission's compensation pass: from the run's progress (stops skipped, dwells whose
pose left the stop's disc, the dose delivered at the poses where it was) to
:func:`planning.dose.compensate.plan_compensation`, within the budget the config and the
battery allow."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mission.config import MissionConfig
from mission.plan import lamp_model
from mission.report import dwell_points
from planning.dose.compensate import (
    CompensationPlan,
    compensation_budget_s,
    plan_compensation,
)
from trees.context import MissionPlan
from trees.progress import MissionProgress, StopStatus

__all__ = ["compensation_budget", "make_compensator"]


def compensation_budget(cfg: MissionConfig, progress: MissionProgress,
                        reach_s: float | None) -> tuple[float, str]:
    """The compensation pass's cap on extra dwell and what sets it: the smaller of
    ``planner.compensation_max_s`` (default a share of the plan's dwell) and a share of
    the battery's reach (:func:`planning.dose.compensate.compensation_budget_s`)."""
    plan_s = sum(s.planned_s for s in progress.stops if not s.compensation)
    return compensation_budget_s(plan_s, cfg.planner.compensation_max_s, reach_s,
                                 setting="planner.compensation_max_s")


def make_compensator(cfg: MissionConfig, reach_s: Callable[[], float | None] = lambda: None,
                 ) -> Callable[[MissionProgress, MissionPlan], CompensationPlan]:
    lamp = lamp_model(cfg)
    planner = cfg.planner
    delta = cfg.position_error_m

    def compensate(progress: MissionProgress, plan: MissionPlan) -> CompensationPlan:
        reached = [s for s in progress.stops if s.status is StopStatus.DONE]
        skipped = [s for s in progress.stops if s.status is StopStatus.SKIPPED]
        outside_pos = [pos for pos in progress.outside_disc(delta) if progress.stops[pos].status is StopStatus.DONE]
        outside = [progress.stops[pos] for pos in outside_pos]
        # the dose delivered so far, at the poses where it was delivered
        points = dwell_points(progress, plan.room)
        faulty_pos = [pos for pos, s in enumerate(progress.stops) if s.status is StopStatus.SKIPPED] + outside_pos
        theirs = np.isin(points.stop, faulty_pos)
        budget_s, budget_from = compensation_budget(cfg, progress, reach_s())
        return plan_compensation(
            plan.room,
            reached_xy=np.array([[s.x_m, s.y_m] for s in reached]).reshape(-1, 2),
            delivered_s=points.dwell_s,
            delivered_xy=points.xy,
            skipped_xy=np.array([[s.x_m, s.y_m] for s in skipped]).reshape(-1, 2),
            outside_xy=np.array([[s.x_m, s.y_m] for s in outside]).reshape(-1, 2),
            lamp=lamp,
            room_eps_m=planner.room_eps_m,
            position_error_m=delta,
            faulty_planned_s=np.array([s.planned_s for s in skipped + outside]),
            faulty_pose_xy=points.xy[theirs],
            faulty_pose_s=points.dwell_s[theirs],
            max_extra_s=budget_s,
            budget_from=budget_from,
        )

    return compensate
