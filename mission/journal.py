"""The run journal: an append-only JSON-lines log plus an atomically replaced state file.

``RUN_DIR/journal.jsonl``: one JSON object per line, ``seq`` numbered, each event of
the run with its cause. Durable events (lamp switching, interruptions, stops done or
skipped, phase changes) are flushed and ``fsync``'d before the call returns;
dwell credits are batched and made durable at least every ``checkpoint_s`` of mission
time and at every durable event.

``RUN_DIR/state.json``: the full :class:`~trees.progress.MissionProgress` plus
``clean`` (false while a run is going) and ``seq`` (the last journal line it
includes). It is written to a temporary file, fsync'd, and renamed over the old one,
so it is always complete. After a crash, :func:`recover` loads it and replays the
journal lines after its ``seq``; credits carry the stop's running total, so a replay
never counts a second twice. ``pose`` lines (the robot's map pose during a dwell, see
:class:`trees.progress.PoseRecord`) are appended to their stop's poses; the state file
holds those before its ``seq``, so each is kept exactly once and a resumed run adds to
them. A torn last line (the crash hit mid-write) is dropped and
reported.

Each journal opens with a ``journal_opened`` line holding the whole progress at that
moment, so the journal alone can rebuild the run when ``state.json`` is lost or damaged.
``seq`` continues across a resume (the resumed run's journal appends after the last
line), so a later recovery skips exactly the lines its state file already holds.

Damage (a line that is not JSON or cannot be replayed, a ``state.json`` that cannot be
read) never stops a run directory for good: :func:`recover` keeps everything before the
first damaged line and reports the damage; :func:`set_aside` then renames the damaged
files (``NAME.damaged-STAMP``, never deleted), rewrites the journal as the lines that
were recovered plus a ``journal_repaired`` line saying what was lost, and writes a new
``state.json`` from what is known. The lines after a damaged one are not replayed (they
stay in the damaged copy): the dose they recorded is owed again, never credited twice.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from planning.atomicfile import write_json_atomic
from trees.progress import MissionProgress, PoseRecord, StopProgress, StopStatus

log = logging.getLogger(__name__)

JOURNAL = "journal.jsonl"
STATE = "state.json"


class JournalError(Exception):
    """The run directory's journal or state cannot be read or written."""


