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
