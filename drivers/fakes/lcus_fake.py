"""A fake LCUS USB relay board: 4-byte frames ``A0 addr state checksum``, no replies.

Frames with a bad start byte, channel, state or checksum are counted in
:attr:`LcusModel.bad_frames` and skipped byte by byte until the stream re-syncs on
``A0``, which is what a board that ignores them amounts to.
"""

from __future__ import annotations

import threading


class LcusModel:
    def __init__(self, channels: int = 1) -> None:
        if not 1 <= channels <= 8:
            raise ValueError(f"channels must be 1..8, got {channels!r}")
        self.channels = channels
        self._lock = threading.Lock()
        self.relays = [False] * (channels + 1)  # index 0 unused: channels are 1-based
        self.frames: list[bytes] = []
        self.bad_frames = 0
        self._buffer = bytearray()

    def relay(self, channel: int) -> bool:
        with self._lock:
            return self.relays[channel]

    def feed(self, data: bytes) -> list[bytes]:
        with self._lock:
            self._buffer.extend(data)
            while len(self._buffer) >= 4:
                if self._buffer[0] != 0xA0:
                    del self._buffer[0]
                    self.bad_frames += 1
                    continue
                frame = bytes(self._buffer[:4])
                total = (frame[0] + frame[1] + frame[2]) % 256
                if frame[3] != total or not 1 <= frame[1] <= self.channels or frame[2] not in (0, 1):
                    del self._buffer[0]
                    self.bad_frames += 1
                    continue
                del self._buffer[:4]
                self.frames.append(frame)
                self.relays[frame[1]] = frame[2] == 1
        return []