class Journal:
    """Implements :class:`trees.progress.ProgressSink` on a run directory.

    Every event is written and flushed to the operating system before ``record``
    returns, so a crash of this process (even SIGKILL) loses nothing recorded. The
    ``fsync`` calls that protect against power loss, and the state-file rewrite, run
    on a writer thread: a slow disk (seen here: 0.5 s per fsync under load) must not
    stall the control loop and trip the lamp watchdog. ``sync(wait=True)`` and
    ``close`` wait for the writer.
    """

    def __init__(self, run_dir: Path, *, seq: int = 0) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / JOURNAL
        self.state_path = self.run_dir / STATE
        self.seq = seq
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8")
        self.progress: MissionProgress | None = None
        self.clean = False
        self.fsyncs = 0
        #: The loop and the watchdog thread both record events.
        self._lock = threading.RLock()
        self._pending: dict[str, Any] | None = None  # latest state doc waiting for the writer
        self._wake = threading.Condition(threading.Lock())
        self._idle = threading.Event()
        self._idle.set()
        self._closing = False
        self._error: BaseException | None = None
        self._writer = threading.Thread(target=self._write_loop, name="journal-writer", daemon=True)
        self._writer.start()

    def attach(self, progress: MissionProgress) -> None:
        """Journal this progress from now on; writes the state file at once, so a run
        that has started always leaves one behind."""
        self.progress = progress
        progress.sink = self
        # the whole progress as this journal starts: the base a recovery rebuilds from
        # when the state file is lost or damaged
        self.record("journal_opened", {"state": progress.to_json()}, durable=False)
        self.sync(wait=True)

    # -- ProgressSink ------------------------------------------------------------
    def record(self, event: str, fields: dict[str, Any], *, durable: bool) -> None:
        with self._lock:
            if self._fh is None:
                raise JournalError(f"{self.path}: journal is closed")
            self.seq += 1
            line = {"seq": self.seq, "wall": round(time.time(), 3), "event": event, **fields}
            self._fh.write(json.dumps(line, separators=(",", ":")) + "\n")
            self._fh.flush()
            if durable:
                self.sync()

    def sync(self, *, wait: bool = False) -> None:
        """Make everything recorded so far durable (journal fsync, then the state file),
        on the writer thread; ``wait`` blocks until it is done."""
        with self._lock:
            if self._fh is None:
                return
            self._fh.flush()
            doc = self.progress.to_json() if self.progress is not None else None
            if doc is not None:
                doc["clean"] = self.clean
                doc["seq"] = self.seq
            with self._wake:
                self._pending = doc if doc is not None else {}
                self._idle.clear()
                self._wake.notify()
        if wait:
            self._idle.wait()
            if self._error is not None:
                raise JournalError(f"{self.path}: {self._error}") from self._error

    def _write_loop(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closing:
                    self._wake.wait()
                doc, self._pending = self._pending, None
                if doc is None and self._closing:
                    self._idle.set()
                    return
            try:
                fh = self._fh
                if fh is not None and not fh.closed:
                    os.fsync(fh.fileno())
                    self.fsyncs += 1
                if doc:
                    write_json_atomic(self.state_path, doc)
            except (OSError, ValueError) as err:  # reported on the next waiting sync / close
                self._error = err
                log.error("journal writer: %s", err)
            with self._wake:
                if self._pending is None:
                    self._idle.set()

    def write_state(self) -> None:
        self.sync(wait=True)

    def close(self, *, clean: bool) -> None:
        """Record the end, make everything durable, stop the writer, close the file."""
        with self._lock:
            if self._fh is None:
                return
            self.clean = clean
            self.record("journal_closed", {"clean": clean}, durable=False)
        self.sync(wait=True)
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._writer.join(timeout=30.0)
        with self._lock:
            if self._fh is not None:
                self._fh.close()
                self._fh = None


@dataclass(frozen=True)
class Damage:
    """A damaged file found by :func:`recover`: ``file`` (``journal.jsonl`` or
    ``state.json``), the 1-based ``line`` of the journal (None for the state file), what
    is wrong, and how many journal lines from there on were not replayed."""

    file: str
    line: int | None
    reason: str
    dropped_lines: int = 0
    #: a torn last line: the crash cut the write (expected after a kill; nothing after it)
    torn: bool = False

    def describe(self) -> str:
        where = self.file if self.line is None else f"{self.file} line {self.line}"
        lost = f"; {self.dropped_lines} line(s) from there on not replayed" if self.dropped_lines else ""
        return f"{where}: {self.reason}{lost}"


@dataclass(frozen=True)
class Recovered:
    """What a run directory tells of its last run. ``progress`` is None when nothing can
    be known (the state file is damaged and the journal holds no ``journal_opened``
    line to rebuild from): only a fresh start is possible then."""

    progress: MissionProgress | None
    clean: bool
    seq: int
    replayed: int
    torn_line: bool
    #: damage found now (empty for an intact run directory); see :func:`set_aside`
    damage: tuple[Damage, ...] = ()
    #: ``journal_repaired`` lines of the journal: damage found and set aside before
    repairs: tuple[dict[str, Any], ...] = ()
    #: the error the last run ended with (``run_ended`` / ``start_failed``), if any
    last_error: str | None = None
    #: the journal lines recovered (their text, in order), for :func:`set_aside`
    good_lines: tuple[str, ...] = ()


def read_state(run_dir: Path) -> dict[str, Any] | None:
    """The state file's document (None when there is none); a file that cannot be read
    or is not a JSON object is a :class:`JournalError`."""
    path = Path(run_dir) / STATE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise JournalError(f"{path}: unreadable state file: {err}") from err
    if not isinstance(doc, dict):
        raise JournalError(f"{path}: unreadable state file: not a JSON object")
    return doc


_DAMAGE = (KeyError, TypeError, ValueError, IndexError, AttributeError)


def _state_progress(state: dict[str, Any], path: Path) -> tuple[MissionProgress, int, bool]:
    try:
        progress = MissionProgress.from_json(state)
        return progress, int(state.get("seq", 0)), bool(state.get("clean", False))
    except _DAMAGE as err:
        raise JournalError(f"{path}: damaged state ({type(err).__name__}: {err})") from err


def recover(run_dir: Path) -> Recovered | None:
    """The progress of the last run in ``run_dir`` (None when there was none).

    Never raises for damaged content: the state file and the journal lines before the
    first damaged one are replayed, the damage is listed in ``Recovered.damage`` (see
    the module docstring). Changes nothing on disk."""
    run_dir = Path(run_dir)
    state_path = run_dir / STATE
    path = run_dir / JOURNAL
    damage: list[Damage] = []
    progress: MissionProgress | None = None
    seq = 0
    clean = False
    try:
        state = read_state(run_dir)
        if state is not None:
            progress, seq, clean = _state_progress(state, state_path)
    except JournalError as err:
        state = None
        damage.append(Damage(file=STATE, line=None, reason=str(err).split(": ", 1)[-1]))
    if state is None and not damage and not path.exists():
        return None
    if state is None and not damage:
        damage.append(Damage(file=STATE, line=None, reason="missing (the journal is there)"))
    replayed = 0
    torn = False
    repairs: list[dict[str, Any]] = []
    last_error: str | None = None
    good: list[str] = []
    if path.exists():
        try:
            lines = path.read_bytes().decode("utf-8", errors="replace").split("\n")
        except OSError as err:
            lines = []
            damage.append(Damage(file=JOURNAL, line=None, reason=f"unreadable: {err}"))
        if lines and lines[-1] == "":
            lines.pop()  # the newline that ends the last line
        for n, text in enumerate(lines):
            if not text.strip():
                continue
            reason: str | None = None
            try:
                line = json.loads(text)
                if not isinstance(line, dict):
                    raise TypeError("not a JSON object")
                line_seq = int(line.get("seq", 0))
            except (json.JSONDecodeError, ValueError, TypeError) as err:
                reason = "is not JSON" if isinstance(err, json.JSONDecodeError) else f"is damaged ({err})"
            else:
                try:
                    if line.get("event") == "journal_opened" and line_seq > seq:
                        progress = MissionProgress.from_json(line["state"])  # the whole progress then
                    elif line_seq > seq and progress is not None:
                        _apply(progress, line)
                except _DAMAGE as err:
                    reason = f"is damaged ({type(err).__name__}: {err})"
            if reason is not None:
                dropped = 1 + sum(1 for t in lines[n + 1:] if t.strip() and _seq_of(t, default=seq + 1) > seq)
                last = n == len(lines) - 1
                if last and reason == "is not JSON":
                    torn = True
                    log.warning("%s: dropped a torn last line (crash during a write)", path)
                    damage.append(Damage(file=JOURNAL, line=n + 1, reason="torn last line (a crash cut the write)",
                                         dropped_lines=0, torn=True))
                else:
                    damage.append(Damage(file=JOURNAL, line=n + 1, reason=reason, dropped_lines=dropped))
                break
            good.append(text)
            if line.get("event") == "journal_repaired":
                repairs.append({k: v for k, v in line.items() if k not in ("wall",)})
            if line.get("event") in ("run_ended", "start_failed") and line.get("error"):
                last_error = str(line["error"])
            if line_seq <= seq:
                continue
            seq = line_seq
            replayed += 1
            clean = bool(line.get("clean", False)) if line.get("event") == "journal_closed" else False
    if state is None and not good and not any(d.file == JOURNAL for d in damage) and not state_path.exists():
        return None  # a journal created but never written to: no run started here
    if progress is None:
        clean = False
    return Recovered(progress=progress, clean=clean, seq=seq, replayed=replayed, torn_line=torn,
                     damage=tuple(damage), repairs=tuple(repairs), last_error=last_error, good_lines=tuple(good))


def _seq_of(text: str, *, default: int) -> int:
    try:
        return int(json.loads(text).get("seq", default))
    except (json.JSONDecodeError, ValueError, TypeError, AttributeError):
        return default


def _aside(path: Path) -> Path:
    """Rename ``path`` to ``NAME.damaged-STAMP`` beside it (a free name; never overwrites)."""
    stamp = time.strftime("%Y%m%dT%H%M%S")
    dest = path.with_name(f"{path.name}.damaged-{stamp}")
    k = 1
    while dest.exists():
        k += 1
        dest = path.with_name(f"{path.name}.damaged-{stamp}-{k}")
    os.replace(path, dest)
    return dest


def set_aside(run_dir: Path, rec: Recovered) -> Recovered:
    """Keep the damaged files of ``rec`` aside and make the run directory whole again
    from what is known (see the module docstring). Returns the recovery of the repaired
    directory; logs one warning per damaged file."""
    run_dir = Path(run_dir)
    if not rec.damage:
        return rec
    kept: dict[str, str] = {}
    for name in sorted({d.file for d in rec.damage}):
        src = run_dir / name
        if src.exists():
            kept[name] = str(_aside(src))
    seq = rec.seq
    lines = list(rec.good_lines)
    if lines:
        last = json.loads(lines[-1])
        seq = max(seq, int(last.get("seq", 0)))
    for d in rec.damage:
        seq += 1
        entry = {"seq": seq, "wall": round(time.time(), 3), "event": "journal_repaired", "file": d.file,
                 "line": d.line, "reason": d.reason, "dropped_lines": d.dropped_lines, "torn": d.torn,
                 "kept_as": kept.get(d.file)}
        lines.append(json.dumps(entry, separators=(",", ":")))
        how = "kept as " + kept[d.file] if d.file in kept else "nothing to keep"
        if d.torn:
            log.warning("%s: %s; %s", run_dir / d.file, d.reason, how)
        else:
            log.warning("%s: %s; recovered what precedes it, %s", run_dir / d.file, d.describe(), how)
    tmp = run_dir / f".{JOURNAL}.{os.getpid()}.repair.tmp"
    with tmp.open("w", encoding="utf-8") as fh:
        fh.write("".join(t + "\n" for t in lines))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, run_dir / JOURNAL)
    if rec.progress is not None:
        doc = rec.progress.to_json()
        doc["clean"] = rec.clean
        doc["seq"] = seq
        write_json_atomic(run_dir / STATE, doc)
    again = recover(run_dir)
    if rec.progress is None:
        # nothing known (no state, no base line): the repaired journal says what was lost
        repairs = () if again is None else again.repairs
        return Recovered(progress=None, clean=False, seq=seq, replayed=0, torn_line=rec.torn_line,
                         repairs=repairs, last_error=rec.last_error, good_lines=tuple(lines))
    if again is None or again.damage:  # cannot happen: both files were just written whole
        raise JournalError(f"{run_dir}: the repaired journal does not read back")
    return again


