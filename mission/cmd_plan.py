"""``uvc plan MAP.yaml|ROOM.geojson -o DIR``: an audited dose plan with its route.

Loads the room (a map_server YAML, its room picked by ``--seed X,Y``, ``--zone F`` or
the largest region; or a GeoJSON room polygon used as given), plans stops and dwell
times (``--method``, default ``pessimistic``: the guaranteed plan), orders them into a
geodesic tour from ``--start`` (default: a point of the reachable region), audits the
dose independently (``--no-audit`` skips it) and writes ``plan.json``,
``waypoints.csv``, ``dose.png`` and ``route.png`` into DIR. A summary goes to stdout,
the progress of the long stages to stderr.

A room from a map is planned on its free cells as scanned (every free cell of the
selected region gets dose rows; sight is blocked by every occupied or unknown cell,
specks too); the simplified outline is drawn for reference. The summary gives the
audited coverage of the free cells, of the cells some stop can dose, and where the
rest (not doseable) lies.

Stops are robust to ``--position-error-m`` (default 0.15 m: the robot's arrival
tolerance 0.1 m plus its localisation error 0.05 m): the dose holds wherever the robot
stands within that distance of the planned point.

``uvc plan --compare ...`` plans the same room on the same grids with ``naive``,
``pessimistic``, ``pessimistic`` at position error 0 (row ``delta=0``) and
``lower-bound`` (at the same position error as ``pessimistic``) and prints them side
by side, with each plan's ratio to the lower bound and what robustness costs in dwell;
with ``-o DIR`` each row's files go to ``DIR/METHOD/`` (``DIR/delta0/`` for delta=0).

With ``--rooms FILE|auto`` (a rooms file of ``uvc map rooms``, or the map segmented now)
and ``--seed X,Y`` or ``--room LABEL``, the room planned is that room of the floor. With
``--rooms`` alone every room of the floor is planned, in parallel (``--jobs N`` workers
of a local process pool, default the CPU count; or on a Ray cluster, ``--ray ADDRESS``):
each into ``DIR/LABEL/``, a room whose saved plan has the same hash is not planned again
(cached), and ``DIR/floor.json`` and ``DIR/floor.png`` sum the floor up; a table of the
rooms goes to stdout (:mod:`mission.plan_floor`). A room that fails is a row with its
error, the others are planned; the exit code is then 4.

Coordinates are map-frame metres; a negative one needs the ``=`` form
(``--start=-1.5,2``). Bad input (files, fields, values, X,Y pairs) is one line on
stderr and exit code 3; a planning failure (nothing reachable, nothing to dose, solver)
exit code 4.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import re
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from mission.config import RobotSection
from mission.errors import CliError
from mission.exitcodes import ExitCode
from mission.plan_summary import CompareRow, compare_lines, summary_lines
from planning.dose.grids import GridTooLarge
from planning.dose.lamp import LampModel
from planning.dose.planner import METHODS, PlanSettings
from planning.errors import InputError, PlanningError
from planning.maps.simplify import SIMPLIFY_MODES
from planning.pipeline import LoadedRoom, PlanRequest, PlanResult, RoomSpec, load_room, make_plan, summary
from planning.planfile import write_plan
from planning.route.planner import MotionLimits

log = logging.getLogger(__name__)

#: Arguments argparse takes as values, not options: negative numbers and X,Y pairs.
_NEGATIVE_VALUE = re.compile(r"^-\d+$|^-\d*\.\d+$|^-\d*\.?\d*(e[-+]?\d+)?,")

#: The rows ``--compare`` prints, in order: (label, method, position error 0?).
COMPARE_ROWS: tuple[tuple[str, str, bool], ...] = (
    ("naive", "naive", False),
    ("pessimistic", "pessimistic", False),
    ("delta=0", "pessimistic", True),
    ("lower-bound", "lower-bound", False),
)
#: Where ``--compare -o DIR`` writes each row's files (under DIR).
COMPARE_DIRS: dict[str, str] = {"delta=0": "delta0"}
#: ``--position-error-m`` default: the robot's arrival tolerance plus its localisation
#: error (the mission config's defaults, ``robot.arrival_tolerance_m`` and
#: ``robot.localisation_error_m``; 0.1 + 0.05 m).
DEFAULT_POSITION_ERROR_M: float = float(RobotSection.model_fields["arrival_tolerance_m"].default) + float(
    RobotSection.model_fields["localisation_error_m"].default
)

_DEFAULTS = PlanSettings()
_LIMITS = MotionLimits()
_SPEC = RoomSpec(source=Path("."))


# ------------------------------------------------------------------ progress on stderr
def progress_bar(fraction: float, width: int) -> str:
    """``[###---]  50%``: a bar of ``width`` characters for ``fraction`` (0 to 1) done."""
    filled = int(round(fraction * width))
    return f"[{'#' * filled}{'-' * (width - filled)}] {100 * fraction:3.0f}%"


class StageProgress:
    """Progress of the planning stages, for the ``progress`` callback of :func:`make_plan`.

    On a terminal (``tty``) one line is redrawn in place with ``\\r``: the stage, a bar of
    its fraction done and the seconds spent in it; a finished stage keeps its line.
    Otherwise (a pipe, a log file) each stage gets one line when it ends, with its time.
    A new stage name ends the previous stage; :meth:`close` ends the last one. A stage
    last reported complete (fraction 1) ended at that report and the next one started
    then (the planner reports some stages only when they are done); otherwise it ends
    when the next one is first reported.
    """

    def __init__(
        self,
        stream: TextIO,
        *,
        tty: bool | None = None,
        prefix: str = "",
        width: int = 24,
        min_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream
        self.tty = bool(stream.isatty()) if tty is None else tty
        self.prefix = prefix
        self.width = width
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._stage: str | None = None
        self._fraction = 0.0
        self._started = 0.0
        self._last_at = 0.0
        self._drawn_at = -math.inf
        self._drawn_len = 0

    def __call__(self, stage: str, fraction: float) -> None:
        now = self.clock()
        if stage != self._stage:
            start = self._end_time(now)
            self._finish(start)
            self._stage, self._started, self._drawn_at = stage, start, -math.inf
        self._fraction = min(max(float(fraction), 0.0), 1.0) if math.isfinite(fraction) else 0.0
        self._last_at = now
        if self.tty and (now - self._drawn_at >= self.min_interval_s or self._fraction >= 1.0):
            self._draw(now)

    def close(self) -> None:
        """End the current stage (its line is completed); the progress can be reused."""
        self._finish(self._end_time(self.clock()))
        self._stage = None

    def _end_time(self, now: float) -> float:
        if self._stage is not None and self._fraction >= 1.0:
            return self._last_at
        return now

    def _line(self, now: float) -> str:
        return f"{self.prefix}{self._stage:<12} {progress_bar(self._fraction, self.width)} {now - self._started:7.1f} s"

    def _draw(self, now: float) -> None:
        line = self._line(now)
        pad = " " * max(0, self._drawn_len - len(line))
        self.stream.write("\r" + line + pad)
        self.stream.flush()
        self._drawn_at, self._drawn_len = now, len(line)

    def _finish(self, now: float) -> None:
        if self._stage is None:
            return
        if self.tty:
            self._draw(now)
            self.stream.write("\n")
        else:
            self.stream.write(f"{self.prefix}{self._stage}: {now - self._started:.2f} s\n")
        self.stream.flush()
        self._drawn_len = 0


# ------------------------------------------------------------------ argument values
def parse_xy(text: str | None, option: str) -> tuple[float, float] | None:
    """``"X,Y"`` (map metres) to a pair; one-line :class:`InputError` naming ``option``."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError(text)
        x, y = (float(p) for p in parts)
    except ValueError:
        raise InputError("expected X,Y: two numbers in map metres, e.g. 1.5,-2", field=option, value=text) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError("coordinates must be finite numbers", field=option, value=text)
    return (x, y)


def parse_positive(text: str, option: str) -> float:
    """A finite number > 0; one-line :class:`InputError` naming ``option``."""
    try:
        value = float(text)
    except ValueError:
        raise InputError("expected a number", field=option, value=text) from None
    if not (math.isfinite(value) and value > 0):
        raise InputError("must be a positive number", field=option, value=text)
    return value


def _parse_edge_levels(text: str, option: str = "--audit-edge-levels") -> int:
    """A whole number from 0 to the audit's limit; one-line :class:`InputError`."""
    from planning.dose.audit import MAX_EDGE_LEVELS

    try:
        value = int(text)
    except ValueError:
        raise InputError("expected a whole number", field=option, value=text) from None
    if not 0 <= value <= MAX_EDGE_LEVELS:
        raise InputError(f"must be from 0 to {MAX_EDGE_LEVELS}", field=option, value=text)
    return value


def parse_position_error(text: str, robot_radius_m: float, option: str = "--position-error-m") -> float:
    """A finite number >= 0 and below the robot radius; one-line :class:`InputError`."""
    try:
        value = float(text)
    except ValueError:
        raise InputError("expected a number", field=option, value=text) from None
    if not (math.isfinite(value) and 0 <= value < robot_radius_m):
        raise InputError(f"must be a number >= 0 and below the robot radius ({robot_radius_m:g} m)",
                         field=option, value=text)
    return value


def request_from_args(args: argparse.Namespace) -> PlanRequest:
    """The :class:`PlanRequest` the command line asks for (every value checked)."""
    source = Path(args.source)
    if args.seed is not None and args.zone is not None:
        raise InputError("give a seed or a zone, not both", field="--seed/--zone")
    if args.closed and args.end is not None:
        raise InputError("a closed tour returns to the start; give no end", field="--end", value=args.end)
    if args.simplify not in SIMPLIFY_MODES:
        raise InputError(f"must be one of {', '.join(SIMPLIFY_MODES)}", field="--simplify", value=args.simplify)
    method = _DEFAULTS.method if args.method is None else args.method
    if method not in METHODS:
        raise InputError(f"unknown method; choose one of {', '.join(METHODS)}", field="--method", value=method)
    robot_radius_m = parse_positive(args.robot_radius_m, "--robot-radius-m")
    lb_min_eps_m = parse_positive(args.lb_min_eps_m, "--lb-min-eps-m")
    room = RoomSpec(
        source=source,
        seed_xy=parse_xy(args.seed, "--seed"),
        zone_path=None if args.zone is None else Path(args.zone),
        tolerance_m=parse_positive(args.tolerance_m, "--tolerance-m"),
        simplify=args.simplify,
        robot_radius_m=robot_radius_m,
        rooms=args.rooms,
        room_label=args.room,
    )
    settings = PlanSettings(
        method=method,
        eps_m=parse_positive(args.eps_m, "--eps-m"),
        room_eps_m=parse_positive(args.room_eps_m, "--room-eps-m"),
        lamp=LampModel(robot_radius_m=robot_radius_m),
        walls=bool(args.walls),
        search=not args.no_search,
        open_room=not args.no_open_room,
        lb_eps_m=max(_DEFAULTS.lb_eps_m, lb_min_eps_m),
        lb_min_eps_m=lb_min_eps_m,
        position_error_m=parse_position_error(args.position_error_m, robot_radius_m),
        max_cell_dwell_s=(
            None if args.max_cell_dwell_s is None else parse_positive(args.max_cell_dwell_s, "--max-cell-dwell-s")
        ),
        max_grid_mib=None if args.max_grid_mib is None else parse_positive(args.max_grid_mib, "--max-grid-mib"),
    )
    return PlanRequest(
        room=room,
        settings=settings,
        start_xy=parse_xy(args.start, "--start"),
        end_xy=parse_xy(args.end, "--end"),
        closed=bool(args.closed),
        limits=replace(_LIMITS, max_speed_mps=parse_positive(args.max_speed_mps, "--max-speed-mps")),
        audit_spacing_m=parse_positive(args.audit_spacing_m, "--audit-spacing-m"),
        audit_edge_levels=_parse_edge_levels(args.audit_edge_levels),
        audit=not args.no_audit,
        as_stopped_audit=bool(args.as_stopped_audit),
    )


def _prepare_out_dir(out: Path) -> None:
    """Create ``out`` (before the planning, so a bad DIR fails in a second, not after)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise CliError(f"{out}: -o: exists and is not a directory", ExitCode.INPUT) from None
    except OSError as err:
        raise CliError(f"{out}: -o: cannot create the directory: {err.strerror or err}", ExitCode.INPUT) from err


def _write(out: Path, result: PlanResult) -> dict[str, Path]:
    try:
        return write_plan(out, result)
    except OSError as err:
        raise CliError(f"{out}: cannot write the plan: {err.strerror or err}", ExitCode.INPUT) from err


# ------------------------------------------------------------------ printing
def _print_files(paths: dict[str, Path], out: TextIO, indent: str = "") -> None:
    print(f"{indent}wrote", file=out)
    for name, path in paths.items():
        print(f"{indent}  {name:<10} {path}", file=out)


#: The options that set the planner's grid spacings, by PlanSettings field.
_GRID_OPTIONS = {"eps_m": "--eps-m", "room_eps_m": "--room-eps-m", "search_eps_m": "--eps-m",
                 "lb_min_eps_m": "--lb-min-eps-m"}


@contextlib.contextmanager
def _option_names() -> Iterator[None]:
    """A grid too large for the memory cap, told with the command line's option names."""
    try:
        yield
    except GridTooLarge as err:
        raise err.renamed(_GRID_OPTIONS, "--max-grid-mib") from None


# ------------------------------------------------------------------ the command
def run_plan(args: argparse.Namespace) -> int:
    if args.compare:
        return run_compare(args)
    if args.out is None:
        raise CliError("plan: -o DIR is required (where the plan files go)", ExitCode.USAGE)
    request = request_from_args(args)
    out = Path(args.out)
    if is_floor(args):
        _prepare_out_dir(out)
        from mission.plan_floor import run_floor

        return run_floor(args, request, out)
    if args.jobs is not None or args.ray is not None:
        raise CliError("plan: --jobs and --ray plan every room of a floor: give --rooms without --seed or --room",
                       ExitCode.USAGE)
    _prepare_out_dir(out)
    progress = StageProgress(sys.stderr)
    try:
        with _option_names():
            result = make_plan(request, progress=progress)
        progress("write", 0.0)
        paths = _write(out, result)
    finally:
        progress.close()
    for line in summary_lines(result):
        print(line)
    _print_files(paths, sys.stdout)
    return ExitCode.OK


def is_floor(args: argparse.Namespace) -> bool:
    """``--rooms`` with neither ``--seed`` nor ``--room``: every room of the floor."""
    return args.rooms is not None and args.seed is None and args.room is None


def run_compare(args: argparse.Namespace) -> int:
    if is_floor(args):
        raise CliError("plan: --compare plans one room; give --room LABEL or --seed X,Y with --rooms",
                       ExitCode.USAGE)
    if args.method is not None:
        raise CliError("plan: --compare runs naive, pessimistic and lower-bound; give no --method", ExitCode.USAGE)
    base = request_from_args(args)
    out = None if args.out is None else Path(args.out)
    if out is not None:
        _prepare_out_dir(out)
    progress = StageProgress(sys.stderr)
    rows: list[CompareRow] = []
    written: dict[str, dict[str, Path]] = {}
    delta = base.settings.position_error_m
    try:
        progress("room", 0.0)
        loaded: LoadedRoom = load_room(base.room)
        progress.close()
        for label, method, at_zero in COMPARE_ROWS:
            if at_zero and delta == 0:
                continue  # the pessimistic row is the delta = 0 plan
            settings = replace(base.settings, method=method, position_error_m=0.0 if at_zero else delta)
            request = replace(base, settings=settings)
            progress.prefix = f"{label}: "
            try:
                with _option_names():
                    result = make_plan(request, progress=progress, loaded=loaded)
            except InputError:
                raise
            except PlanningError as err:
                log.info("%s failed", label, exc_info=True)
                rows.append(CompareRow(label, None, str(err)))
                continue
            finally:
                progress.close()
            rows.append(CompareRow(label, result))
            if out is not None:
                written[label] = _write(out / COMPARE_DIRS.get(label, label), result)
    finally:
        progress.close()
    first = next((r.result for r in rows if r.result is not None), None)
    if first is not None:
        s = summary(first)
        print(
            f"room {first.loaded.room.selection}: {s['room_area_m2']:.2f} m^2"
            + (" of free cells" if first.loaded.is_map else "")
            + f"; stops every {s['eps_m']:g} m, room cells {s['room_eps_m']:g} m"
            + ("" if first.audit is None else f", audit {100 * first.audit.spacing_m:g} cm")
            + f"; position error {delta:g} m"
            + ("" if delta == 0 else " (delta=0: the pessimistic plan at 0; the lower bound at the same delta)")
        )
    for line in compare_lines(rows):
        print(line)
    for method, paths in written.items():
        print(f"{method}:")
        _print_files(paths, sys.stdout, indent="  ")
    return ExitCode.PLANNING if any(r.result is None for r in rows) else ExitCode.OK


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "plan",
        help="plan stops, dwell times and the route for a room; audit the dose",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("source", metavar="MAP.yaml|ROOM.geojson", help="map_server map or GeoJSON room polygon")
    parser.add_argument("-o", "--out", metavar="DIR",
                        help="directory for plan.json, waypoints.csv, dose.png, route.png")
    pick = parser.add_argument_group("room")
    pick.add_argument("--seed", metavar="X,Y", help="a point of the room to plan (map metres)")
    pick.add_argument("--zone", metavar="F", help="GeoJSON polygon selecting the room on a map")
    pick.add_argument("--rooms", metavar="FILE|auto",
                      help="the floor's rooms (a rooms file of uvc map rooms, or auto: the map segmented now); with"
                           " --seed or --room one room of them, else every room of the floor (DIR/LABEL/ each,"
                           " DIR/floor.json, DIR/floor.png)")
    pick.add_argument("--room", metavar="LABEL", help="with --rooms: the room of this label")
    pick.add_argument("--robot-radius-m", metavar="R", default=str(_SPEC.robot_radius_m),
                      help="the robot's radius: stops and paths keep this far from walls"
                           f" (default {_SPEC.robot_radius_m:g})")
    pick.add_argument("--simplify", metavar="S", default=_SPEC.simplify,
                      help=f"room outline simplification on maps: {', '.join(SIMPLIFY_MODES)}"
                           f" (default {_SPEC.simplify})")
    pick.add_argument("--tolerance-m", metavar="T", default=str(_SPEC.tolerance_m),
                      help=f"simplification tolerance (default {_SPEC.tolerance_m:g})")
    dose = parser.add_argument_group("dose")
    dose.add_argument("--method", metavar="M",
                      help=f"{', '.join(METHODS)} (default {_DEFAULTS.method}: guaranteed)")
    dose.add_argument("--eps-m", metavar="E", default=str(_DEFAULTS.eps_m),
                      help=f"candidate stop spacing (default {_DEFAULTS.eps_m:g})")
    dose.add_argument("--room-eps-m", metavar="E", default=str(_DEFAULTS.room_eps_m),
                      help=f"room cell spacing (default {_DEFAULTS.room_eps_m:g})")
    dose.add_argument("--lb-min-eps-m", metavar="E", default=str(_DEFAULTS.lb_min_eps_m),
                      help=f"finest stop cell of the lower bound (default {_DEFAULTS.lb_min_eps_m:g}; cells start at"
                           f" {_DEFAULTS.lb_eps_m:g}, or E if larger): coarser is faster and a weaker bound")
    dose.add_argument("--walls", action="store_true", help="also dose the lowest points of the walls")
    dose.add_argument("--no-search", action="store_true",
                      help="stops on the --eps-m lattice only: no search for better stops on a lattice four times"
                           " finer (faster, more dwell)")
    dose.add_argument("--no-open-room", action="store_true",
                      help="plan an open room (nearly every stop doses nearly every cell) like any other: every"
                           " --eps-m lattice stop and the whole search, not the lattice at twice --eps-m, stops along"
                           " the reachable boundary and a bounded search (much slower)")
    dose.add_argument("--position-error-m", metavar="D", default=f"{DEFAULT_POSITION_ERROR_M:g}",
                      help=f"how far from a planned stop the robot may dwell: the dose holds anywhere within it"
                           f" (default {DEFAULT_POSITION_ERROR_M:g} = arrival tolerance + localisation error;"
                           " >= 0, below the robot radius)")
    dose.add_argument("--max-cell-dwell-s", metavar="S", default=None,
                      help="leave out (and report) the cells no single stop could dose within S seconds: on a scan,"
                           " a nook seen whole only from far can otherwise force days of dwell (default: no limit)")
    dose.add_argument("--max-grid-mib", metavar="MIB",
                      help="refuse spacings whose grids would take more memory than this while built (default: a"
                           " quarter of this machine's memory); checked before anything is allocated")
    dose.add_argument("--audit-spacing-m", metavar="S", default=str(PlanRequest(room=_SPEC).audit_spacing_m),
                      help="audit sample spacing (default 0.02)")
    dose.add_argument("--audit-edge-levels", metavar="N", default=str(PlanRequest(room=_SPEC).audit_edge_levels),
                      help="times the audit cuts its cells in four where the dose crosses the threshold (default 2:"
                           " 2 cm cells down to 5 mm along that edge; 0: none)")
    dose.add_argument("--no-audit", action="store_true", help="skip the independent audit (and dose.png)")
    dose.add_argument("--as-stopped-audit", action="store_true",
                      help="also audit the plan for a robot that stops anywhere within --position-error-m of each"
                           " stop (the worst of 33 poses per stop: about 30 times the audit's time)")
    dose.add_argument("--compare", action="store_true",
                      help="plan naive, pessimistic, pessimistic at position error 0 (delta=0) and lower-bound on"
                           " the same grids; print them side by side")
    floor = parser.add_argument_group("floor (--rooms without --seed or --room)")
    floor.add_argument("--jobs", metavar="N", help="rooms planned at once on the local process pool"
                                                    " (default: the CPU count)")
    floor.add_argument("--ray", metavar="ADDRESS",
                       help="plan the rooms on a Ray cluster: HOST:PORT, ray://HOST:PORT, auto, or local (start one"
                            " here with --jobs CPUs); needs the cluster extra: pip install 'uvc-mission[cluster]'")
    route = parser.add_argument_group("route")
    route.add_argument("--start", metavar="X,Y",
                       help="where the robot starts (default: a point of the reachable region)")
    route.add_argument("--end", metavar="X,Y", help="where the tour ends (default: at the last stop)")
    route.add_argument("--closed", action="store_true", help="return to the start")
    route.add_argument("--max-speed-mps", metavar="V", default=str(_LIMITS.max_speed_mps),
                       help=f"driving speed limit (default {_LIMITS.max_speed_mps:g})")
    # "--start -1.5,2" is a value, not an option: let argparse see X,Y pairs with a
    # leading minus like the negative numbers it already accepts after an option.
    if hasattr(parser, "_negative_number_matcher"):
        parser._negative_number_matcher = _NEGATIVE_VALUE
    parser.set_defaults(func=run_plan)
