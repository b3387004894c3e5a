"""A fake RoboteQ dual-channel controller (the protocol in ``drivers/protocols/roboteq.py``).

Echoes each command (unless ``echo=False``) and answers it on its own ``\\r``-ended
line: ``C=l:r`` / ``S=..`` / ``V=..`` / ``FF=n`` for queries, ``+`` or ``-`` for
commands. State: the speed registers (motor RPM) per channel, encoder counts that
integrate the running speed over the injected clock, fault flags and volts a test may
set, and the serial watchdog: when no ``!`` command arrived for ``watchdog_ms`` the
motors stop but the registers keep their values, and the next valid ``!`` command
resumes every channel at its register (hence "zero speed first" after a reconnect).
"""

from __future__ import annotations

import re
import threading

from drivers.clock import Clock

_COMMAND = re.compile(r"!(?P<op>[SG]) (?P<ch>[0-9]+) (?P<val>[+-]?[0-9]+)")
_QUERY = re.compile(r"\?(?P<key>C|S|V|FF)(?: (?P<ch>[0-9]+))?")
_CONFIG = re.compile(r"\^RWD (?P<ms>[0-9]+)")


class RoboteqModel:
    def __init__(
        self,
        clock: Clock,
        *,
        counts_per_rev: int = 4096,
        max_rpm: float = 3000.0,
        watchdog_ms: int = 1000,
        battery_volts: float = 24.0,
        echo: bool = True,
    ) -> None:
        self.clock = clock
        self.counts_per_rev = counts_per_rev
        self.max_rpm = max_rpm
        self.echo = echo
        self._lock = threading.RLock()
        self.registers = [0.0, 0.0]  # commanded motor RPM per channel (1, 2)
        self._counts = [0.0, 0.0]
        self.watchdog_ms = watchdog_ms
        self.tripped = False
        self.fault_flags = 0
        self.battery_volts = battery_volts
        self.internal_volts = 13.5
        self._t = clock.now()
        self._last_bang_s = self._t
        self.commands: list[str] = []
        self._buffer = bytearray()

    # -- physics ------------------------------------------------------------------
    def _advance(self) -> None:
        now = self.clock.now()
        t0 = self._t
        if not self.tripped and self.watchdog_ms > 0:
            trip_at = self._last_bang_s + self.watchdog_ms / 1000.0
            if now >= trip_at:
                self._integrate(max(0.0, trip_at - t0))
                self.tripped = True
                t0 = max(t0, trip_at)
        self._integrate(max(0.0, now - t0))
        self._t = now

    def _integrate(self, dt_s: float) -> None:
        if self.tripped or dt_s <= 0:
            return
        for i, rpm in enumerate(self.registers):
            self._counts[i] += rpm / 60.0 * self.counts_per_rev * dt_s

    # -- test side ----------------------------------------------------------------
    def output_rpm(self) -> tuple[float, float]:
        """The speeds the motors actually run at (zero while the watchdog has tripped)."""
        with self._lock:
            self._advance()
            if self.tripped:
                return (0.0, 0.0)
            return (self.registers[0], self.registers[1])

    def counts(self) -> tuple[int, int]:
        with self._lock:
            self._advance()
            return (round(self._counts[0]), round(self._counts[1]))

    def set_counts(self, left: int, right: int) -> None:
        with self._lock:
            self._advance()
            self._counts = [float(left), float(right)]

    # -- wire side ----------------------------------------------------------------
    def feed(self, data: bytes) -> list[bytes]:
        replies: list[bytes] = []
        with self._lock:
            self._buffer.extend(data)
            while b"\r" in self._buffer:
                cut = self._buffer.index(b"\r")
                raw = bytes(self._buffer[:cut]).strip(b"\n")
                del self._buffer[: cut + 1]
                if not raw:
                    continue
                text = raw.decode("ascii", errors="replace").strip()
                self.commands.append(text)
                answer = self._execute(text)
                replies.append((raw + b"\r" if self.echo else b"") + answer.encode("ascii") + b"\r")
        return replies

    def _execute(self, text: str) -> str:
        self._advance()
        m = _COMMAND.fullmatch(text)
        if m:
            ch, val = int(m["ch"]), int(m["val"])
            if ch not in (1, 2):
                return "-"
            if m["op"] == "G":
                if abs(val) > 1000:
                    return "-"
                rpm = val / 1000.0 * self.max_rpm
            else:
                rpm = float(val)
            self.registers[ch - 1] = rpm
            self._last_bang_s = self._t
            self.tripped = False
            return "+"
        m = _QUERY.fullmatch(text)
        if m:
            values = self._values(m["key"])
            if m["ch"] is None:
                return f"{m['key']}=" + ":".join(values)
            ch = int(m["ch"])
            if not 1 <= ch <= len(values):
                return "-"
            return f"{m['key']}={values[ch - 1]}"
        m = _CONFIG.fullmatch(text)
        if m:
            ms = int(m["ms"])
            if ms > 65000:
                return "-"
            self.watchdog_ms = ms
            return "+"
        return "-"

    def _values(self, key: str) -> list[str]:
        if key == "C":
            return [str(round(c)) for c in self._counts]
        if key == "S":
            speeds = (0.0, 0.0) if self.tripped else self.registers
            return [str(round(s)) for s in speeds]
        if key == "V":
            return [str(round(self.internal_volts * 10)), str(round(self.battery_volts * 10)), "5000"]
        return [str(self.fault_flags)]
