"""The ``uvc serve`` application: the fleet-manager routes, ours, and the credentials check.

:func:`build_app` assembles the FastAPI application of a site (a :class:`~mission.agent.Fleet`
of robot agents, :mod:`mission.fleet_api`, :mod:`mission.uvc_api`) behind
:class:`~mission.auth.AuthMiddleware`; :class:`Server` is uvicorn's server that also
says where it listens (the port it bound when asked for port 0; it listens once the
robots' fork server, :func:`mission.robot_process.warm`, is up), makes the rooms' plans
ahead (``site.preplan``: :meth:`~mission.agent.Fleet.preplan`), and shuts the fleet down
(every mission's lamp off) when it stops.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import threading
from collections.abc import Sequence
from typing import Any

import uvicorn
from fastapi import FastAPI

from mission import robot_process
from mission.agent import Fleet
from mission.auth import AuthMiddleware, Credentials
from mission.fleet_api import add_fleet_routes
from mission.site import SiteConfig
from mission.uvc_api import add_uvc_routes

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "::1", "localhost")


def build_app(site: SiteConfig, credentials: Credentials, fleet: Fleet | None = None) -> tuple[Any, FastAPI, Fleet]:
    """The ASGI application (credentials checked first), the FastAPI app inside it, and the fleet."""
    fleet = fleet or Fleet(site)
    api = FastAPI(title=f"uvc-mission fleet server ({site.site.name})", version="1",
                  description="Open-RMF demo fleet-manager API and uvc's own /uvc/v1. Every path needs"
                              " credentials (bearer token or HTTP basic). No route switches the lamp on.")
    add_fleet_routes(api, fleet)
    add_uvc_routes(api, fleet)
    return AuthMiddleware(api, credentials), api, fleet


#: How long a stopping server waits for open requests (an event stream never ends by
#: itself) before it cancels them (s). The missions were told to end before.
GRACEFUL_SHUTDOWN_S = 5


class Server(uvicorn.Server):
    """uvicorn's server, saying where it listens and stopping the fleet's missions at the end."""

    def __init__(self, config: uvicorn.Config, fleet: Fleet) -> None:
        super().__init__(config)
        self.fleet = fleet
        self.bound: tuple[str, int] | None = None
        self._stop_preplan = threading.Event()

    async def startup(self, sockets: Sequence[Any] | None = None) -> None:
        # the robots' fork server first (its imports take a few seconds once): the server
        # listens when a start_activity can start at once
        await asyncio.get_running_loop().run_in_executor(None, robot_process.warm)
        await super().startup(sockets=list(sockets) if sockets is not None else None)
        for server in self.servers:
            for sock in server.sockets:
                host, port = sock.getsockname()[:2]
                self.bound = (host, port)
                scheme = "https" if self.config.ssl_certfile else "http"
                print(f"uvc serve: listening on {scheme}://{host}:{port}", file=sys.stderr, flush=True)
                if self.fleet.site.site.preplan:
                    threading.Thread(target=self.fleet.preplan, args=(self._stop_preplan,), daemon=True,
                                     name="uvc-preplan").start()
                return

    async def shutdown(self, sockets: Sequence[Any] | None = None) -> None:
        self._stop_preplan.set()
        # every robot's mission told to end (lamp off) before uvicorn drains its connections
        # (an event stream or a start being prepared can hold the drain up to its timeout)
        self.fleet.request_shutdown()
        try:
            await super().shutdown(sockets=list(sockets) if sockets is not None else None)
        finally:
            self.fleet.shutdown()


def make_server(site: SiteConfig, credentials: Credentials, *, host: str, port: int,
                ssl_certfile: str | None = None, ssl_keyfile: str | None = None,
                fleet: Fleet | None = None) -> Server:
    app, _, fleet = build_app(site, credentials, fleet)
    if host not in LOOPBACK:
        log.warning("uvc serve binds %s: reachable from other machines%s", host,
                    "" if ssl_certfile else " over plain HTTP (credentials in clear; see --ssl-certfile)")
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                            ssl_certfile=ssl_certfile, ssl_keyfile=ssl_keyfile, lifespan="off",
                            timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S)
    return Server(config, fleet)
