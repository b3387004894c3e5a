"""What the ros2 tests share: the test session's own ROS domain on loopback, a mission-side
runtime, the test robot node, and waiting on the real graph with a wall-clock deadline.

Every test session runs on its own ``ROS_DOMAIN_ID`` (from the pid, in 10..99; override
with ``UVC_TEST_ROS_DOMAIN_ID``) with discovery limited to this host, so parallel runs on
one machine do not see each other's topics. It is set when this module is imported, before
any rclpy context exists (the conftest imports it)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable


def _session_domain() -> int:
    """10..99 from the pid; the workers of one pytest-xdist run (gw0, gw1, ...) get
    distinct ones, from their parent's pid and their own number."""
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if count > 1 and worker.startswith("gw") and worker[2:].isdigit() and count <= 90:
        return 10 + (os.getppid() % (90 // count)) * count + int(worker[2:]) % count  # a restarted gw2: 0
    return 10 + os.getpid() % 90


os.environ["ROS_DOMAIN_ID"] = os.environ.get("UVC_TEST_ROS_DOMAIN_ID", str(_session_domain()))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOCALHOST_ONLY"] = "1"  # the older spelling, for older rmw layers

#: The longest a test waits for the graph (discovery, a message) before it fails.
GRAPH_TIMEOUT_S = 10.0


def wait_for(what: str, predicate: Callable[[], bool], timeout_s: float = GRAPH_TIMEOUT_S,
             poll: Callable[[], object] | None = None) -> None:
    """Wait (wall clock: the graph runs in real time) until ``predicate()``; fail naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if poll is not None:
            poll()
        if predicate():
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.005)
