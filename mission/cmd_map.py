"""``uvc map``: look at a map and the room extracted from it.

``uvc map inspect MAP.yaml|ROOM.geojson [--seed X,Y | --zone F] [--tolerance-m T] -o DIR``
prints a summary (source, selection, area, vertices, holes, fidelity, reachable area and
components, warnings) and writes ``DIR/room.geojson``, ``DIR/reachable.geojson`` and
``DIR/room.png``. With ``--rooms FILE`` (a rooms file) or ``--rooms auto`` (segmented
now) the seed selects the room holding it, and the summary names it.

``uvc map rooms FLOOR.yaml -o DIR [--method morphological|distance|voronoi] [--door-width-m W]``
splits a floor into rooms (:mod:`planning.maps.rooms`), writes ``DIR/rooms.geojson``
and ``DIR/rooms.png`` and prints a table: label, area, floor area, centroid; then the
doors found and the slivers merged.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

from shapely.geometry import mapping

from mission.exitcodes import ExitCode
from planning.errors import InputError
from planning.maps.extract import Reachable, Room, extract_room, polygon_vertex_count, room_from_polygon, room_reachable
from planning.maps.loader import DEFAULT_MAX_PIXELS, load_map, load_room_geojson
from planning.maps.occupancy import OccupancyGrid
from planning.maps.render import render_room, render_rooms
from planning.maps.rooms import (
    METHODS,
    Segmentation,
    room_by_label,
    room_for_seed,
    room_zones,
    segment_rooms,
    write_rooms_geojson,
)
from planning.maps.simplify import SIMPLIFY_MODES

log = logging.getLogger(__name__)

MAP_SUFFIXES = (".yaml", ".yml")
ROOM_SUFFIXES = (".geojson", ".json")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("map", help="inspect maps and rooms", description="Inspect maps and rooms.")
    sub = parser.add_subparsers(dest="map_command", metavar="MAP_COMMAND", required=True)
    inspect = sub.add_parser(
        "inspect",
        help="extract a room from a map (or read it from GeoJSON) and report it",
        description=(
            "Extract a room from a ROS map_server map (MAP.yaml) or read it from a GeoJSON polygon "
            "in map metres (ROOM.geojson); print a summary and write room.geojson, reachable.geojson "
            "and room.png to the output folder."
        ),
    )
    inspect.add_argument("source", metavar="MAP.yaml|ROOM.geojson", help="the map or the room polygon")
    inspect.add_argument("--seed", metavar="X,Y", help="the free region holding this point (map metres)")
    inspect.add_argument("--zone", metavar="FILE", help="clip to this GeoJSON polygon (map metres)")
    inspect.add_argument("--tolerance-m", default="0.1", metavar="T", help="simplification tolerance (default 0.1)")
    inspect.add_argument(
        "--simplify", default="rectilinear", metavar="|".join(SIMPLIFY_MODES),
        help="rectilinear (default), dp (Douglas-Peucker) or none",
    )
    inspect.add_argument("--closing-m", default="0.1", metavar="R", help="closing radius (default 0.1)")
    inspect.add_argument("--min-area-m2", default="0.1", metavar="A", help="smaller holes are filled (default 0.1)")
    inspect.add_argument("--robot-radius-m", default="0.4", metavar="R", help="robot radius (default 0.4)")
    inspect.add_argument("--avoid-unknown", action="store_true", help="keep the robot off unknown cells too")
    inspect.add_argument(
        "--max-pixels", default=str(DEFAULT_MAX_PIXELS), metavar="N",
        help=f"refuse larger images (default {DEFAULT_MAX_PIXELS})",
    )
    inspect.add_argument(
        "--rooms", metavar="FILE|auto",
        help="with --seed: the room of this rooms file (uvc map rooms) holding the seed; auto: segment the map now",
    )
    inspect.add_argument("--room", metavar="LABEL",
                         help="with --rooms FILE: the room of this label (instead of --seed)")
    inspect.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the three files")
    inspect.set_defaults(func=run_inspect)

    rooms = sub.add_parser(
        "rooms",
        help="split a floor map into rooms (rooms.geojson, rooms.png)",
        description=(
            "Split a ROS map_server floor map into rooms (doors and narrow passages cut); write rooms.geojson "
            "(labelled polygons in map metres, editable by hand) and rooms.png to the output folder and print "
            "the rooms."
        ),
    )
    rooms.add_argument("source", metavar="FLOOR.yaml", help="the floor map")
    rooms.add_argument("--method", default="morphological", metavar="|".join(METHODS),
                       help="morphological (default: erosion to the door width), distance (ipa's threshold) or voronoi "
                       "(cuts at the Voronoi graph's narrowest points)")
    rooms.add_argument("--door-width-m", default="1.2", metavar="W",
                       help="passages up to this wide are cut as doors (morphological, voronoi; default 1.2)")
    rooms.add_argument("--min-room-area-m2", default="1.0", metavar="A",
                       help="smaller pieces are merged into a neighbour (default 1.0)")
    rooms.add_argument("--furniture-max-m2", default="4.0", metavar="A",
                       help="obstacles up to this large inside a room are furniture (default 4.0)")
    rooms.add_argument("--closing-m", default="0.1", metavar="R", help="closing radius (default 0.1)")
    rooms.add_argument(
        "--max-pixels", default=str(DEFAULT_MAX_PIXELS), metavar="N",
        help=f"refuse larger images (default {DEFAULT_MAX_PIXELS})",
    )
    rooms.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for rooms.geojson and rooms.png")
    rooms.set_defaults(func=run_rooms)


# -- argument parsing (one-line errors, exit code 3) -----------------------------------


def parse_seed(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError("expected X,Y: two numbers in metres", field="--seed", value=text) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError("expected finite numbers", field="--seed", value=text)
    return x, y


def _number(text: str, flag: str, *, positive: bool = False, minimum: float | None = None) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError("expected a number", field=flag, value=text) from None
    if not math.isfinite(value) or (positive and not value > 0) or (minimum is not None and value < minimum):
        need = "a positive number" if positive else f"a number >= {minimum:g}" if minimum is not None else "finite"
        raise InputError(f"must be {need}", field=flag, value=text)
    return value


def _count(text: str, flag: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputError("expected a whole number", field=flag, value=text) from None
    if value <= 0:
        raise InputError("must be positive", field=flag, value=text)
    return value


# -- the command ------------------------------------------------------------------------


def run_inspect(args: argparse.Namespace) -> int:
    if args.seed is not None and args.zone is not None:
        raise InputError("give one of them, not both", field="--seed/--zone", value=f"{args.seed} / {args.zone}")
    if args.simplify not in SIMPLIFY_MODES:
        raise InputError(f"must be one of {', '.join(SIMPLIFY_MODES)}", field="--simplify", value=args.simplify)
    seed = parse_seed(args.seed) if args.seed is not None else None
    tolerance_m = _number(args.tolerance_m, "--tolerance-m", positive=args.simplify != "none", minimum=0.0)
    closing_m = _number(args.closing_m, "--closing-m", minimum=0.0)
    min_area_m2 = _number(args.min_area_m2, "--min-area-m2", minimum=0.0)
    radius_m = _number(args.robot_radius_m, "--robot-radius-m", positive=True)
    max_pixels = _count(args.max_pixels, "--max-pixels")
    source = Path(args.source)
    suffix = source.suffix.lower()
    grid: OccupancyGrid | None = None
    rooms_arg: str | None = getattr(args, "rooms", None)
    label: str | None = getattr(args, "room", None)
    if label is not None and rooms_arg is None:
        raise InputError("needs --rooms FILE (the rooms the label names)", field="--room", value=label)
    if rooms_arg is not None:
        if (seed is None) == (label is None):
            raise InputError("needs --seed X,Y (the room holding it is taken) or --room LABEL, one of them",
                             field="--rooms", value=rooms_arg)
        if args.zone is not None:
            raise InputError("give one of them, not both", field="--rooms/--zone", value=f"{rooms_arg} / {args.zone}")
    if suffix in MAP_SUFFIXES:
        grid = load_map(source, max_pixels=max_pixels)
        extract_kwargs: dict[str, Any] = {
            "closing_radius_m": closing_m, "min_area_m2": min_area_m2, "simplify": args.simplify,
            "tolerance_m": tolerance_m,
        }
        if rooms_arg is not None:
            zones, rooms_source = room_zones(grid, rooms_arg, closing_m)
            if label is not None:
                room = room_by_label(grid, label, zones, rooms_source=rooms_source, **extract_kwargs)
            else:
                assert seed is not None  # checked above
                room = room_for_seed(grid, seed, zones, rooms_source=rooms_source, **extract_kwargs)
        else:
            zone = load_room_geojson(args.zone) if args.zone is not None else None
            room = extract_room(grid, seed_xy=seed, zone=zone, zone_file=args.zone, **extract_kwargs)
    elif suffix in ROOM_SUFFIXES:
        if rooms_arg is not None:
            raise InputError("--rooms needs a map; the room polygon is used as is", file=source, field="--rooms")
        if args.zone is not None:
            raise InputError("--zone needs a map; the room polygon is used as is", file=source, field="--zone")
        room = room_from_polygon(load_room_geojson(source, seed_xy=seed), source=str(source))
    else:
        raise InputError(
            f"expected a map (.yaml) or a room polygon (.geojson), not {suffix or 'no suffix'}", file=source
        )
    # as `uvc plan` does: the free cells' exact outline eroded (clear of every non-free cell)
    reachable = room_reachable(room, robot_radius_m=radius_m, avoid_unknown=args.avoid_unknown)

    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create the folder: {err.strerror}", file=out, field="--output") from err
    room_file, reach_file, png_file = out / "room.geojson", out / "reachable.geojson", out / "room.png"
    _write_json(room_file, room_feature_collection(room))
    _write_json(reach_file, reachable_feature_collection(reachable))
    render_room(png_file, room.polygon, grid=grid, reachable=reachable.region, seed_xy=room.seed_xy)
    print(summary(room, reachable, source=source, grid=grid))
    print(f"wrote:      {room_file}, {reach_file}, {png_file}")
    return ExitCode.OK


def run_rooms(args: argparse.Namespace) -> int:
    if args.method not in METHODS:
        raise InputError(f"must be one of {', '.join(METHODS)}", field="--method", value=args.method)
    door_m = _number(args.door_width_m, "--door-width-m", positive=True)
    min_room_m2 = _number(args.min_room_area_m2, "--min-room-area-m2", positive=True)
    furniture_m2 = _number(args.furniture_max_m2, "--furniture-max-m2", minimum=0.0)
    closing_m = _number(args.closing_m, "--closing-m", minimum=0.0)
    max_pixels = _count(args.max_pixels, "--max-pixels")
    source = Path(args.source)
    if source.suffix.lower() not in MAP_SUFFIXES:
        raise InputError(f"expected a map (.yaml), not {source.suffix or 'no suffix'}", file=source)
    grid = load_map(source, max_pixels=max_pixels)
    seg = segment_rooms(grid, method=args.method, door_width_m=door_m, min_room_area_m2=min_room_m2,
                        furniture_max_m2=furniture_m2, closing_radius_m=closing_m)
    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"cannot create the folder: {err.strerror}", file=out, field="--output") from err
    rooms_file, png_file = out / "rooms.geojson", out / "rooms.png"
    write_rooms_geojson(rooms_file, seg, map_source=str(source))
    render_rooms(png_file, grid, [(r.label, r.polygon, r.label_xy) for r in seg.rooms])
    print(rooms_table(seg, source=source, grid=grid))
    print(f"wrote:      {rooms_file}, {png_file}")
    return ExitCode.OK


def _method_note(seg: Segmentation) -> str:
    door = seg.parameters["door_width_m"]
    if seg.method == "morphological":
        return f"door width {door:g} m: {seg.seeds} seed(s) eroded up to {seg.threshold_m:.2f} m"
    if seg.method == "distance":
        return f"{seg.seeds} seed(s) at the threshold {seg.threshold_m:.2f} m from walls"
    return f"door width {door:g} m: {seg.seeds} region(s) between the Voronoi cuts"


def rooms_table(seg: Segmentation, *, source: Path, grid: OccupancyGrid) -> str:
    p = seg.parameters
    lines = [
        f"source:     {source} ({grid.width} x {grid.height} px at {grid.resolution_m:g} m)",
        f"method:     {seg.method} ({_method_note(seg)}; {seg.islands_filled} island(s) up to "
        f"{p['furniture_max_m2']:g} m^2 kept as furniture)",
        f"rooms:      {len(seg.rooms)}, {sum(r.floor_area_m2 for r in seg.rooms):.2f} m^2 of floor",
        "",
        f"{'label':<10} {'area m^2':>9} {'floor m^2':>10} {'centroid x':>11} {'centroid y':>11}",
    ]
    for r in seg.rooms:
        lines.append(
            f"{r.label:<10} {r.area_m2:>9.2f} {r.floor_area_m2:>10.2f} "
            f"{r.centroid_xy[0]:>11.2f} {r.centroid_xy[1]:>11.2f}"
        )
    lines.append("")
    for d in seg.doors:
        lines.append(f"door:       {d.rooms[0]} - {d.rooms[1]}, {d.width_m:.2f} m at ({d.xy[0]:.2f}, {d.xy[1]:.2f})")
    for m in seg.merged:
        where = f"merged into {m.into} ({m.reason})" if m.into else f"dropped ({m.reason})"
        lines.append(f"sliver:     {m.area_m2:.3f} m^2 of floor at ({m.xy[0]:.2f}, {m.xy[1]:.2f}) {where}")
    return "\n".join(lines)


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    try:
        path.write_text(json.dumps(doc) + "\n", encoding="utf-8")
    except OSError as err:
        raise InputError(f"cannot write: {err.strerror}", file=path) from err


def room_feature_collection(room: Room) -> dict[str, Any]:
    """The room as a GeoJSON FeatureCollection of one Polygon (map metres)."""
    props: dict[str, Any] = {
        "source": room.source,
        "selection": room.selection,
        "area_m2": room.area_m2,
        "vertices": room.vertex_count,
        "holes": room.hole_count,
        "simplify": room.simplify,
        "tolerance_m": room.tolerance_m,
        "specks_filled": room.specks_filled,
        "warnings": list(room.warnings),
    }
    if room.fidelity is not None:
        f = room.fidelity
        props.update(
            iou=f.iou,
            hausdorff_m=f.hausdorff_m,
            area_gained_m2=f.area_gained_m2,
            area_lost_m2=f.area_lost_m2,
            free_area_m2=f.reference_area_m2,
        )
    feature = {"type": "Feature", "properties": props, "geometry": mapping(room.polygon)}
    return {"type": "FeatureCollection", "features": [feature]}


def reachable_feature_collection(reachable: Reachable) -> dict[str, Any]:
    """One Feature per reachable component, largest first."""
    features = [
        {
            "type": "Feature",
            "properties": {"component": i, "area_m2": float(c.area), "robot_radius_m": reachable.robot_radius_m},
            "geometry": mapping(c),
        }
        for i, c in enumerate(reachable.components)
    ]
    return {"type": "FeatureCollection", "features": features}


def summary(room: Room, reachable: Reachable, *, source: Path, grid: OccupancyGrid | None) -> str:
    if grid is not None:
        src = f"{source} ({grid.width} x {grid.height} px at {grid.resolution_m:g} m)"
    else:
        src = f"{source} (room polygon, used as is)"
    simplified = "as given" if room.fidelity is None else (
        "exact outline" if room.simplify == "none" else f"{room.simplify}, tolerance {room.tolerance_m:g} m"
    )
    lines = [
        f"source:     {src}",
        f"selection:  {room.selection}",
        f"room:       {room.area_m2:.2f} m^2, {room.vertex_count} vertices, {room.hole_count} hole(s) ({simplified})",
    ]
    if room.specks_filled:
        lines.append(
            f"specks:     {room.specks_filled} hole(s) under the minimum area filled ({room.specks_area_m2:.3f} m^2)"
        )
    if grid is not None:
        lines.append(
            f"planned on: the free cells, {room.exact.area:.2f} m^2, {polygon_vertex_count(room.exact)} vertices,"
            f" {len(room.exact.interiors)} hole(s) (every non-free cell, specks included; `uvc plan` doses and"
            " blocks sight on these, the simplified room is drawn)"
        )
    if room.fidelity is not None:
        f = room.fidelity
        lines.append(
            f"fidelity:   IoU {f.iou:.4f}, Hausdorff {f.hausdorff_m:.3f} m, gained {f.area_gained_m2:.2f} m^2, "
            f"lost {f.area_lost_m2:.2f} m^2 ({100 * f.lost_share:.1f} % of {f.reference_area_m2:.2f} m^2 free)"
        )
    areas = ", ".join(f"{a:.2f}" for a in reachable.component_areas_m2[:8])
    more = f", ... ({len(reachable.components) - 8} more)" if len(reachable.components) > 8 else ""
    lines.append(
        f"reachable:  {reachable.area_m2:.2f} m^2 in {len(reachable.components)} component(s) "
        f"(robot radius {reachable.robot_radius_m:g} m{', avoiding unknown' if reachable.avoid_unknown else ''}): "
        f"{areas}{more} m^2"
    )
    lines.extend(f"warning:    {w}" for w in room.warnings)
    return "\n".join(lines)
