"""Mission outcomes: the kind (:class:`trees.progress.Outcome`) and the text journalled."""

from __future__ import annotations

import pytest

from mission.exitcodes import ExitCode
from mission.runner import OUTCOME_EXIT_CODES, exit_code_for
from trees.progress import Outcome


@pytest.mark.parametrize(
    ("text", "kind", "code"),
    [
        ("complete", Outcome.COMPLETE, ExitCode.OK),
        ("complete except not doseable: 0.120 m^2 in 1 part(s) no stop can dose", Outcome.COMPLETE_EXCEPT_NOT_DOSEABLE,
         ExitCode.OK),
        ("partial: 2 stop(s) skipped", Outcome.PARTIAL, ExitCode.PARTIAL),
        ("partial: battery low, returned to dock", Outcome.PARTIAL, ExitCode.PARTIAL),
        ("aborted by operator", Outcome.ABORTED, ExitCode.ABORTED),
        ("aborted for safety: hazard did not clear within 60 s: door open", Outcome.ABORTED, ExitCode.ABORTED),
        ("aborted: preflight: lamp not ready", Outcome.ABORTED, ExitCode.ABORTED),
        ("interrupted", Outcome.INTERRUPTED, ExitCode.INTERRUPTED),
        ("interrupted by SIGTERM", Outcome.INTERRUPTED, ExitCode.INTERRUPTED),
    ],
)
def test_the_kind_of_every_outcome_text(text: str, kind: Outcome, code: ExitCode) -> None:
    assert Outcome.of(text) is kind
    assert exit_code_for(text) == code


def test_texts_of_no_kind() -> None:
    assert Outcome.of(None) is None and exit_code_for(None) == ExitCode.INTERRUPTED  # no outcome yet
    for text in ("", "done", "completed", "partially", "abortive"):
        assert Outcome.of(text) is None
        assert exit_code_for(text) == ExitCode.ABORTED


def test_text_is_the_kind_then_the_details() -> None:
    assert Outcome.COMPLETE.text() == "complete" and type(Outcome.COMPLETE.text()) is str
    assert Outcome.PARTIAL.text("2 stop(s) skipped") == "partial: 2 stop(s) skipped"
    assert Outcome.ABORTED.text("by operator", sep=" ") == "aborted by operator"
    member: str = Outcome.COMPLETE_EXCEPT_NOT_DOSEABLE  # str-valued: a member equals its text
    assert member == "complete except not doseable"
    assert set(OUTCOME_EXIT_CODES) == set(Outcome)
