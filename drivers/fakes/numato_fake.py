"""A fake Numato Lab USB relay / GPIO module (the protocol in ``drivers/protocols/numato.py``).

It echoes every command followed by ``\\n\\r``, answers reads with a value line and
ends each answer with the ``>`` prompt. Like the real module it reads only the first
character of an index, so ``relay on 12`` switches relay 1 (index letters ``A``-``V``
are 10-31). GPIO inputs are set by tests with :meth:`NumatoModel.set_input`; ADC
channels hold a value or a callable (e.g. a lamp current that follows another fake's
relay).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

EOL = b"\n\r"
PROMPT = b">"
#: Index characters as the module reads them (written out here, independently of the
#: driver's codec, so a codec bug cannot hide behind the fake).
INDEX_CHARS = "0123456789ABCDEFGHIJKLMNOPQRSTUV"
ADC_MAX = 1023


class NumatoModel:
    """State and command syntax of a Numato module with ``channels`` relays / GPIOs."""

    def __init__(self, channels: int = 16, *, version: str = "00000008", module_id: str = "00000001") -> None:
        if not 1 <= channels <= len(INDEX_CHARS):
            raise ValueError(f"channels must be 1..{len(INDEX_CHARS)}, got {channels!r}")
        self.channels = channels
        self.version = version
        self.module_id = module_id
        self._lock = threading.Lock()
        self.relays = [False] * channels
        #: Input levels seen by ``gpio read`` (the physical pin).
        self.inputs = [0] * channels
        #: Output levels driven by ``gpio set`` / ``gpio clear``; None = pin is an input.
        self.outputs: list[int | None] = [None] * channels
        self.adc: dict[int, int | Callable[[], int]] = {}
        #: Relays whose contacts are welded: on / off commands do not move them.
        self.stuck: set[int] = set()
        self.commands: list[str] = []
        self._buffer = bytearray()

    # -- test side ------------------------------------------------------------------
    def set_input(self, index: int, level: int) -> None:
        with self._lock:
            self.inputs[index] = 1 if level else 0

    def relay(self, index: int) -> bool:
        with self._lock:
            return self.relays[index]

    # -- wire side --------------------------------------------------------------------
    def feed(self, data: bytes) -> list[bytes]:
        replies: list[bytes] = []
        with self._lock:
            self._buffer.extend(data)
            while b"\r" in self._buffer:
                cut = self._buffer.index(b"\r")
                raw = bytes(self._buffer[:cut])
                del self._buffer[: cut + 1]
                raw = raw.replace(b"\n", b"")
                if not raw:
                    replies.append(EOL + PROMPT)
                    continue
                text = raw.decode("ascii", errors="replace")
                self.commands.append(text)
                value = self._execute(text)
                reply = raw + EOL
                if value is not None:
                    reply += value.encode("ascii") + EOL
                replies.append(reply + PROMPT)
        return replies

    def _index(self, token: str) -> int | None:
        if not token:
            return None
        index = INDEX_CHARS.find(token[0].upper())  # the module reads one character
        if index < 0:
            return None
        return index if index < self.channels else None

    def _execute(self, text: str) -> str | None:
        words = text.split()
        if words == ["ver"]:
            return self.version
        if words == ["id", "get"]:
            return self.module_id
        if len(words) != 3:
            return None
        group, action, token = words
        index = self._index(token)
        if index is None:
            return None
        if group == "relay":
            if action in ("on", "off") and index not in self.stuck:
                self.relays[index] = action == "on"
            if action == "read":
                return "on" if self.relays[index] else "off"
        elif group == "gpio":
            if action == "set":
                self.outputs[index] = 1
            elif action == "clear":
                self.outputs[index] = 0
            elif action == "read":
                self.outputs[index] = None  # reading makes the pin an input
                return str(self.inputs[index])
        elif group == "adc" and action == "read":
            source = self.adc.get(index, 0)
            value = source() if callable(source) else source
            return str(max(0, min(ADC_MAX, int(value))))
        return None
