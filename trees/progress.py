"""Mission progress: what has been delivered, stop by stop, and every event with its cause.

:class:`MissionProgress` is the one record of a run's dose accounting. Behaviours change
it only through its methods, and every change is passed to a :class:`ProgressSink`
(the run journal), so a crash loses nothing that was recorded and a resume continues
from it. Delivered dwell is recorded as the stop's *running total* (not an increment),
so replaying a journal can never count a second twice.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

log = logging.getLogger(__name__)

#: A dwell within this much of its end is complete (float sums of tick intervals).
DWELL_EPS_S = 1e-9
#: Consecutive dwell poses closer than this are one place (merged in :meth:`StopProgress.dwell_poses`).
SAME_PLACE_M = 1e-3


@dataclass(frozen=True)
class PoseRecord:
    """The robot's map pose during a dwell, as journalled: at ``t_s`` (mission clock),
    when the stop had ``delivered_s`` of credited dwell. ``why``: ``lamp_on`` (the lamp
    confirmed on at the stop), ``periodic`` (every :data:`trees.tour.POSE_PERIOD_S` of
    credited dwell), ``moved`` (the pose changed mid-dwell), ``end`` (dwell complete),
    ``interrupted`` (lamp off before the end: a hazard, a skip, shutdown)."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    delivered_s: float
    why: str

    def to_json(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "x": self.x_m, "y": self.y_m, "yaw": self.yaw_rad,
                "delivered_s": self.delivered_s, "why": self.why}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PoseRecord:
        return cls(t_s=float(d["t_s"]), x_m=float(d["x"]), y_m=float(d["y"]), yaw_rad=float(d.get("yaw", 0.0)),
                   delivered_s=float(d["delivered_s"]), why=str(d.get("why", "")))


@dataclass(frozen=True)
class DwellPose:
    """A place the robot dwelt at and the credited dwell spent there."""

    x_m: float
    y_m: float
    yaw_rad: float | None
    dwell_s: float
    records: int = 1  # journalled pose records merged into this place

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"x": self.x_m, "y": self.y_m}
        if self.yaw_rad is not None:
            out["yaw"] = self.yaw_rad
        out["dwell_s"] = self.dwell_s
        out["records"] = self.records
        return out


class Outcome(enum.StrEnum):
    """How a mission ended. The outcome journalled and reported is a text that starts
    with its kind, then the details (``"partial: 2 stop(s) skipped"``, ``"aborted by
    operator"``, ``"interrupted by SIGTERM"``): build it with :meth:`text`, read the kind
    back with :meth:`of` (``mission.runner.exit_code_for`` maps kinds to exit codes)."""

    COMPLETE = "complete"  #: every stop dosed as planned
    #: everything the plan could dose was dosed; the rest no stop can dose (the plan said so)
    COMPLETE_EXCEPT_NOT_DOSEABLE = "complete except not doseable"
    PARTIAL = "partial"  #: stops skipped, dose short, or back to the dock on a low battery
    ABORTED = "aborted"  #: for safety, by the operator, preflight, no plan, a failed tree
    INTERRUPTED = "interrupted"  #: stopped (a signal, a crash) before the mission's end

    def text(self, detail: str | None = None, *, sep: str = ": ") -> str:
        """The outcome text: the kind, then ``sep`` and ``detail`` when given
        (``Outcome.PARTIAL.text("2 stop(s) skipped")`` is ``"partial: 2 stop(s) skipped"``;
        ``sep=" "`` for ``"aborted by operator"``)."""
        return str(self.value) if detail is None else f"{self.value}{sep}{detail}"

    @classmethod
    def of(cls, text: str | None) -> Outcome | None:
        """The kind an outcome text starts with (the whole text, or the kind followed by
        ``:`` or a blank); None for None or a text that starts with no kind."""
        if text is None:
            return None
        for kind in _OUTCOMES_LONGEST_FIRST:
            if text == kind.value or text.startswith((f"{kind.value}:", f"{kind.value} ")):
                return kind
        return None


#: "complete except not doseable: ..." must not be read as "complete".
_OUTCOMES_LONGEST_FIRST: tuple[Outcome, ...] = tuple(sorted(Outcome, key=lambda kind: -len(kind.value)))


class StopStatus(str, enum.Enum):
    PENDING = "pending"
    ACTIVE = "active"  # robot at the stop, dwell in progress (possibly paused)
    DONE = "done"
    SKIPPED = "skipped"  # unreachable after the recovery attempts


