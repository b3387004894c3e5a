"""The previous run of a run directory, and what it means for this one (start-up step 3
of :mod:`mission.runner`).

After an unclean end a new start is refused unless it resumes the interrupted run
(``--resume``, or a headless start under the explicit unattended resume policy) or
starts afresh (``--ack-unclean``). A previous run that owes nothing a resume would keep
(it finished but was stopped before its journal was closed, or it credited no dose) is
archived and the run starts afresh. Damaged journal lines or state files are set aside
first (:func:`mission.journal.set_aside`). Every refusal names the command that gets
past it.
"""

from __future__ import annotations

import datetime as _dt
import logging
import os
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from mission.errors import RunRefused
from mission.exitcodes import ExitCode
from mission.journal import Recovered, recover, set_aside
from trees.context import MissionPlan
from trees.progress import MissionProgress, StopProgress, StopStatus

__all__ = ["PreviousRun", "StartFlags"]

log = logging.getLogger(__name__)

#: The files of a run that a new run archives to ``history/RUN_ID/``.
RUN_FILES: tuple[str, ...] = ("journal.jsonl", "state.json", "report.json", "dose.png")


@dataclass(frozen=True)
class StartFlags:
    """How this run was asked to start (the ``uvc run`` flags that decide)."""

    resume: bool
    ack_unclean: bool
    headless: bool
    #: the explicit unattended resume policy applies (headless, ``safety.unattended`` and
    #: ``safety.unattended_resume = "resume"``)
    resumes_unattended: bool


@dataclass(frozen=True)
class _Previous:
    """The previous run as recovered, and what kind of end it had."""

    rec: Recovered
    progress: MissionProgress
    unclean: bool
    #: it credited no dose (a failed start, or stopped before its first dwell)
    nothing_delivered: bool
    #: it finished (its outcome is journalled) but was stopped before its journal closed
    finished_unclosed: bool


