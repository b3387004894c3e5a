"""The mission tree, assembled from small subtree factories.

::

    Root (Parallel: success when the behaviours selector succeeds)
    |-- Sensors                       poll drivers -> blackboard; lamp off at once on a hazard
    `-- Behaviours (Selector, memory=False)
        |-- Safety guard              hazard? -> lamp off, stop, hold
        |-- Finished guard            outcome set? -> lamp off, stopped, idle (never re-arm)
        |-- Abort guard               operator abort? -> lamp off, return, end
        |-- Battery guard             battery low? -> lamp off, dock, end
        |-- Mission (Sequence, memory=True)
        |   |-- Load map and plan
        |   |-- Preflight
        |   |-- Arm (Sequence, memory=True): Clear time -> Confirm -> Countdown
        |   |-- Lamp on (KeepLampOn)
        |   |   `-- Lit (Sequence, memory=True): Warm-up -> Tour -> Compensation plan -> Compensation tour
        |   |-- Lamp off
        |   |-- Return
        |   `-- Report
        `-- Idle                      lamp off, stopped

The tree is built with no I/O (drivers are opened by the runner), so ``uvc tree show``
renders it with no hardware.
"""

from __future__ import annotations

import math

import py_trees
from py_trees.common import ParallelPolicy

from trees.arming import ClearTime, Confirm, Countdown, Preflight
from trees.context import MissionContext
from trees.guards import Idle, abort_guard, battery_guard, finished_guard, safety_guard
from trees.lamp import KeepLampOn, LampInterlock, LampOff, WarmUp
from trees.sensors import ReadSensors
from trees.tour import Compensate, LoadPlan, Report, ReturnHome, visit_stops


def arming(ctx: MissionContext, interlock: LampInterlock) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(
        "Arm", memory=True, children=[ClearTime(ctx), Confirm(ctx), Countdown(ctx, interlock)]
    )


def lit_section(ctx: MissionContext, interlock: LampInterlock) -> py_trees.behaviour.Behaviour:
    lit = py_trees.composites.Sequence(
        "Lit",
        memory=True,
        children=[WarmUp(ctx), visit_stops(ctx), Compensate(ctx), visit_stops(ctx, name="Compensation tour")],
    )
    return KeepLampOn(ctx, interlock, lit)


def mission(ctx: MissionContext, interlock: LampInterlock) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(
        "Mission",
        memory=True,
        children=[
            LoadPlan(ctx),
            Preflight(ctx),
            arming(ctx, interlock),
            lit_section(ctx, interlock),
            LampOff(ctx),
            ReturnHome(ctx),
            Report(ctx),
        ],
    )


def create_root(ctx: MissionContext, *, max_hold_s: float = math.inf) -> py_trees.composites.Parallel:
    interlock = LampInterlock(ctx)
    behaviours = py_trees.composites.Selector(
        "Behaviours",
        memory=False,
        children=[
            safety_guard(ctx, interlock, max_hold_s=max_hold_s),
            finished_guard(ctx),
            abort_guard(ctx),
            battery_guard(ctx),
            mission(ctx, interlock),
            Idle(ctx),
        ],
    )
    return py_trees.composites.Parallel(
        "Root",
        policy=ParallelPolicy.SuccessOnSelected(children=[behaviours], synchronise=False),
        children=[ReadSensors(ctx), behaviours],
    )
