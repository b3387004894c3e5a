"""Stopping a long solve when the process is asked to stop (SIGINT / SIGTERM).

HiGHS runs a solve in C++ for up to minutes on a big room. While it does, the thread
that called it executes no Python code, so a Python signal handler (and the
``KeyboardInterrupt`` of Ctrl-C) waits for the solve to end: 95-165 s on the HRI Lab.
:func:`run_interruptible` runs a blocking, GIL-releasing call (``Highs.run``) on a
helper thread while the calling thread waits in short slices, so that:

* in the main thread a signal handler runs at once; whatever it raises (the
  ``KeyboardInterrupt`` of SIGINT, the command line's :class:`Interrupted`) cancels the
  solve through the ``cancel`` callback and propagates;
* in any thread, :func:`request_stop` (the application's signal handler calls it) ends
  every running solve the same way, with :class:`Interrupted`: the mission's compensation
  pass solves on a worker thread, which no signal reaches;
* a :class:`StopToken` stops one piece of work and nothing else: a thread runs that work
  inside :func:`scope` ``(token)``, and :meth:`StopToken.request` ends the solves (and
  :func:`check`) of the threads working under it, now and later, while the solves of every
  other thread go on. A stop of one piece of work (an operator quitting a console whose
  mission is still being prepared) can therefore never reach another one that starts
  meanwhile or after it, and there is nothing to withdraw when it is over.

The planning package knows nothing of signals or of the application: the mission layer
installs the handlers and calls :func:`request_stop` / :func:`clear`, or gives its work a
token.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

T = TypeVar("T")

#: How often a waiting thread looks at the stop request (s).
POLL_S = 0.05
#: How long a cancelled solve may take to return before the wait gives up on it (s).
CANCEL_WAIT_S = 1.0

_stop = threading.Event()
_stop_signal: list[int | None] = [None]
#: per thread: the tokens of the scopes it is in (innermost last)
_scopes = threading.local()


class Interrupted(KeyboardInterrupt):
    """The process was asked to stop (``signum``: the signal, if one) while planning."""

    def __init__(self, signum: int | None = None) -> None:
        self.signum = signum
        super().__init__(signal_name(signum) if signum is not None else "stop requested")


def signal_name(signum: int | None) -> str:
    if signum is None:
        return "a stop request"
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class StopToken:
    """A stop request of one piece of work (see :func:`scope`); safe from any thread and
    from a signal handler. Once requested it stays requested: a token is used once."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum: int | None = None

    def request(self, signum: int | None = None) -> None:
        """Stop the work under this token (idempotent; the first signal is kept)."""
        if not self._event.is_set():
            self.signum = signum
            self._event.set()

    @property
    def requested(self) -> bool:
        return self._event.is_set()


def _tokens() -> list[StopToken]:
    tokens: list[StopToken] | None = getattr(_scopes, "tokens", None)
    if tokens is None:
        tokens = []
        _scopes.tokens = tokens
    return tokens


@contextmanager
def scope(token: StopToken) -> Iterator[StopToken]:
    """The calling thread works under ``token`` (and under any scope it is already in)
    until the block ends."""
    tokens = _tokens()
    tokens.append(token)
    try:
        yield token
    finally:
        tokens.remove(token)


def request_stop(signum: int | None = None) -> None:
    """Ask every running and future solve to stop (until :func:`clear`). Safe from a
    signal handler and from any thread."""
    _stop_signal[0] = signum
    _stop.set()


def clear() -> None:
    _stop.clear()
    _stop_signal[0] = None


def stop_requested() -> bool:
    """A stop was requested for the whole process, or for a scope the calling thread is in."""
    return _stop.is_set() or any(t.requested for t in _tokens())


def check() -> None:
    """Raise :class:`Interrupted` if a stop was requested (for the process, or for a scope
    the calling thread is in)."""
    _check(tuple(_tokens()))


def _check(tokens: tuple[StopToken, ...]) -> None:
    if _stop.is_set():
        raise Interrupted(_stop_signal[0])
    for token in tokens:
        if token.requested:
            raise Interrupted(token.signum)


def run_interruptible(call: Callable[[], T], cancel: Callable[[], None], *, name: str = "solve") -> T:
    """``call()`` on a helper thread; the caller waits in slices of :data:`POLL_S`.

    If the wait is interrupted (an exception raised by a signal handler in the main
    thread, :func:`request_stop` from anywhere, or the token of a :func:`scope` the caller
    is in), ``cancel()`` is called (it must make
    ``call`` return soon: HiGHS's interrupt callback), the helper is given
    :data:`CANCEL_WAIT_S` to return, and the exception propagates. ``call``'s own
    result or exception is passed on otherwise.
    """
    tokens = tuple(_tokens())  # the caller's scopes (the helper thread is in none)
    _check(tokens)
    done = threading.Event()
    result: list[T] = []
    failure: list[BaseException] = []

    def body() -> None:
        try:
            result.append(call())
        except BaseException as err:  # passed on to the caller
            failure.append(err)
        finally:
            done.set()

    helper = threading.Thread(target=body, name=name, daemon=True)
    helper.start()
    try:
        while not done.wait(POLL_S):
            _check(tokens)
    except BaseException:
        cancel()
        done.wait(CANCEL_WAIT_S)
        raise
    if failure:
        raise failure[0]
    return result[0]
