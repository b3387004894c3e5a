"""Credentials on every route of ``uvc serve`` (taken from the app's own route table, so a
new route cannot escape), the credentials file's permissions, and no route that could
switch a lamp on."""

from __future__ import annotations

import base64
import logging
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from starlette.routing import Route

from mission.auth import Credentials, load_credentials
from mission.errors import ConfigError
from mission.serve import build_app
from mission.site import load_site

from .conftest import FIXTURES, REPO
from .fleet_rig import PASSWORD, TOKEN, USER, Running, running_server, write_credentials, write_site

SITE_FIXTURE = FIXTURES / "site" / "SITE.toml"


def _route_table() -> list[tuple[str, str]]:
    """Every (method, path) the application serves: its API routes and FastAPI's own
    (OpenAPI document, docs pages), path parameters filled with a robot's name."""
    _, api, _ = build_app(load_site(SITE_FIXTURE), Credentials(token="x"))
    table = []
    for route in api.routes:
        if isinstance(route, APIRoute | Route):
            for method in sorted(route.methods or ()):
                if method != "HEAD":
                    table.append((method, route.path.replace("{robot}", "uvc1")))
    return sorted(set(table))


ROUTES = _route_table()

#: What the server serves, and nothing more: a new route is added here on purpose (and
#: its credentials are then checked by the test below, which reads the route table).
EXPECTED = {
    *[(m, f"/open-rmf/rmf_demos_fm/{name}{slash}") for m, name in (
        ("GET", "status"), ("POST", "navigate"), ("GET", "stop_robot"), ("POST", "start_activity"),
        ("GET", "action_paths"), ("POST", "toggle_teleop")) for slash in ("", "/")],
    ("GET", "/uvc/v1/robots"), ("GET", "/uvc/v1/robots/uvc1/progress"), ("GET", "/uvc/v1/robots/uvc1/report"),
    ("GET", "/uvc/v1/robots/uvc1/events"), ("POST", "/uvc/v1/robots/uvc1/pause"),
    ("POST", "/uvc/v1/robots/uvc1/resume"), ("POST", "/uvc/v1/robots/uvc1/abort"),
    ("POST", "/uvc/v1/robots/uvc1/skip"), ("GET", "/uvc/v1/robots/uvc1/mission"),
    ("GET", "/openapi.json"), ("GET", "/docs"), ("GET", "/docs/oauth2-redirect"), ("GET", "/redoc"),
}


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    with running_server(write_site(tmp_path_factory.mktemp("site"))) as running:
        yield running


def _basic(user: str, password: str) -> str:
    return "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()


BAD = {
    "none": None,
    "wrong token": f"Bearer {TOKEN}x",
    "token as basic": _basic(TOKEN, ""),
    "wrong password": _basic(USER, PASSWORD + "x"),
    "wrong user": _basic(USER + "x", PASSWORD),
    "garbage basic": "Basic !!!",
    "other scheme": f"Digest {TOKEN}",
}


def test_the_route_table_is_what_the_server_should_serve() -> None:
    assert set(ROUTES) == EXPECTED


def test_no_route_names_the_lamp_or_arming() -> None:
    for _, path in ROUTES:
        assert not any(word in path.lower() for word in ("lamp", "arm", "light", "uv_on"))


#: Every route gets these; every kind of bad credentials is tried on one route of each API.
ON_EVERY_ROUTE = ("none", "wrong token", "wrong password")
CASES = [(m, p, why) for m, p in ROUTES for why in ON_EVERY_ROUTE] + [
    (m, p, why) for m, p in (("GET", "/open-rmf/rmf_demos_fm/status"), ("POST", "/uvc/v1/robots/uvc1/abort"))
    for why in sorted(set(BAD) - set(ON_EVERY_ROUTE))]


