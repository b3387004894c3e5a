"""A fake serial device answering on a pty pair.

:class:`PtyDevice` runs a thread that reads what the driver writes to the pty's slave
side and answers through the master with a :class:`DeviceModel` (a Numato, LCUS or
RoboteQ fake). The driver opens :attr:`PtyDevice.url` with ``serial.serial_for_url``
like any port. With ``link_path`` the URL is a symlink (like ``/dev/serial/by-id/...``)
that :meth:`PtyDevice.replug` re-points at a fresh pty, so a driver can reconnect to
"the same device" after :meth:`PtyDevice.unplug`.

Fault injection: :meth:`unplug` (closes the master: the driver's reads and writes fail
with ``SerialException``), :attr:`silent` (input is read and dropped), :attr:`delay_s`
(before each reply; an unplug during the delay lands mid-command) and :meth:`garble`
(the next replies are replaced by given bytes).
"""

from __future__ import annotations

import logging
import os
import pty
import select
import threading
import time
import tty
from pathlib import Path
from types import TracebackType
from typing import Protocol

log = logging.getLogger(__name__)


class DeviceModel(Protocol):
    """A fake device's protocol and state."""

    def feed(self, data: bytes) -> list[bytes]:
        """Bytes the host wrote -> the replies to send, one item per answered command."""
        ...


class PtyDevice:
    """A :class:`DeviceModel` served on a pty by a background thread."""

    def __init__(self, model: DeviceModel, *, link_path: str | Path | None = None, name: str = "fake") -> None:
        self.model = model
        self.name = name
        self.link_path = Path(link_path) if link_path is not None else None
        self.silent = False
        self.delay_s = 0.0
        self._garbage: list[bytes] = []
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name = ""
        self._wake_r, self._wake_w = os.pipe()
        self._interrupt = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.received = bytearray()
        self.plugged = False
        self._busy = False

    # -- lifecycle --------------------------------------------------------------
    @property
    def url(self) -> str:
        """What the driver opens: the symlink when there is one, else the slave path."""
        return str(self.link_path) if self.link_path is not None else self._slave_name

    @property
    def slave_name(self) -> str:
        return self._slave_name

    def start(self) -> PtyDevice:
        if self._thread is not None:
            return self
        self._plug()
        self._thread = threading.Thread(target=self._run, name=f"pty-{self.name}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close every descriptor (idempotent)."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            if self._thread.is_alive():  # pragma: no cover - would be a bug in _run
                raise RuntimeError(f"{self.name}: device thread did not stop")
            self._thread = None
        with self._lock:
            self._unplug_locked()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> PtyDevice:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- fault injection --------------------------------------------------------
    def unplug(self) -> None:
        """Close the pty (and remove the symlink): the driver's port is gone.

        The kernel hangs a pty up asynchronously after its master closes; this returns
        only once the hang-up is visible (a probe descriptor on the slave fails), so
        the driver's next read or write fails deterministically."""
        self._interrupt.set()
        self._wake()
        with self._lock:
            probe = self._open_probe()
            self._unplug_locked()
        if probe is not None:
            self._await_hangup(probe)
        self._interrupt.clear()
        log.info("%s: unplugged", self.name)

    def _open_probe(self) -> int | None:
        if self._master is None or not self._slave_name:
            return None
        try:
            return os.open(self._slave_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return None

    @staticmethod
    def _await_hangup(probe: int, limit_s: float = 2.0) -> None:
        deadline = time.monotonic() + limit_s
        try:
            while time.monotonic() < deadline:
                try:
                    os.write(probe, b"")
                    os.read(probe, 1)
                except BlockingIOError:
                    pass
                except OSError:
                    return  # EIO: hung up
                time.sleep(0.001)
        finally:
            os.close(probe)

    def replug(self) -> None:
        """A fresh pty; the symlink (if any) is re-pointed at it."""
        with self._lock:
            self._unplug_locked()
            self._plug()
        self._wake()
        log.info("%s: plugged in at %s", self.name, self._slave_name)

    def wait_received(self, total_bytes: int, timeout_s: float = 1.0) -> bool:
        """Wait until the device has read and handled ``total_bytes`` bytes since it
        was (re)plugged (the host's count of bytes written on its connection), for
        devices that never reply, like the LCUS board. False at the timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self._master is None:
                    return True  # unplugged: nothing more will arrive
                if len(self.received) >= total_bytes and not self._busy:
                    return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.0005)

    def garble(self, data: bytes, count: int = 1) -> None:
        """Replace the next ``count`` replies by ``data``."""
        with self._lock:
            self._garbage.extend([bytes(data)] * count)

    # -- internals --------------------------------------------------------------
    def _wake(self) -> None:
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"!")
            except OSError:
                pass

    def _plug(self) -> None:
        master, slave = pty.openpty()
        tty.setraw(slave)
        self._master, self._slave = master, slave
        self._slave_name = os.ttyname(slave)
        self.received = bytearray()  # what the host wrote to this pty
        if self.link_path is not None:
            tmp = self.link_path.with_name(self.link_path.name + ".tmp")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(self._slave_name, tmp)
            os.replace(tmp, self.link_path)
        self.plugged = True

    def _unplug_locked(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        if self.link_path is not None and self.link_path.is_symlink():
            self.link_path.unlink()
        self.plugged = False

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
            fds = [self._wake_r] + ([master] if master is not None else [])
            try:
                ready, _, _ = select.select(fds, [], [], 0.05)
            except (OSError, ValueError):
                continue
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 64)
                except OSError:
                    pass
            if master is None or master not in ready:
                continue
            with self._lock:
                if self._master != master:  # unplugged while we waited
                    continue
                try:
                    data = os.read(master, 4096)
                except OSError:
                    data = b""
                self._busy = bool(data)
            if not data:
                self._stop.wait(0.005)
                continue
            try:
                self._serve(master, data)
            finally:
                self._busy = False

    def _serve(self, master: int, data: bytes) -> None:
        self.received.extend(data)
        if self.silent:
            return
        for reply in self.model.feed(data):
            if self.delay_s > 0 and self._interrupt.wait(self.delay_s):
                return
            with self._lock:
                if self._master != master:
                    return
                if self._garbage:
                    reply = self._garbage.pop(0)
                try:
                    os.write(master, reply)
                except OSError:
                    return