@dataclass
class StopProgress:
    index: int  # index into the plan's waypoints
    x_m: float
    y_m: float
    planned_s: float
    delivered_s: float = 0.0
    status: StopStatus = StopStatus.PENDING
    attempts: int = 0
    reason: str = ""
    compensation: bool = False  # added by the compensation pass
    #: The robot's map pose during the dwell, journalled (see :class:`PoseRecord`).
    poses: list[PoseRecord] = field(default_factory=list)
    #: :meth:`to_json`'s last document and what it was made from (see there)
    _json: tuple[tuple[Any, ...], list[PoseRecord], int, dict[str, Any]] | None = field(
        default=None, init=False, repr=False, compare=False)

    @property
    def remaining_s(self) -> float:
        return max(0.0, self.planned_s - self.delivered_s)

    def dwell_poses(self) -> list[DwellPose]:
        """The delivered dwell split over the journalled poses: the credited dwell between
        two consecutive records is spent at the earlier one's pose (a record is made at
        lamp-on, every few seconds of dwell and whenever the pose changes, so the pose
        holds until the next record); what was credited after the last record, at the
        last one's. Dwell credited before the first record (none in a run of this
        version) goes to the first record. Consecutive records at one place are merged.
        A stop with dwell but no record (a journal from before pose records) dwelt at its
        planned point. Places with no dwell are left out."""
        if self.delivered_s <= 0:
            return []
        if not self.poses:
            return [DwellPose(self.x_m, self.y_m, None, self.delivered_s, 0)]
        marks = [min(max(r.delivered_s, 0.0), self.delivered_s) for r in self.poses]
        for k in range(1, len(marks)):  # monotone, whatever a damaged journal says
            marks[k] = max(marks[k], marks[k - 1])
        marks[0] = 0.0
        marks.append(self.delivered_s)
        out: list[DwellPose] = []
        for k, rec in enumerate(self.poses):
            dwell = marks[k + 1] - marks[k]
            if out and math.hypot(rec.x_m - out[-1].x_m, rec.y_m - out[-1].y_m) < SAME_PLACE_M:
                last = out[-1]
                out[-1] = DwellPose(last.x_m, last.y_m, last.yaw_rad, last.dwell_s + dwell, last.records + 1)
            else:
                out.append(DwellPose(rec.x_m, rec.y_m, rec.yaw_rad, dwell, 1))
        return [p for p in out if p.dwell_s > 0]

    def max_offset_m(self) -> float:
        """The largest distance from the planned point of a pose where dwell was credited
        (0 when none)."""
        return max((math.hypot(p.x_m - self.x_m, p.y_m - self.y_m) for p in self.dwell_poses()), default=0.0)

    def to_json(self) -> dict[str, Any]:
        """The stop as the state file and the journal hold it (a new dict each call).

        The state file holds every stop and is rewritten at each durable event, several
        times per stop: rebuilding every stop's pose list each time made a 677-stop dry run
        spend 37 s of its 98 s here. So the document is kept while the stop is unchanged:
        its fields are the same and its pose list is the same list with the same length and
        last record (poses are only appended to it, and a :class:`PoseRecord` is frozen).
        The copy returned shares nothing with the kept one."""
        poses = self.poses
        n = len(poses)  # first: a pose appended meanwhile (another thread) is not in this document
        key = (self.index, self.x_m, self.y_m, self.planned_s, self.delivered_s, self.status, self.attempts,
               self.reason, self.compensation, poses[n - 1] if n else None)
        kept = self._json
        if kept is not None and kept[0] == key and kept[1] is poses and kept[2] == n:
            doc = kept[3]
        else:
            doc = self._document(poses[:n])
            self._json = (key, poses, n, doc)
        return {**doc, "poses": [dict(p) for p in doc["poses"]]}

    def _document(self, poses: list[PoseRecord]) -> dict[str, Any]:
        return {
            "index": self.index,
            "x": self.x_m,
            "y": self.y_m,
            "planned_s": self.planned_s,
            "delivered_s": self.delivered_s,
            "status": self.status.value,
            "attempts": self.attempts,
            "reason": self.reason,
            "compensation": self.compensation,
            "poses": [p.to_json() for p in poses],
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> StopProgress:
        return cls(
            index=int(d["index"]),
            x_m=float(d["x"]),
            y_m=float(d["y"]),
            planned_s=float(d["planned_s"]),
            delivered_s=float(d["delivered_s"]),
            status=StopStatus(d["status"]),
            attempts=int(d.get("attempts", 0)),
            reason=str(d.get("reason", "")),
            compensation=bool(d.get("compensation", False)),
            poses=[PoseRecord.from_json(p) for p in d.get("poses", [])],
        )


class ProgressSink(Protocol):
    """Receives every change (the journal). ``durable`` asks for an fsync now."""

    def record(self, event: str, fields: dict[str, Any], *, durable: bool) -> None: ...


class NullSink:
    def record(self, event: str, fields: dict[str, Any], *, durable: bool) -> None:
        return None


@dataclass
class Interruption:
    cause: str
    start_s: float
    end_s: float | None = None
    stop: int | None = None  # the visit position being dwelt at, if any

    def to_json(self) -> dict[str, Any]:
        return {"cause": self.cause, "start_s": self.start_s, "end_s": self.end_s, "stop": self.stop}


@dataclass
class MissionProgress:
    run_id: str
    plan_hash: str
    stops: list[StopProgress]
    sink: ProgressSink = field(default_factory=NullSink)
    lamp_on_s: float = 0.0
    lamp_on_driving_s: float = 0.0
    warmup_s_total: float = 0.0
    interruptions: list[Interruption] = field(default_factory=list)
    phase: str = "start"
    outcome: str | None = None
    compensation_done: bool = False
    #: What the compensation pass planned and left (budget, extra dwell, the parts it
    #: leaves under-dosed with their cause); None before it ran.
    compensation_summary: dict[str, Any] | None = None
    resumed: int = 0
    #: Stops before this position are done or skipped (statuses only move forward:
    #: pending -> active -> done / skipped), so the search starts here.
    _cursor: int = field(default=0, repr=False, compare=False)

    # -- queries -----------------------------------------------------------------
    def next_stop(self) -> int | None:
        """Visit position of the first stop still owed dose (None when none is)."""
        stops = self.stops
        for pos in range(self._cursor, len(stops)):
            if stops[pos].status in (StopStatus.PENDING, StopStatus.ACTIVE):
                self._cursor = pos
                return pos
        self._cursor = len(stops)
        return None

    @property
    def delivered_total_s(self) -> float:
        return sum(s.delivered_s for s in self.stops)

    @property
    def planned_total_s(self) -> float:
        return sum(s.planned_s for s in self.stops)

    def outside_disc(self, position_error_m: float) -> list[int]:
        """Visit positions of the stops that dwelt (in part) farther than
        ``position_error_m`` from their planned point."""
        return [pos for pos, s in enumerate(self.stops) if s.max_offset_m() > position_error_m + 1e-9]

    def open_interruption(self) -> Interruption | None:
        if self.interruptions and self.interruptions[-1].end_s is None:
            return self.interruptions[-1]
        return None

    # -- changes (each one journalled) -------------------------------------------
    def event(self, event: str, *, durable: bool = True, **fields: Any) -> None:
        self.sink.record(event, fields, durable=durable)

    def set_phase(self, phase: str, now_s: float) -> None:
        if phase != self.phase:
            self.phase = phase
            self.event("phase", t_s=now_s, phase=phase)

    def credit(self, pos: int, dwell_s: float, now_s: float, *, durable: bool = False) -> float:
        """Credit ``dwell_s`` seconds of confirmed lamp-on at visit position ``pos``;
        returns the seconds actually credited (never beyond the planned dwell)."""
        stop = self.stops[pos]
        remaining = stop.remaining_s
        take = min(max(0.0, dwell_s), remaining)
        if take <= 0:
            return 0.0
        if take >= remaining - DWELL_EPS_S:
            take = remaining
            stop.delivered_s = stop.planned_s  # exact: no float residue at the end of a dwell
        else:
            stop.delivered_s += take
        stop.status = StopStatus.ACTIVE
        self.event("credit", durable=durable, t_s=now_s, stop=pos, delivered_s=stop.delivered_s)
        return take

    def record_pose(self, pos: int, now_s: float, x_m: float, y_m: float, yaw_rad: float, why: str, *,
                    delivered_s: float | None = None) -> PoseRecord:
        """Journal the robot's map pose at visit position ``pos`` during its dwell;
        ``delivered_s`` (default: the stop's now) stamps the record with the dwell
        credited when the pose held from."""
        stop = self.stops[pos]
        rec = PoseRecord(t_s=now_s, x_m=float(x_m), y_m=float(y_m), yaw_rad=float(yaw_rad),
                         delivered_s=stop.delivered_s if delivered_s is None else float(delivered_s), why=why)
        stop.poses.append(rec)
        self.event("pose", durable=False, stop=pos, **rec.to_json())
        return rec

    def finish_stop(self, pos: int, now_s: float) -> None:
        stop = self.stops[pos]
        stop.status = StopStatus.DONE
        self.event("stop_done", t_s=now_s, stop=pos, delivered_s=stop.delivered_s)

    def skip_stop(self, pos: int, now_s: float, reason: str) -> None:
        stop = self.stops[pos]
        stop.status = StopStatus.SKIPPED
        stop.reason = reason
        self.event("stop_skipped", t_s=now_s, stop=pos, reason=reason, delivered_s=stop.delivered_s)

    def attempt(self, pos: int, now_s: float, reason: str) -> int:
        stop = self.stops[pos]
        stop.attempts += 1
        self.event("nav_attempt_failed", t_s=now_s, stop=pos, attempt=stop.attempts, reason=reason)
        return stop.attempts

    def add_lamp_time(self, on_s: float, *, driving: bool, warming: bool) -> None:
        self.lamp_on_s += on_s
        if driving:
            self.lamp_on_driving_s += on_s
        if warming:
            self.warmup_s_total += on_s

    def interrupt(self, cause: str, now_s: float, stop: int | None) -> None:
        current = self.open_interruption()
        if current is not None:
            return
        self.interruptions.append(Interruption(cause, now_s, None, stop))
        self.event("interrupted", t_s=now_s, cause=cause, stop=stop)

    def clear_interruption(self, now_s: float) -> None:
        current = self.open_interruption()
        if current is not None:
            current.end_s = now_s
            self.event("interruption_cleared", t_s=now_s, cause=current.cause)

    def add_compensation_stops(self, stops: list[StopProgress], now_s: float,
                               summary: dict[str, Any] | None = None) -> None:
        self.stops.extend(stops)
        self.compensation_done = True
        self.compensation_summary = summary
        extra: dict[str, Any] = {"summary": summary} if summary is not None else {}
        self.event("compensation_planned", t_s=now_s, stops=[s.to_json() for s in stops], **extra)

    def finish(self, outcome: str, now_s: float) -> None:
        """End the mission with ``outcome``, a text from :meth:`Outcome.text`."""
        self.outcome = outcome
        self.event("finished", t_s=now_s, outcome=outcome)
        self.set_phase("finished", now_s)

    def checkpoint(self, now_s: float) -> None:
        self.event("checkpoint", t_s=now_s, state=self.to_json())

    # -- persistence -------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "plan_hash": self.plan_hash,
            "stops": [s.to_json() for s in self.stops],
            "lamp_on_s": self.lamp_on_s,
            "lamp_on_driving_s": self.lamp_on_driving_s,
            "warmup_s_total": self.warmup_s_total,
            "interruptions": [i.to_json() for i in self.interruptions],
            "phase": self.phase,
            "outcome": self.outcome,
            "compensation_done": self.compensation_done,
            "compensation_summary": self.compensation_summary,
            "resumed": self.resumed,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], sink: ProgressSink | None = None) -> MissionProgress:
        progress = cls(
            run_id=str(d["run_id"]),
            plan_hash=str(d["plan_hash"]),
            stops=[StopProgress.from_json(s) for s in d["stops"]],
            sink=sink or NullSink(),
            lamp_on_s=float(d.get("lamp_on_s", 0.0)),
            lamp_on_driving_s=float(d.get("lamp_on_driving_s", 0.0)),
            warmup_s_total=float(d.get("warmup_s_total", 0.0)),
            interruptions=[
                Interruption(i["cause"], i["start_s"], i.get("end_s"), i.get("stop"))
                for i in d.get("interruptions", [])
            ],
            phase=str(d.get("phase", "start")),
            outcome=d.get("outcome"),
            compensation_done=bool(d.get("compensation_done", False)),
            compensation_summary=d.get("compensation_summary") if isinstance(d.get("compensation_summary"), dict)
            else None,
            resumed=int(d.get("resumed", 0)),
        )
        return progress