@pytest.mark.parametrize(("method", "path", "why"), CASES)
def test_every_route_refuses_missing_or_wrong_credentials(served: Running, method: str, path: str, why: str,
                                                          caplog: pytest.LogCaptureFixture) -> None:
    header = BAD[why]
    with served.client(auth=None) as http, caplog.at_level(logging.WARNING, logger="uvc.auth"):
        r = http.request(method, path, params={"robot_name": "uvc1", "cmd_id": 99},
                         json={"activity": "disinfect", "label": "test_room"} if method == "POST" else None,
                         headers={} if header is None else {"Authorization": header})
    assert r.status_code == 401
    assert "Bearer" in r.headers["www-authenticate"] and "Basic" in r.headers["www-authenticate"]
    logged = [rec.getMessage() for rec in caplog.records if rec.name == "uvc.auth"]
    assert any(f"401 {method} {path}" in line for line in logged), logged
    assert not any(secret in line for line in logged for secret in (TOKEN, PASSWORD))


def test_a_refused_request_changed_nothing(served: Running) -> None:
    with served.client() as http:
        status = http.get("/open-rmf/rmf_demos_fm/status?robot_name=uvc1").json()["data"]
    assert status["last_completed_request"] is None  # no start_activity or stop above got through
    assert served.server.fleet.agents["uvc1"].activity is None


@pytest.mark.parametrize("auth", ["basic", "bearer"])
def test_both_kinds_of_credentials_are_taken(served: Running, auth: str) -> None:
    header = _basic(USER, PASSWORD) if auth == "basic" else f"Bearer {TOKEN}"
    with served.client(auth=None) as http:
        r = http.get("/open-rmf/rmf_demos_fm/status", headers={"Authorization": header})
        assert r.status_code == 200 and r.json()["success"] is True
        assert http.get("/docs", headers={"Authorization": header}).status_code == 200
        # a path that does not exist is a 404 only with credentials
        assert http.get("/nowhere", headers={"Authorization": header}).status_code == 404
        assert http.get("/nowhere").status_code == 401


def test_the_server_never_answers_a_lamp_on_request(served: Running) -> None:
    with served.client() as http:
        for path in ("/uvc/v1/robots/uvc1/lamp", "/uvc/v1/robots/uvc1/lamp_on", "/uvc/v1/robots/uvc1/arm",
                     "/open-rmf/rmf_demos_fm/lamp_on", "/open-rmf/rmf_demos_fm/start_task"):
            assert http.post(path, json={"on": True}).status_code in (404, 405)
        reply = http.post("/open-rmf/rmf_demos_fm/start_activity?robot_name=uvc1&cmd_id=5",
                          json={"activity": "lamp_on", "label": "test_room"}).json()
        assert reply["success"] is False
        lamp = served.server.fleet.agents["uvc1"].activity
        assert lamp is None


# ------------------------------------------------------------------ the credentials file
@pytest.mark.parametrize("mode", [0o644, 0o604, 0o602, 0o601])
def test_a_credentials_file_others_can_access_is_refused(tmp_path: Path, mode: int) -> None:
    path = write_credentials(tmp_path, mode)
    with pytest.raises(ConfigError, match=f"accessible by others \\(mode {mode:04o}\\).*chmod 600"):
        load_credentials(path)


def test_a_private_credentials_file_is_read(tmp_path: Path) -> None:
    creds = load_credentials(write_credentials(tmp_path, 0o640))
    assert creds == Credentials(token=TOKEN, user=USER, password=PASSWORD)


@pytest.mark.parametrize(("text", "message"), [
    ('token = ""\n', "token: must be a non-empty string"),
    ('user = "a"\n', "password: user and password go together"),
    ('tokn = "a"\n', "tokn: unknown key"),
    ("\n", "no credentials"),
    ('token = "secret-value\n', "not a readable TOML credentials file"),
])
def test_bad_credentials_files_are_one_line_without_the_secret(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    path.chmod(0o600)
    with pytest.raises(ConfigError) as err:
        load_credentials(path)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert "secret-value" not in str(err.value)


def _uvc(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mission", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_uvc_serve_refuses_to_start_with_a_world_readable_credentials_file(tmp_path: Path) -> None:
    site = write_site(tmp_path)
    (tmp_path / "credentials.toml").chmod(0o644)
    run = _uvc("serve", str(site), "--port", "0")
    assert run.returncode == 3
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "credentials.toml: the credentials file is accessible by others" in lines[0]
    run = _uvc("serve", str(site), "--credentials", str(tmp_path / "missing.toml"))
    assert run.returncode == 3 and "missing.toml: no such file" in run.stderr
