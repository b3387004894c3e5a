"""``uvc serve SITE.toml [--host H] [--port P] [--credentials FILE] [--ssl-certfile F --ssl-keyfile K]``.

Serves the site's fleet: the Open-RMF demo fleet-manager API (:mod:`mission.fleet_api`)
and ours (:mod:`mission.uvc_api`), FastAPI on uvicorn, one process owning an agent per
robot (:mod:`mission.agent`). It binds the site's ``api.host`` (default loopback,
127.0.0.1) and ``api.port`` unless ``--host`` / ``--port`` say otherwise (port 0: any free
port; the line ``uvc serve: listening on URL`` names it). The credentials file (the
site's ``api.credentials`` or ``--credentials``) must exist and be private to its owner:
otherwise ``uvc serve`` refuses to start (one line, exit 3). ``--ssl-certfile`` and
``--ssl-keyfile`` are uvicorn's TLS options. Once it listens, it makes every room's plan
for every robot (``site.preplan``, default true; a room is planned once and copied to
each robot's run folder), so a ``start_activity`` answers within Open-RMF's 5 s timeout.
Each robot's mission runs in a process of its own (:mod:`mission.robot_process`), so
several robots disinfect at once; each run writes ``RUN_DIR/run.log`` (RUNS_DIR/ROBOT/ROOM)
as ``uvc run`` does. SIGINT / SIGTERM stop the server: every running mission is shut down
(lamp off, motors stopped, journal closed), exit 130 with ``uvc: interrupted by SIGTERM``,
as for any command; if the server is killed, each mission's process stops its mission
itself within a fraction of a second.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mission.errors import CliError
from mission.exitcodes import ExitCode


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be within 0-65535, got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="serve the site's fleet: the Open-RMF fleet-manager API and /uvc/v1")
    p.add_argument("site", type=Path, help="SITE.toml")
    p.add_argument("--host", help="address to bind (default: the site's api.host, 127.0.0.1)")
    p.add_argument("--port", type=_port, help="TCP port (default: the site's api.port; 0: any free port)")
    p.add_argument("--credentials", type=Path, help="the credentials file (default: the site's api.credentials)")
    p.add_argument("--ssl-certfile", type=Path, help="TLS certificate (PEM), uvicorn's --ssl-certfile")
    p.add_argument("--ssl-keyfile", type=Path, help="TLS private key (PEM), uvicorn's --ssl-keyfile")
    p.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    from mission.auth import load_credentials
    from mission.site import load_site

    site = load_site(args.site)
    cred_file = args.credentials or (Path(site.api.credentials) if site.api.credentials else None)
    if cred_file is None:
        raise CliError(f"{site.path}: api.credentials: no credentials file (set it, or give --credentials);"
                       " uvc serve never runs without credentials", ExitCode.INPUT)
    credentials = load_credentials(cred_file)
    if (args.ssl_certfile is None) != (args.ssl_keyfile is None):
        raise CliError("--ssl-certfile and --ssl-keyfile go together", ExitCode.USAGE)
    for tls in (args.ssl_certfile, args.ssl_keyfile):
        if tls is not None and not tls.is_file():
            raise CliError(f"{tls}: no such file", ExitCode.INPUT)

    try:
        from mission.serve import make_server
    except ImportError as err:
        raise CliError(f"uvc serve needs the api extra ({err.name} is not installed):"
                       " pip install 'uvc-mission[api]'", ExitCode.INPUT) from None

    host = args.host or site.api.host
    port = site.api.port if args.port is None else args.port
    server = make_server(site, credentials, host=host, port=port,
                         ssl_certfile=None if args.ssl_certfile is None else str(args.ssl_certfile),
                         ssl_keyfile=None if args.ssl_keyfile is None else str(args.ssl_keyfile))
    try:
        server.run()
    except SystemExit as err:  # uvicorn exits when it cannot bind (its own line says why)
        raise CliError(f"cannot serve on {host}:{port} (see the line above)", ExitCode.DRIVER) from err
    finally:
        server.fleet.shutdown()
    if server.bound is None:
        raise CliError(f"cannot serve on {host}:{port} (see the line above)", ExitCode.DRIVER)
    return 0
