"""Logging a fault that repeats every tick: once per change of state, with a count.

The safe-state path runs in every tick while a hazard holds (20 times a second), and
from the watchdog thread. When a device is gone (battery at 0 %, lamp unplugged) each
of those calls fails the same way; logging each failure with its traceback filled
39 MB of stderr in a 600 s hold. :class:`RepeatLog` logs the first failure of an action
on one line (the traceback only at debug level), counts the repeats, and logs one
summary line when the failure changes, when the action works again, or at
:meth:`RepeatLog.flush` (shutdown): ``... (repeated 5400 times over 600 s)``.

A failure's *state* is its exception type and message with the numbers masked, so a
message that only carries a changing age or count is still the same state.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

_NUMBER = re.compile(r"\d+(?:\.\d+)?")


def _state_of(err: BaseException) -> str:
    return f"{type(err).__name__}: {_NUMBER.sub('#', ' '.join(str(err).split()))}"


@dataclass
class _Open:
    text: str  #: the failure as first logged
    state: str
    first_s: float
    last_s: float
    count: int  #: failures in this state, the first included


class RepeatLog:
    """Per action (a short name such as ``"lamp off"``): the failure now open, if any.

    ``now`` is the clock the durations are measured on (the mission clock once a
    :class:`~trees.context.MissionContext` adopts the bundle; wall time before).
    Thread-safe: the tick loop and the watchdog thread both report.
    """

    def __init__(self, logger: logging.Logger | None = None, *, now: Callable[[], float] = time.monotonic,
                 what: str = "safe state") -> None:
        self.log = logger or logging.getLogger("trees.context")
        self.now = now
        self.what = what
        self._open: dict[str, _Open] = {}
        self._lock = threading.Lock()
        #: Failures reported in all (logged or counted), for tests and the report.
        self.failures = 0

    def failed(self, action: str, err: BaseException) -> None:
        """``action`` raised ``err``: log it if its state is new, else count it."""
        now = self.now()
        state = _state_of(err)
        with self._lock:
            self.failures += 1
            current = self._open.get(action)
            if current is not None and current.state == state:
                current.count += 1
                current.last_s = now
                return
            if current is not None:
                self._summary(action, current, "changed")
            text = f"{type(err).__name__}: {' '.join(str(err).split())}"
            self._open[action] = _Open(text, state, now, now, 1)
        self.log.error("%s: %s failed: %s (repeats are counted, not logged)", self.what, action, text)
        self.log.debug("%s: %s failed", self.what, action, exc_info=err)

    def succeeded(self, action: str) -> None:
        """``action`` worked: close its open failure with a summary line."""
        if action not in self._open:  # the common case, without the lock
            return
        with self._lock:
            current = self._open.pop(action, None)
        if current is not None:
            self._summary(action, current, "cleared")

    def flush(self) -> None:
        """At shutdown: one summary line per failure still open."""
        with self._lock:
            pending = list(self._open.items())
            self._open.clear()
        for action, current in pending:
            self._summary(action, current, "still failing at shutdown")

    def open_actions(self) -> list[str]:
        with self._lock:
            return sorted(self._open)

    def _summary(self, action: str, current: _Open, how: str) -> None:
        span = max(0.0, current.last_s - current.first_s)
        times = "once" if current.count == 1 else f"repeated {current.count} times over {span:.0f} s"
        level = logging.WARNING if how == "cleared" else logging.ERROR
        self.log.log(level, "%s: %s %s: %s (%s)", self.what, action, how, current.text, times)
