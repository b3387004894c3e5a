"""Shared fixtures."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests import ros2_rig  # noqa: F401  (this session's own ROS domain, set before any rclpy context)

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "sim_fixtures"
MAPS = FIXTURES / "maps"


@pytest.fixture
def maps_dir() -> Path:
    return MAPS


@pytest.fixture(scope="session", autouse=True)
def robot_lock_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The robots' locks (mission.runlock) in a folder of this test session, so tests do
    not contend with real runs, or with another session on this machine, in /run/lock/uvc.
    Subprocesses inherit it."""
    import os

    folder = tmp_path_factory.mktemp("robot_locks")
    previous = os.environ.get("UVC_LOCK_DIR")
    os.environ["UVC_LOCK_DIR"] = str(folder)
    yield folder
    if previous is None:
        os.environ.pop("UVC_LOCK_DIR", None)
    else:
        os.environ["UVC_LOCK_DIR"] = previous


#: How long a test's stop request (planning.interrupt) may take to be withdrawn after it.
STOP_UNWIND_S = 5.0


@pytest.fixture(autouse=True)
def no_stop_request_left() -> Iterator[None]:
    """No test leaves the process-wide stop request (:mod:`planning.interrupt`) set: every
    later solve in this worker would end with ``Interrupted`` (a ``KeyboardInterrupt``,
    which takes the whole pytest worker down with the tests it still had). Only the
    signal handlers (the command line's, the mission loop's) set it, and each withdraws
    it as it unwinds (a console's preparation stops through a token of its own); an
    unwinding that ends just after its test is given ``STOP_UNWIND_S``, and a request
    still set then fails the test that left it."""
    import time

    from planning import interrupt

    yield
    deadline = time.monotonic() + STOP_UNWIND_S
    while interrupt.stop_requested() and time.monotonic() < deadline:
        time.sleep(0.02)
    if interrupt.stop_requested():
        interrupt.clear()
        pytest.fail(f"the test left planning.interrupt's stop request set for more than {STOP_UNWIND_S:g} s")
