"""Threads for the planner's block loops.

The LP's entries are computed in blocks of (stop, element) pairs (:data:`.irradiance.PAIR_BLOCK`),
each block a few dozen numpy calls on arrays of some 10^5 elements, written to its own rows
of the output. numpy releases the GIL inside those calls, so the blocks of one call run on
several cores at once: :func:`run_blocks` hands them to a process-wide thread pool. The
values do not depend on the number of threads (each block computes the same numbers, in
the same order within it), so neither does any plan.

The number of threads is the CPUs this process may run on (``os.sched_getaffinity``),
unless :func:`set_threads` or the environment variable ``UVC_PLAN_THREADS`` says otherwise;
1 runs every block in the calling thread. A block loop started inside a block (the
visibility code called by the irradiance code) runs in its thread, so the pool never waits
on itself.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

log = logging.getLogger(__name__)

#: Environment variable: the planner's threads (a positive integer).
THREADS_ENV = "UVC_PLAN_THREADS"

_lock = threading.Lock()
_threads: int | None = None
_pool: ThreadPoolExecutor | None = None
_pool_size = 0
_inside = threading.local()


def available_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def threads() -> int:
    """The planner's threads: :func:`set_threads`, else ``UVC_PLAN_THREADS``, else the CPUs."""
    if _threads is not None:
        return _threads
    text = os.environ.get(THREADS_ENV)
    if text:
        try:
            n = int(text)
        except ValueError:
            n = 0
        if n >= 1:
            return n
        log.warning("%s=%r is not a positive integer: using %d threads", THREADS_ENV, text, available_cpus())
    return available_cpus()


def set_threads(n: int | None) -> None:
    """Use ``n`` threads from now on (None: back to the default). A process that plans
    several rooms at once (one per process) sets 1."""
    global _threads
    if n is not None and n < 1:
        raise ValueError(f"threads must be at least 1, not {n}")
    _threads = n


def _executor(n: int) -> ThreadPoolExecutor:
    global _pool, _pool_size
    with _lock:
        if _pool is None or _pool_size != n:
            if _pool is not None:
                _pool.shutdown(wait=False)
            _pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="uvc-plan")
            _pool_size = n
        return _pool


def _marked(fn: Callable[[int], None], start: int) -> None:
    _inside.active = True
    try:
        fn(start)
    finally:
        _inside.active = False


def run_blocks(starts: Sequence[int], fn: Callable[[int], None]) -> None:
    """``fn(s)`` for every ``s`` of ``starts``, on the pool's threads (in this thread when
    one thread is asked for, when there is one block, or from inside a block). ``fn`` must
    write only what belongs to its block. The first exception any block raises is raised
    here, after every block has ended."""
    n = threads()
    if n == 1 or len(starts) < 2 or getattr(_inside, "active", False):
        for s in starts:
            fn(s)
        return
    pool = _executor(n)
    futures: list[Future[None]] = [pool.submit(_marked, fn, s) for s in starts]
    error: BaseException | None = None
    for f in futures:
        try:
            f.result()
        except BaseException as exc:  # every block ends before the first error is raised
            if error is None:
                error = exc
    if error is not None:
        raise error
