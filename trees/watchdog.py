"""The lamp watchdog: a thread independent of the tick loop.

The loop calls :meth:`LampWatchdog.kick` after every completed tick. When no kick
comes for more than ``periods`` tick periods of *wall* time (a behaviour blocked, the
loop hung), the watchdog switches the lamp off and stops the motors from its own
thread (the drivers' safety commands do not wait behind a hung operation), and
reports it. Wall time is right here even in a dry run: a stall is a real-time event.
``min_limit_s`` keeps the limit at least that long: a dry run (no lamp to burn) uses it so
that a loaded machine's scheduling stalls (0.16-0.32 s measured on a 2-core machine
running tests) do not interrupt it; a robot keeps ``periods`` tick periods.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from drivers.base import LampState
from trees.context import Drivers

log = logging.getLogger(__name__)


class LampWatchdog:
    def __init__(
        self,
        drivers: Drivers,
        tick_period_s: float,
        *,
        periods: float = 3.0,
        min_limit_s: float = 0.0,
        on_trip: Callable[[float], None] | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        if tick_period_s <= 0:
            raise ValueError(f"tick_period_s must be positive, got {tick_period_s}")
        self.drivers = drivers
        self.limit_s = max(periods * tick_period_s, min_limit_s)
        self.on_trip = on_trip
        self._wall = wall
        self._last_kick = wall()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._check_every_s = min(0.01, self.limit_s / 4)
        self.trips = 0
        self.last_trip_latency_s: float | None = None

    def kick(self) -> None:
        self._last_kick = self._wall()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._last_kick = self._wall()
        self._thread = threading.Thread(target=self._run, name="lamp-watchdog", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def __enter__(self) -> LampWatchdog:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        tripped_for: float | None = None
        while not self._stop.wait(self._check_every_s):
            stalled_s = self._wall() - self._last_kick
            if stalled_s <= self.limit_s:
                tripped_for = None
                continue
            if tripped_for == self._last_kick:
                continue  # already handled this stall
            lamp_on = self.drivers.lamp.commanded() is LampState.ON or self.drivers.lamp.state() is LampState.ON
            moving = any(abs(v) > 0 for v in self.drivers.drive.commanded_wheels())
            if not (lamp_on or moving):
                continue
            tripped_for = self._last_kick
            self.drivers.safe_state()
            self.trips += 1
            self.last_trip_latency_s = self._wall() - self._last_kick
            log.error("tick loop stalled for %.3f s: lamp OFF, motors stopped by the watchdog", stalled_s)
            if self.on_trip is not None:
                try:
                    self.on_trip(stalled_s)
                except Exception:
                    log.exception("watchdog trip callback failed")
