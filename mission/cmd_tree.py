"""``uvc tree show MISSION.toml [--dot FILE]``: the mission tree, built with no hardware."""

from __future__ import annotations

import argparse
from pathlib import Path

import py_trees

from mission.config import load_config


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tree", help="show the mission's behaviour tree")
    tsub = p.add_subparsers(dest="tree_command", metavar="ACTION", required=True)
    show = tsub.add_parser("show", help="print the tree (no hardware, no planning)")
    show.add_argument("mission", type=Path)
    show.add_argument("--dot", type=Path, help="also write the tree as a Graphviz .dot file")
    show.set_defaults(func=show_tree)


def build_offline_root(mission_path: Path) -> py_trees.behaviour.Behaviour:
    """The tree the mission would run, on sim drivers and an empty plan."""
    from drivers.clock import SimClock
    from drivers.sim.devices import sim_drivers
    from drivers.sim.world import SimWorld
    from mission.plan import lamp_model
    from trees.build import create_root
    from trees.context import Drivers, MissionContext, Operator, SafetyPolicy
    from trees.progress import MissionProgress

    cfg = load_config(mission_path)
    lamp_model(cfg)
    clock = SimClock()
    world = SimWorld(clock)
    d = sim_drivers(world)
    ctx = MissionContext(
        clock=clock,
        drivers=Drivers(drive=d["drive"], lamp=d["lamp"], safety=d["safety"], battery=d["battery"], beacon=d["beacon"]),
        policy=SafetyPolicy(),
        progress=MissionProgress(run_id="offline", plan_hash="", stops=[]),
        operator=Operator(),
    )
    return create_root(ctx, max_hold_s=cfg.safety.max_hold_s)


def show_tree(args: argparse.Namespace) -> int:
    root = build_offline_root(args.mission)
    print(py_trees.display.unicode_tree(root))
    if args.dot is not None:
        graph = py_trees.display.dot_tree(root)
        args.dot.write_text(graph.to_string())
        print(f"wrote {args.dot}")
    return 0
