"""The planner's threads (planning.dose.parallel): every block runs once, errors reach the
caller after every block has ended, a block loop inside a block runs in its thread, and a
plan made on several threads is the plan made on one."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import shapely

from planning.dose import parallel
from planning.dose.planner import PlanSettings, plan_dose


@pytest.fixture(autouse=True)
def _default_threads() -> Iterator[None]:
    yield
    parallel.set_threads(None)


def test_every_block_runs_once_on_the_pool() -> None:
    parallel.set_threads(2)
    seen: list[int] = []
    names: set[str] = set()
    guard = threading.Lock()

    def block(s: int) -> None:
        time.sleep(0.01)
        with guard:
            seen.append(s)
            names.add(threading.current_thread().name)

    parallel.run_blocks(range(0, 40, 4), block)
    assert sorted(seen) == list(range(0, 40, 4))
    assert all(n.startswith("uvc-plan") for n in names) and len(names) == 2


def test_one_thread_runs_in_the_caller() -> None:
    parallel.set_threads(1)
    names: set[str] = set()
    parallel.run_blocks(range(5), lambda s: names.add(threading.current_thread().name))
    assert names == {threading.current_thread().name}


def test_the_first_error_is_raised_after_every_block_ended() -> None:
    parallel.set_threads(2)
    ended: list[int] = []

    def block(s: int) -> None:
        if s == 0:
            raise ValueError("block 0 failed")
        time.sleep(0.02)
        ended.append(s)

    with pytest.raises(ValueError, match="block 0 failed"):
        parallel.run_blocks(range(6), block)
    assert sorted(ended) == [1, 2, 3, 4, 5]


def test_a_block_loop_inside_a_block_runs_in_its_thread() -> None:
    """Two threads, each block waiting on an inner loop: on the pool that would wait for
    threads that are all busy; inline it ends."""
    parallel.set_threads(2)
    inner: list[tuple[int, int, str]] = []
    guard = threading.Lock()

    def outer(s: int) -> None:
        me = threading.current_thread().name

        def leaf(k: int) -> None:
            with guard:
                inner.append((s, k, threading.current_thread().name))

        parallel.run_blocks(range(3), leaf)
        assert all(name == me for (o, _, name) in inner if o == s)

    done = threading.Event()

    def run() -> None:
        parallel.run_blocks(range(4), outer)
        done.set()

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(10.0)
    assert done.is_set(), "a nested block loop waited on the pool"
    assert sorted((o, k) for o, k, _ in inner) == [(o, k) for o in range(4) for k in range(3)]


def test_threads_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(parallel.THREADS_ENV, "3")
    assert parallel.threads() == 3
    monkeypatch.setenv(parallel.THREADS_ENV, "none")
    assert parallel.threads() == parallel.available_cpus()
    parallel.set_threads(1)
    assert parallel.threads() == 1
    with pytest.raises(ValueError):
        parallel.set_threads(0)


def test_a_plan_on_two_threads_is_the_plan_on_one() -> None:
    """An L-shaped room (a reflex corner, so shadows and disc views), robust stops: the
    same stops, dwell and claim on one thread and on two."""
    room = shapely.Polygon([(0, 0), (4, 0), (4, 2), (2, 2), (2, 3.5), (0, 3.5)])
    reachable = room.buffer(-0.4, join_style="mitre")
    settings = PlanSettings(room_eps_m=0.1, eps_m=0.3, position_error_m=0.1)
    plans = []
    for n in (1, 2):
        parallel.set_threads(n)
        plans.append(plan_dose(room, reachable, settings))
    one, two = plans
    assert one.total_dwell_s > 0
    assert np.array_equal(one.stops_xy, two.stops_xy)
    assert np.array_equal(one.dwell_s, two.dwell_s)
    assert one.claimed_coverage_pct == two.claimed_coverage_pct
    assert one.stats["disc_views"] == two.stats["disc_views"] > 0


def test_an_audit_on_two_threads_is_the_audit_on_one() -> None:
    """The audit adds the stops' doses in stop order whatever the threads: the same dose
    at every sample, bit for bit."""
    from planning.dose.audit import audit_dose
    from planning.dose.lamp import LampModel

    room = shapely.Polygon([(0, 0), (4, 0), (4, 2), (2, 2), (2, 3.5), (0, 3.5)])
    stops = np.array([[0.6, 0.6], [3.3, 1.2], [1.0, 2.9], [1.5, 1.5], [2.5, 0.8], [0.7, 1.8],
                      [3.6, 0.5], [1.2, 3.1], [0.9, 1.0]])
    dwell = np.linspace(50.0, 250.0, len(stops))
    audits = []
    for n in (1, 2):
        parallel.set_threads(n)
        audits.append(audit_dose(room, stops, dwell, LampModel(), spacing_m=0.05))
    one, two = audits
    assert 0 < one.coverage_pct < 100
    assert np.array_equal(one.dose_j_m2, two.dose_j_m2)
    assert one.coverage_pct == two.coverage_pct
