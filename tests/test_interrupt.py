"""planning.interrupt: a stop token stops the work under it and nothing else.

The process-wide stop (:func:`planning.interrupt.request_stop`, the signal handlers') is
tested with real processes in ``test_nights_signals``; here the scoped stop of one piece
of work, which must never reach another thread's solves nor outlive its own work.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest

from planning import interrupt
from planning.dose.cover_lp import solve_cover_lp


def _blocking(release: threading.Event, cancelled: threading.Event) -> tuple[Callable[[], str], Callable[[], None]]:
    """A blocking call as a solve is, and its cancel (HiGHS's interrupt callback)."""

    def call() -> str:
        release.wait(30.0)
        return "cancelled" if cancelled.is_set() else "done"

    def cancel() -> None:
        cancelled.set()
        release.set()

    return call, cancel


def _cover_lp() -> np.ndarray:
    rng = np.random.default_rng(3)
    a = rng.uniform(0.0, 1.0, (60, 40))
    a[a < 0.7] = 0.0
    a[np.arange(60), np.arange(60) % 40] = 0.5  # every row coverable
    return a


def test_a_token_stops_the_solve_of_its_own_thread_and_no_other() -> None:
    """Two threads wait in a solve, each under its own token: requesting one ends that
    solve at once (its cancel called, Interrupted with the signal) while the other goes on
    to its own end."""
    tokens = [interrupt.StopToken(), interrupt.StopToken()]
    releases = [threading.Event(), threading.Event()]
    cancels = [threading.Event(), threading.Event()]
    out: list[object] = [None, None]
    started = [threading.Event(), threading.Event()]

    def work(k: int) -> None:
        call, cancel = _blocking(releases[k], cancels[k])

        def held() -> str:
            started[k].set()
            return call()

        with interrupt.scope(tokens[k]):
            try:
                out[k] = interrupt.run_interruptible(held, cancel, name=f"held-{k}")
            except interrupt.Interrupted as err:
                out[k] = err

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for s in started:
        assert s.wait(5.0)  # both in their solve
    t0 = time.monotonic()
    tokens[0].request(15)
    threads[0].join(5.0)
    assert not threads[0].is_alive()
    assert time.monotonic() - t0 < 1.0  # within a few polls, not when the call would end
    assert isinstance(out[0], interrupt.Interrupted) and out[0].signum == 15
    assert cancels[0].is_set()
    # the other solve is untouched by it
    time.sleep(3 * interrupt.POLL_S)
    assert threads[1].is_alive() and not cancels[1].is_set()
    releases[1].set()
    threads[1].join(5.0)
    assert out[1] == "done"
    assert not interrupt.stop_requested()


def test_a_requested_token_is_over_with_its_scope() -> None:
    """The stop of a piece of work that has ended leaves nothing behind: a real HiGHS solve
    after it, on the same thread, is optimal; in the scope, check() and a solve raise."""
    token = interrupt.StopToken()
    a = _cover_lp()
    with interrupt.scope(token):
        assert solve_cover_lp(a).objective > 0
        token.request()
        assert interrupt.stop_requested()
        with pytest.raises(interrupt.Interrupted):
            interrupt.check()
        with pytest.raises(interrupt.Interrupted) as err:
            solve_cover_lp(a)
        assert err.value.signum is None
    assert not interrupt.stop_requested()
    interrupt.check()
    assert solve_cover_lp(a).objective > 0


def test_a_nested_scope_is_stopped_by_the_outer_token_and_not_the_reverse() -> None:
    outer, inner = interrupt.StopToken(), interrupt.StopToken()
    with interrupt.scope(outer):
        with interrupt.scope(inner):
            inner.request(2)
            with pytest.raises(interrupt.Interrupted) as err:
                interrupt.check()
            assert err.value.signum == 2
        interrupt.check()  # the inner work's stop is not the outer's
        with interrupt.scope(interrupt.StopToken()):
            outer.request(15)
            with pytest.raises(interrupt.Interrupted) as err:
                interrupt.check()
            assert err.value.signum == 15
    interrupt.check()


def test_the_process_wide_stop_still_reaches_every_scope() -> None:
    """SIGINT / SIGTERM ask the whole process to stop: a solve under a token ends too."""
    release, cancelled, waiting = threading.Event(), threading.Event(), threading.Event()
    call, cancel = _blocking(release, cancelled)
    out: list[object] = []

    def held() -> str:
        waiting.set()
        return call()

    def work() -> None:
        with interrupt.scope(interrupt.StopToken()):
            try:
                out.append(interrupt.run_interruptible(held, cancel))
            except interrupt.Interrupted as err:
                out.append(err)

    t = threading.Thread(target=work)
    t.start()
    assert waiting.wait(5.0)  # in the solve, not before it
    try:
        interrupt.request_stop(2)
        t.join(5.0)
    finally:
        interrupt.clear()
    assert not t.is_alive() and cancelled.is_set()
    assert isinstance(out[0], interrupt.Interrupted) and out[0].signum == 2


def test_a_token_requested_once_keeps_its_first_signal() -> None:
    token = interrupt.StopToken()
    assert not token.requested
    token.request(15)
    token.request(2)
    assert token.requested and token.signum == 15