class PreviousRun:
    """Decides, from the run directory, the progress this run starts with.

    ``command(*flags, headless=None)`` gives the ``uvc run`` line a refusal names;
    ``note`` and ``warn`` tell the operator (``warn`` reaches a cron log too);
    ``rebuild_report(progress, plan)`` writes the missing report of a finished run.
    After :meth:`progress_for`, :attr:`resume_seq` is the journal's seq to continue and
    :attr:`resumed` how this run resumed (None: a fresh run)."""

    def __init__(self, run_dir: Path, flags: StartFlags, *, config_path: Path,
                 command: Callable[..., str], note: Callable[[str], None], warn: Callable[[str], None],
                 rebuild_report: Callable[[MissionProgress, MissionPlan], None]) -> None:
        self.run_dir = run_dir
        self.flags = flags
        self.config_path = config_path
        self._command = command
        self._note = note
        self._warn = warn
        self._rebuild_report = rebuild_report
        #: the journal's last seq when resuming (the resumed run continues it)
        self.resume_seq = 0
        #: how this run resumed an interrupted one (journalled in ``run_started``); None: a fresh run
        self.resumed: dict[str, Any] | None = None
        #: damage found in this run directory's journal or state and set aside
        #: (``journal_repaired`` lines, see :func:`mission.journal.set_aside`); in the report
        self.journal_recovery: list[dict[str, Any]] = []
        self._damage_note = ""

    # -- the decision ---------------------------------------------------------------
    def progress_for(self, plan: MissionPlan) -> MissionProgress:
        """The progress this run starts with: the interrupted run's (resumed) or a fresh
        one; raises :class:`RunRefused` when neither is allowed."""
        rec = self._recover()
        if rec is None:
            if self.flags.resume:
                self._nothing_to_resume()
            return self._fresh_progress(plan)
        if rec.progress is None:
            return self._damaged_beyond_repair(plan)
        prev = self._classify(rec, rec.progress)
        auto = (prev.unclean and not self.flags.resume and not self.flags.ack_unclean and not prev.nothing_delivered
                and not prev.finished_unclosed and self.flags.resumes_unattended)
        if self.flags.resume or auto:
            return self._resume(prev, plan, auto=auto)
        self._refuse_or_tell(prev)
        self._archive(prev.progress.run_id)
        if prev.finished_unclosed:
            self._rebuild_report(prev.progress, plan)
        return self._fresh_progress(plan)

    def _recover(self) -> Recovered | None:
        """The previous run of this run directory; damaged files are set aside first
        (renamed, never deleted) and the directory recovered from what precedes the
        damage (see :mod:`mission.journal`)."""
        rec = recover(self.run_dir)
        if rec is not None and rec.damage:
            found = [d for d in rec.damage if not d.torn]
            rec = set_aside(self.run_dir, rec)  # logs a warning per damaged file
            if found:
                self._damage_note = "; ".join(d.describe() for d in found) + " (set aside, see journal_repaired)"
        if rec is not None:
            self.journal_recovery = [dict(r) for r in rec.repairs]
        return rec

    def _damaged_beyond_repair(self, plan: MissionPlan) -> MissionProgress:
        """The state file is damaged and the journal holds no base to rebuild it from."""
        if not self.flags.ack_unclean:
            raise RunRefused(
                f"{self.run_dir}: the previous run's state file is damaged and its journal cannot rebuild it"
                " (kept aside: see the journal_repaired lines of journal.jsonl); nothing can be resumed;"
                " start afresh with"
                f" `{self._command('--ack-unclean')}`", ExitCode.REFUSED)
        self._archive(f"unknown-{_dt.datetime.now():%Y%m%dT%H%M%S}")
        return self._fresh_progress(plan)

    @staticmethod
    def _classify(rec: Recovered, progress: MissionProgress) -> _Previous:
        unclean = not rec.clean
        # a run that credited no dose (a failed start, or stopped before its first dwell)
        # owes nothing a resume would keep: a fresh start delivers the same plan
        nothing_delivered = progress.outcome is None and not any(
            s.delivered_s > 0 or s.status in (StopStatus.DONE, StopStatus.SKIPPED) for s in progress.stops)
        # a run that finished (its outcome is journalled) but was stopped before its
        # journal was closed (killed while it wrote its report): nothing left to resume
        finished_unclosed = unclean and progress.outcome is not None
        return _Previous(rec, progress, unclean, nothing_delivered, finished_unclosed)

    def _resume(self, prev: _Previous, plan: MissionPlan, *, auto: bool) -> MissionProgress:
        """Continue the interrupted run (``--resume``, or ``auto``: a plain headless start
        under the unattended resume policy, as the cron line is)."""
        rec, progress = prev.rec, prev.progress
        if rec.clean or progress.outcome is not None:
            self._nothing_to_resume()
        if progress.plan_hash != plan.plan_hash:
            what = "" if not auto else (
                f" (the interrupted run {progress.run_id} cannot be resumed under"
                " safety.unattended_resume: its plan is not the one the inputs give now)")
            raise RunRefused(
                f"{self.run_dir}: the interrupted run used plan {progress.plan_hash}, the inputs now give"
                f" {plan.plan_hash}{what}; start afresh with `{self._command('--ack-unclean')}`", ExitCode.REFUSED)
        if self.flags.headless and not self.flags.resumes_unattended:
            raise RunRefused(
                "resuming an interrupted run unattended needs safety.unattended = true and"
                f" safety.unattended_resume = \"resume\" in {self.config_path}; or resume it attended, from a"
                f" terminal: `{self._command('--resume', headless=False)}`", ExitCode.REFUSED)
        progress.resumed += 1
        for stop in progress.stops:
            if stop.status is StopStatus.ACTIVE:
                stop.status = StopStatus.PENDING
        owed = sum(s.remaining_s for s in progress.stops if s.status is StopStatus.PENDING)
        self.resume_seq = rec.seq
        self.resumed = {
            "by": "unattended policy" if auto else "--resume",
            "owed_s": owed,
            "delivered_s": progress.delivered_total_s,
            "previous_error": rec.last_error,
        }
        if auto:
            # said in the cron log too (warnings reach stderr): the night after a fault
            why = f" ({rec.last_error})" if rec.last_error else ""
            self._warn(f"the previous run {progress.run_id} ended uncleanly{why} with"
                       f" {progress.delivered_total_s:.0f} s of {progress.planned_total_s:.0f} s delivered:"
                       f" resuming it automatically (safety.unattended_resume = \"resume\"): {owed:.0f} s of"
                       " dwell still owed; lamp off until armed again (preflight, clear time, countdown)")
        else:
            self._note(f"resuming run {progress.run_id}: {owed:.0f} s of dwell still owed;"
                       " lamp off until confirmed")
        return progress

    def _nothing_to_resume(self) -> NoReturn:
        raise RunRefused(f"{self.run_dir}: nothing to resume (no interrupted run); start a new run with"
                         f" `{self._command()}`", ExitCode.REFUSED)

    def _refuse_or_tell(self, prev: _Previous) -> None:
        """A fresh start after this previous run: say why it owes nothing, or refuse it
        when it was interrupted owing dose (unless ``--ack-unclean``)."""
        rec, progress = prev.rec, prev.progress
        if self.flags.ack_unclean or not prev.unclean:
            return
        if prev.finished_unclosed:
            self._warn(f"the previous run {progress.run_id} finished ({progress.outcome}) but was stopped"
                       " before its journal was closed: nothing to resume, starting afresh (its files are archived)")
            return
        if prev.nothing_delivered:
            why = f" ({rec.last_error})" if rec.last_error else ""
            self._note(f"the previous run {progress.run_id} ended before any dose was delivered{why}:"
                       " nothing to resume, starting afresh (its files are archived)")
            return
        why = f", {rec.last_error}" if rec.last_error else ""
        if self._damage_note:
            why += f"; damaged: {self._damage_note}"
        if self.flags.headless:
            # without the unattended resume policy a headless run cannot resume it
            how = (f" continue it attended, from a terminal, with `{self._command('--resume', headless=False)}`"
                   f" (or let the headless run resume it by itself: safety.unattended_resume = \"resume\" in"
                   f" {self.config_path}) or start afresh with `{self._command('--ack-unclean')}`")
        else:
            how = (f" continue it with `{self._command('--resume')}` or start afresh with"
                   f" `{self._command('--ack-unclean')}`")
        raise RunRefused(
            f"{self.run_dir}: the previous run {progress.run_id} ended uncleanly"
            f" ({progress.delivered_total_s:.0f} s of {progress.planned_total_s:.0f} s delivered{why});"
            + how, ExitCode.REFUSED)

    # -- the files ------------------------------------------------------------------
    def _fresh_progress(self, plan: MissionPlan) -> MissionProgress:
        run_id = _dt.datetime.now().strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:6]
        stops = [
            StopProgress(index=k, x_m=float(x), y_m=float(y), planned_s=float(t))
            for k, ((x, y), t) in enumerate(zip(plan.stops_xy, plan.dwell_s, strict=True))
        ]
        return MissionProgress(run_id=run_id, plan_hash=plan.plan_hash, stops=stops)

    def _archive(self, run_id: str) -> None:
        """Move the previous run's files to history/RUN_ID/ (nothing is deleted)."""
        dest = self.run_dir / "history" / run_id
        dest.mkdir(parents=True, exist_ok=True)
        for name in RUN_FILES:
            src = self.run_dir / name
            if src.exists():
                os.replace(src, dest / name)
