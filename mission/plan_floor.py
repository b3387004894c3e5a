"""``uvc plan FLOOR.yaml --rooms FILE|auto -o DIR``: every room of a floor planned in parallel.

The command line side of :mod:`planning.floorplan`: the progress of each room on stderr
(:class:`FloorProgress`), the floor summary table on stdout (:func:`floor_table`), the
exit code (0; 4 when a room failed; 3 for bad input, before anything is planned; 130
when interrupted: workers terminated, no partial room folder left).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TextIO

from mission.cmd_plan import progress_bar
from mission.errors import CliError
from mission.exitcodes import ExitCode
from planning.errors import InputError
from planning.floorplan import RoomRow, floor_totals, plan_floor
from planning.pipeline import PlanRequest


class FloorProgress:
    """Each room's stage and fraction on ``stream``.

    On a terminal: one line per finished room (planned, cached or failed, with its time)
    and, below them, a block redrawn in place (ANSI cursor moves) with a bar per room
    being planned (its stage, fraction and seconds) and a count of the rooms done. Not
    on a terminal (a pipe, a log file): the finished rooms' lines only.
    """

    def __init__(self, stream: TextIO, total: int | None = None, *, tty: bool | None = None,
                 width: int = 20, min_interval_s: float = 0.2,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.stream = stream
        self.tty = bool(stream.isatty()) if tty is None else tty
        self.total = total
        self.width = width
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._running: dict[str, tuple[str, float, float]] = {}  # label -> stage, fraction, started at
        self._done = 0
        self._drawn_lines = 0
        self._drawn_at = -math.inf

    def start(self, labels: list[str]) -> None:
        self.total = len(labels)

    def progress(self, label: str, stage: str, fraction: float) -> None:
        started = self._running.get(label, ("", 0.0, self.clock()))[2]
        self._running[label] = (stage, min(max(fraction, 0.0), 1.0), started)
        if self.tty and self.clock() - self._drawn_at >= self.min_interval_s:
            self._redraw()

    def done(self, row: RoomRow) -> None:
        self._running.pop(row.label, None)
        self._done += 1
        line = finished_line(row)
        if self.tty:
            self._clear()
            self.stream.write(line + "\n")
            self._redraw()
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self._clear()
            self.stream.flush()

    def _clear(self) -> None:
        if self._drawn_lines:
            self.stream.write(f"\x1b[{self._drawn_lines}F\x1b[J")
            self._drawn_lines = 0

    def _redraw(self) -> None:
        now = self.clock()
        self._clear()
        lines = []
        for label, (stage, fraction, started) in self._running.items():
            lines.append(f"  {label:<12} {stage:<10} {progress_bar(fraction, self.width)} {now - started:7.1f} s")
        total = "?" if self.total is None else str(self.total)
        lines.append(f"  {self._done}/{total} rooms done")
        self.stream.write("".join(line + "\n" for line in lines))
        self.stream.flush()
        self._drawn_lines, self._drawn_at = len(lines), now


def finished_line(row: RoomRow) -> str:
    """The one line of a finished room."""
    if row.status == "failed":
        return f"{row.label}: failed after {row.job_s:.1f} s: {row.error}"
    what = f"{row.stops} stops, {row.dwell_s:,.0f} s dwell"
    if row.status == "cached":
        return f"{row.label}: cached ({what})"
    return f"{row.label}: planned in {row.job_s:.1f} s ({what})"


def _num(value: float | int | None, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


TABLE_HEADER = (f"{'room':<12} {'area m^2':>9} {'stops':>6} {'dwell s':>10} {'claimed %':>10} {'audited %':>10} "
                f"{'solve s':>8}  status")


def floor_table(rows: Sequence[RoomRow]) -> list[str]:
    """The floor summary: a row per room (area, stops, dwell, claimed and audited
    coverage, solve time, planned / cached / failed with its error) and a total row
    (coverages weighted by area, over the rooms not failed)."""
    lines = [TABLE_HEADER]
    for r in rows:
        status = r.status if r.error is None else f"failed: {r.error}"
        lines.append(f"{r.label:<12} {_num(r.area_m2, '.2f'):>9} {_num(r.stops, 'd'):>6} {_num(r.dwell_s, ',.0f'):>10}"
                     f" {_num(r.coverage_pct, '.2f'):>10} {_num(r.audited_coverage_pct, '.2f'):>10}"
                     f" {_num(r.solve_s, '.1f'):>8}  {status}")
    t = floor_totals(rows)
    counts = f"{t['planned']} planned, {t['cached']} cached, {t['failed']} failed"
    lines.append(f"{'total':<12} {_num(t['area_m2'], '.2f'):>9} {t['stops']:>6d} {_num(t['dwell_s'], ',.0f'):>10}"
                 f" {_num(t['coverage_pct'], '.2f'):>10} {_num(t['audited_coverage_pct'], '.2f'):>10}"
                 f" {_num(t['solve_s'], '.1f'):>8}  {counts}")
    return lines


#: A cell whose dwell (by the LP duals) is at least this share of the floor's is named
#: under the floor table.
FLOOR_DEAREST_SHARE = 0.10


def dearest_lines(rows: Sequence[RoomRow]) -> list[str]:
    """The cells that carry a large share of the whole floor's dwell (each room's dearest
    cell, by the LP duals, when it holds at least :data:`FLOOR_DEAREST_SHARE` of the
    floor's dwell), dearest first: a nook seen whole only from a few far stops can make a
    floor's night, and ``--max-cell-dwell-s`` is the user's way to trade it."""
    total = sum(r.dwell_s or 0.0 for r in rows if r.status != "failed")
    cells = sorted(((float(r.dearest["dwell_s"]), r.label, r.dearest) for r in rows
                    if r.status != "failed" and r.dearest is not None), key=lambda c: -c[0])
    out = []
    for dwell_s, label, c in cells:
        if total <= 0 or dwell_s < FLOOR_DEAREST_SHARE * total:
            break
        what = f"{1e4 * float(c['area_m2']):.1f} cm^2" if c.get("kind") == "floor" else "wall piece"
        out.append(f"dearest cell: {label} ({float(c['x']):.2f}, {float(c['y']):.2f}), {what}:"
                   f" {100 * dwell_s / total:.0f} % of the floor's dwell ({dwell_s:,.0f} s by the LP duals);"
                   f" dosed whole from {c['stops_seeing']} of {c['candidate_stops']} candidate stops"
                   " (--max-cell-dwell-s S leaves such cells out of the plan, reported)")
    return out


def parse_jobs(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        value = int(text)
    except ValueError:
        raise InputError("expected a whole number of workers", field="--jobs", value=text) from None
    if value < 1:
        raise InputError("must be at least 1", field="--jobs", value=text)
    return value


def run_floor(args: argparse.Namespace, request: PlanRequest, out: Path) -> int:
    """Plan every room of the floor; print the table and the files; 4 if a room failed."""
    if args.compare:
        raise CliError("plan: --compare plans one room; give --room LABEL or --seed X,Y with --rooms",
                       ExitCode.USAGE)
    jobs = parse_jobs(args.jobs)
    progress = FloorProgress(sys.stderr)
    try:
        result = plan_floor(request, out, jobs=jobs, ray_address=args.ray, on_progress=progress.progress,
                            on_done=progress.done, on_start=progress.start)
    except OSError as err:
        raise CliError(f"{out}: cannot write the floor plan: {err.strerror or err}", ExitCode.INPUT) from err
    finally:
        progress.close()
    print(f"floor {request.room.source}: {len(result.rows)} rooms of {request.room.rooms},"
          f" on a {result.executor}, {result.wall_s:.1f} s")
    for line in floor_table(result.rows) + dearest_lines(result.rows):
        print(line)
    print("wrote")
    for name, path in result.files.items():
        print(f"  {name:<10} {path}")
    print(f"  rooms      {out}{os.sep}LABEL{os.sep} (plan.json, waypoints.csv, dose.png, route.png)")
    return ExitCode.PLANNING if result.failed else ExitCode.OK
