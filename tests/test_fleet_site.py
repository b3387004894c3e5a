"""``SITE.toml`` and ``uvc site check``; ``uvc serve`` as a program (port 0, a status, SIGTERM)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from mission.errors import ConfigError
from mission.site import load_site

from .conftest import FIXTURES, REPO
from .fleet_rig import PASSWORD, USER, write_credentials, write_site

SITE_FIXTURE = FIXTURES / "site" / "SITE.toml"


def _uvc(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mission", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_the_site_fixture_checks_with_a_private_credentials_file(tmp_path: Path) -> None:
    creds = write_credentials(tmp_path)
    run = _uvc("site", "check", str(SITE_FIXTURE), "--credentials", str(creds))
    assert run.returncode == 0, run.stderr
    assert "site sim_site: 2 room(s), 2 robot(s)" in run.stdout
    assert "room test_room:" in run.stdout and "robot uvc2: dry run, map L1" in run.stdout
    assert "bearer token and basic user and password" in run.stdout
    assert run.stdout.rstrip().endswith("ok")


def test_the_site_fixture_commits_no_credentials() -> None:
    # git keeps no read permissions: a committed credentials file would be world-readable
    tracked = subprocess.run(["git", "ls-files", "sim_fixtures/site"], cwd=REPO, capture_output=True, text=True)
    if tracked.returncode == 0 and tracked.stdout:
        assert tracked.stdout.split() == ["sim_fixtures/site/SITE.toml"]
    assert "sim_fixtures/site/credentials.toml" in (REPO / ".gitignore").read_text()
    assert load_site(SITE_FIXTURE).api.credentials == str((SITE_FIXTURE.parent / "credentials.toml").resolve())


def test_site_paths_are_resolved_against_the_site_file(tmp_path: Path) -> None:
    site = load_site(write_site(tmp_path))
    assert site.runs_dir == tmp_path / "runs"
    assert site.run_dir("uvc1", "test_room") == tmp_path / "runs" / "uvc1" / "test_room"
    assert site.rooms["test_room"].mission == str(FIXTURES / "missions" / "test_room.toml")
    assert site.api.host == "127.0.0.1"  # loopback unless told otherwise
    assert site.map_name("uvc1") == "L1"


@pytest.mark.parametrize(("text", "message"), [
    ('[site]\nnam = "x"\n', "site.nam = 'x': unknown key (did you mean name?)"),
    ('[api]\nport = 70000\n', "api.port = 70000: must be a port number"),
    ('[api]\nport = "80"\n', "api.port = '80': must be a port number"),
    ('[rooms.r1]\nmission = "nope.toml"\n[robots.a]\n', "rooms.r1.mission = 'nope.toml': no such file"),
    ('[rooms."bad label"]\nmission = "x.toml"\n[robots.a]\n', "rooms.bad label: a name must be 1-64 letters"),
    ('[robots.a]\n', "rooms: a site needs at least one room"),
    ('[rooms.r1]\nmission = "MISSION"\n', "robots: a site needs at least one robot"),
    ('[rooms.r1]\nmission = "MISSION"\n[robots.a]\nspeed = 0\n', "robots.a.speed = 0.0: must be a positive number"),
    ('[rooms.r1]\nmission = "MISSION"\n[robots.a]\nstart = [1, 2]\n', "robots.a.start = [1, 2]: must be [x, y, yaw]"),
    ('[rooms.r1]\nmission = "MISSION"\n[robots.a]\ndry_run = "yes"\n', "robots.a.dry_run = 'yes': must be true or"),
    ("[site\n", "not valid TOML"),
])
def test_a_bad_site_file_is_one_line_naming_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "SITE.toml"
    path.write_text(text.replace("MISSION", str(FIXTURES / "missions" / "test_room.toml")))
    with pytest.raises(ConfigError) as err:
        load_site(path)
    assert message in str(err.value), str(err.value)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)
    run = _uvc("site", "check", str(path))
    assert run.returncode == 3 and run.stderr.strip().splitlines() == [f"uvc: error: {err.value}"]


def test_site_check_loads_every_room_s_mission(tmp_path: Path) -> None:
    bad = tmp_path / "bad_room.toml"
    bad.write_text((FIXTURES / "missions" / "test_room.toml").read_text().replace("warmup_s = 5.0", "warmup = 5.0")
                   .replace('"../maps/test_room.geojson"', f'"{FIXTURES / "maps" / "test_room.geojson"}"'))
    site = tmp_path / "SITE.toml"
    site.write_text(f'[rooms.r1]\nmission = "{bad}"\n[robots.a]\ndry_run = true\n[api]\ncredentials = "c.toml"\n')
    run = _uvc("site", "check", str(site))
    assert run.returncode == 3
    assert "bad_room.toml: lamp.warmup = 5.0: unknown key (did you mean warmup_s?)" in run.stderr


def test_uvc_serve_as_a_program_on_port_0_then_sigterm(tmp_path: Path) -> None:
    site = write_site(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "mission", "serve", str(site), "--port", "0"], cwd=REPO,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("uvc serve: listening on http://127.0.0.1:"), line
        url = line.split(" on ", 1)[1].strip()
        r = httpx.get(f"{url}/open-rmf/rmf_demos_fm/status?robot_name=uvc1", auth=(USER, PASSWORD), timeout=10)
        assert r.status_code == 200 and r.json()["data"]["robot_name"] == "uvc1"
        assert httpx.get(f"{url}/open-rmf/rmf_demos_fm/status", timeout=10).status_code == 401
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        rest = proc.stderr.read()
        assert proc.wait(10) == 130
        assert time.monotonic() - t0 < 5.0
        assert "401 GET /open-rmf/rmf_demos_fm/status from 127.0.0.1: no credentials" in rest
        assert rest.strip().splitlines()[-1] == "uvc: interrupted by SIGTERM"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
