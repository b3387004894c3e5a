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

from planning.planfile import write_json_atomic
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
class Recovered:
    progress: MissionProgress
    clean: bool
    seq: int
    replayed: int
    torn_line: bool


def read_state(run_dir: Path) -> dict[str, Any] | None:
    path = Path(run_dir) / STATE
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as err:
        raise JournalError(f"{path}: unreadable state file: {err}") from err


def recover(run_dir: Path) -> Recovered | None:
    """The progress of the last run in ``run_dir`` (None when there was none)."""
    state = read_state(run_dir)
    if state is None:
        return None
    try:
        progress = MissionProgress.from_json(state)
        seq = int(state.get("seq", 0))
        clean = bool(state.get("clean", False))
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
        raise JournalError(f"{Path(run_dir) / STATE}: damaged state ({type(err).__name__}: {err})") from err
    replayed = 0
    torn = False
    path = Path(run_dir) / JOURNAL
    if path.exists():
        lines = path.read_text(encoding="utf-8").split("\n")
        for n, text in enumerate(lines):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                if n >= len(lines) - 2:  # the last written line, cut by the crash
                    torn = True
                    log.warning("%s: dropped a torn last line (crash during a write)", path)
                    continue
                raise JournalError(f"{path}: line {n + 1} is not JSON") from None
            try:
                if int(line.get("seq", 0)) <= seq:
                    continue
                _apply(progress, line)
                seq = int(line["seq"])
            except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
                raise JournalError(f"{path}: line {n + 1} is damaged ({type(err).__name__}: {err})") from err
            replayed += 1
            clean = bool(line.get("clean", False)) if line.get("event") == "journal_closed" else False
    return Recovered(progress=progress, clean=clean, seq=seq, replayed=replayed, torn_line=torn)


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
            for mine, theirs in zip(progress.stops, fresh.stops):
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
