"""The injected clock.

All dwell, timeout and heartbeat logic reads time from a :class:`Clock`, never from
``time`` directly, so the same code runs in real time on a robot and hours per second
in a dry run.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic source of seconds."""

    def now(self) -> float:
        """Seconds on this clock (monotonic, arbitrary origin)."""
        ...

    def sleep(self, duration_s: float) -> None:
        """Wait ``duration_s`` seconds of this clock."""
        ...


class MonotonicClock:
    """Real time: ``time.monotonic`` and ``time.sleep``."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            time.sleep(duration_s)


class SimClock:
    """Simulated time that moves only when told to (``advance`` or ``sleep``).

    Thread-safe: one thread may advance it while others read it.
    """

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, duration_s: float) -> float:
        if duration_s < 0:
            raise ValueError(f"cannot move a clock backwards ({duration_s} s)")
        with self._lock:
            self._t += duration_s
            return self._t

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self.advance(duration_s)