def _apply(progress: MissionProgress, line: dict[str, Any]) -> None:
    """Replay one journal line onto a progress record (once per line: ``recover`` skips
    lines at or below the state's ``seq``; ``pose`` lines append)."""
    event = line.get("event")
    stop = line.get("stop")
    if event == "credit" and stop is not None:
        s = progress.stops[stop]
        s.delivered_s = max(s.delivered_s, float(line["delivered_s"]))
        if s.status is StopStatus.PENDING:
            s.status = StopStatus.ACTIVE
    elif event == "pose" and stop is not None:
        progress.stops[stop].poses.append(PoseRecord.from_json(line))
    elif event == "stop_done" and stop is not None:
        s = progress.stops[stop]
        s.delivered_s = max(s.delivered_s, float(line["delivered_s"]))
        s.status = StopStatus.DONE
    elif event == "stop_skipped" and stop is not None:
        s = progress.stops[stop]
        s.status = StopStatus.SKIPPED
        s.reason = str(line.get("reason", ""))
    elif event == "checkpoint":
        state = line.get("state")
        if isinstance(state, dict):
            fresh = MissionProgress.from_json(state)
            # not strict: a checkpoint holds the stops known when it was written (the
            # compensation pass's stops come later); merge the stops both have
            for mine, theirs in zip(progress.stops, fresh.stops, strict=False):
                mine.delivered_s = max(mine.delivered_s, theirs.delivered_s)
                if len(theirs.poses) > len(mine.poses):
                    mine.poses = list(theirs.poses)
            progress.lamp_on_s = max(progress.lamp_on_s, fresh.lamp_on_s)
            progress.lamp_on_driving_s = max(progress.lamp_on_driving_s, fresh.lamp_on_driving_s)
    elif event == "compensation_planned":
        if not progress.compensation_done:
            progress.stops.extend(StopProgress.from_json(d) for d in line.get("stops", []))
            progress.compensation_done = True
            summary = line.get("summary")
            progress.compensation_summary = summary if isinstance(summary, dict) else None
    elif event == "finished":
        progress.outcome = line.get("outcome")
    elif event == "phase":
        progress.phase = str(line.get("phase", progress.phase))
