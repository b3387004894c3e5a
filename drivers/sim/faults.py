"""What goes wrong in the sim besides the world's own physics: devices that stop
answering or go away, and jumps of the robot's reported pose.

Links: the device in a role is OK, silent (no answers) or unplugged (port gone), until
restored or for a ``duration_s``; what each sim driver then does is in
:mod:`drivers.sim.devices`. The world also reports every link unplugged while its power is
lost (:mod:`drivers.sim.battery`).

Localisation jumps: odometry is the robot's reported map pose (what the mission journals
during a dwell); a jump (scenario ``localisation_jump``,
:meth:`~drivers.sim.world.SimWorld.jump_localisation`) shifts it by an offset while the
true pose stays, until it is undone after its ``duration_s`` or
:meth:`~drivers.sim.world.SimWorld.relocalise` is called (the sim navigator does that when
it sets off: the robot re-localises while driving).

Neither is locked: the world holds its lock around every call.
"""

from __future__ import annotations

import enum
import itertools

import numpy as np

from drivers.registry import ROLES


class LinkState(enum.Enum):
    OK = "ok"
    SILENT = "silent"
    UNPLUGGED = "unplugged"


def check_role(role: str) -> None:
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")


class Links:
    """The devices that do not answer: role -> (state, reason, token)."""

    def __init__(self) -> None:
        self._links: dict[str, tuple[LinkState, str, int]] = {}
        self._tokens = itertools.count(1)

    def state(self, role: str) -> LinkState:
        entry = self._links.get(role)
        return LinkState.OK if entry is None else entry[0]

    def reason(self, role: str) -> str:
        entry = self._links.get(role)
        return "ok" if entry is None else entry[1]

    def take_down(self, role: str, state: LinkState, duration_s: float | None) -> tuple[int, str]:
        """The device in ``role`` goes silent or unplugged; returns the token that
        :meth:`end` needs and the reason."""
        token = next(self._tokens)
        what = "silent" if state is LinkState.SILENT else "unplugged"
        reason = f"device {what}" + (f" for {duration_s:g} s" if duration_s else "")
        self._links[role] = (state, reason, token)
        return token, reason

    def restore(self, role: str) -> bool:
        """The device in ``role`` answers again; False if it did already."""
        return self._links.pop(role, None) is not None

    def end(self, role: str, token: int) -> bool:
        """The end of the outage ``token`` (not of a later one); True if it ended now."""
        entry = self._links.get(role)
        if entry is not None and entry[2] == token:
            del self._links[role]
            return True
        return False


class Jumps:
    """The localisation jumps in force: id -> (dx_m, dy_m, dyaw_rad) added to odometry."""

    def __init__(self) -> None:
        self._jumps: dict[int, tuple[float, float, float]] = {}
        self._ids = itertools.count(1)

    def offset(self) -> tuple[float, float, float]:
        if not self._jumps:
            return (0.0, 0.0, 0.0)
        v = np.sum(np.array(list(self._jumps.values())), axis=0)
        return (float(v[0]), float(v[1]), float(v[2]))

    def add(self, dx_m: float, dy_m: float, dyaw_rad: float) -> int:
        jid = next(self._ids)
        self._jumps[jid] = (dx_m, dy_m, dyaw_rad)
        return jid

    def end(self, jid: int) -> bool:
        """Undo one jump; False if it was undone already."""
        return self._jumps.pop(jid, None) is not None

    def clear(self) -> bool:
        """Undo every jump; False if none was in force."""
        if not self._jumps:
            return False
        self._jumps.clear()
        return True
