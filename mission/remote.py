"""A :class:`~mission.snapshot.MissionController` over ``uvc serve``'s API: the console on
another machine (``uvc console --remote URL --robot NAME``).

:class:`RemoteController` reads the robot's mission (``GET /uvc/v1/robots/NAME/mission``:
its static view once, then its latest snapshot on a thread at ``poll_hz``) and sends the
operator's commands as ``POST /uvc/v1/robots/NAME/pause`` | ``resume`` | ``abort`` |
``skip``. It never arms: the server's missions run headless, confirmed by their
unattended policy, and no route of the API arms or switches a lamp on (an ``arm`` from
the console is dropped with a warning). Closing the remote console stops only its
polling: the mission goes on, on the server, which keeps the lamp's safety to itself.

The credentials are those of ``uvc serve``'s credentials file (:mod:`mission.auth`): its
bearer token if it has one, else its user and password (HTTP basic).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import httpx

from mission.auth import Credentials
from mission.snapshot import DriverHealthView, MissionSnapshot, MissionStatic, StopView

log = logging.getLogger(__name__)

#: The commands the API takes (the console's keys p, r, x, s).
SENT = ("pause", "resume", "abort", "skip")


class RemoteError(Exception):
    """The server cannot be reached, refused the credentials, or has no such mission."""


def _tuples(rings: Any) -> tuple[tuple[tuple[float, float], ...], ...]:
    return tuple(tuple((float(x), float(y)) for x, y in ring) for ring in rings)


def static_from_json(doc: dict[str, Any]) -> MissionStatic:
    return MissionStatic(name=doc["name"], room_rings=_tuples(doc["room_rings"]), legs=_tuples(doc["legs"]),
                         dry_run=bool(doc["dry_run"]), run_dir=str(doc["run_dir"]))


def snapshot_from_json(doc: dict[str, Any]) -> MissionSnapshot:
    fields = dict(doc)
    fields["hazards"] = tuple(doc["hazards"])
    fields["drivers"] = tuple(DriverHealthView(**d) for d in doc["drivers"])
    fields["pose_xy_yaw"] = tuple(doc["pose_xy_yaw"])
    fields["stops"] = tuple(StopView(**s) for s in doc["stops"])
    fields["events"] = tuple(doc.get("events") or ())
    return MissionSnapshot(**fields)


def _auth(credentials: Credentials) -> httpx.Auth | None:
    if credentials.token is not None:
        token = credentials.token

        class Bearer(httpx.Auth):
            def auth_flow(self, request: httpx.Request) -> Any:
                request.headers["Authorization"] = f"Bearer {token}"
                yield request

        return Bearer()
    if credentials.user is not None and credentials.password is not None:
        return httpx.BasicAuth(credentials.user, credentials.password)
    return None


class RemoteController:
    """The console's controller over the API (see the module docstring)."""

    def __init__(self, url: str, robot: str, credentials: Credentials, *, poll_hz: float = 5.0,
                 timeout_s: float = 5.0) -> None:
        self.robot = robot
        self._http = httpx.Client(base_url=url.rstrip("/"), auth=_auth(credentials), timeout=timeout_s)
        self._path = f"/uvc/v1/robots/{robot}"
        self._period = 1.0 / poll_hz
        doc = self._get_mission()
        self.static: MissionStatic = static_from_json(doc["static"])
        self._latest: MissionSnapshot | None = None
        self._take(doc)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: the last error polling met (None while it works), for the console's log
        self.error: str | None = None

    def _get_mission(self) -> dict[str, Any]:
        try:
            r = self._http.get(f"{self._path}/mission")
        except httpx.HTTPError as err:
            raise RemoteError(f"{self._http.base_url}: cannot reach uvc serve: {type(err).__name__}: {err}") from err
        if r.status_code == 401:
            raise RemoteError(f"{self._http.base_url}: 401: the server refused the credentials")
        if r.status_code == 404:
            raise RemoteError(f"{self._http.base_url}: {r.json().get('detail', 'not found')}")
        if r.status_code != 200:
            raise RemoteError(f"{self._http.base_url}: HTTP {r.status_code}: {r.text[:200]}")
        return dict(r.json())

    def _take(self, doc: dict[str, Any]) -> None:
        if doc.get("static", {}).get("run_dir") != self.static.run_dir or doc["static"]["name"] != self.static.name:
            self.static = static_from_json(doc["static"])  # another run began on the robot
        if doc.get("snapshot") is not None:
            self._latest = snapshot_from_json(doc["snapshot"])

    def _poll(self) -> None:
        while not self._stop.wait(self._period):
            try:
                self._take(self._get_mission())
                self.error = None
            except (RemoteError, ValueError, KeyError, TypeError) as err:
                if self.error != str(err):
                    log.warning("remote console: %s", err)
                self.error = str(err)

    # -- MissionController --------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._poll, name="remote-console-poll", daemon=True)
            self._thread.start()

    def latest(self) -> MissionSnapshot | None:
        return self._latest

    def send(self, command: str) -> None:
        if command not in SENT:
            log.warning("remote console: %r is not sent: the server's missions are confirmed by their"
                        " unattended policy, never from a console over the network", command)
            return
        try:
            r = self._http.post(f"{self._path}/{command}")
        except httpx.HTTPError as err:
            log.error("remote console: %s not sent: %s", command, err)
            return
        if r.status_code != 200:
            log.error("remote console: %s refused: HTTP %d %s", command, r.status_code, r.text[:200])

    def shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._http.close()

    def finished(self) -> bool:
        snap = self._latest
        return snap is not None and snap.outcome is not None

    def wait_for(self, test: Any, timeout_s: float) -> MissionSnapshot | None:
        """The first snapshot ``test`` accepts within ``timeout_s`` (None if none did)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            snap = self._latest
            if snap is not None and test(snap):
                return snap
            time.sleep(0.02)
        return None
