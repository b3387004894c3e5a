"""Log records held back while a signal handler runs, emitted once it has returned.

A signal handler runs in the main thread between two bytecodes, possibly while that
thread is inside a log handler writing to its stream. Logging from the handler then
re-enters the same buffered stream, which Python refuses ("reentrant call inside
<_io.BufferedWriter>"), and logging prints a traceback to stderr. The mission's signal
handler switches the lamp off at once, and the drivers log that; so it runs
:func:`held` around that work, and the run emits the records afterwards
(:func:`emit_held`), on the handlers that would have taken them, in order.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager


class _Hold(logging.Filter):
    """A handler filter that keeps every record it sees (and lets none through)."""

    def __init__(self, handler: logging.Handler, into: list[tuple[logging.Handler, logging.LogRecord]]) -> None:
        super().__init__()
        self.handler = handler
        self.into = into

    def filter(self, record: logging.LogRecord) -> bool:
        self.into.append((self.handler, record))
        return False


def _handlers() -> list[logging.Handler]:
    """Every handler of the root logger and of the loggers made so far."""
    found: list[logging.Handler] = list(logging.root.handlers)
    for logger in list(logging.Logger.manager.loggerDict.values()):
        if isinstance(logger, logging.Logger):
            found.extend(h for h in logger.handlers if h not in found)
    return found


@contextmanager
def held(into: list[tuple[logging.Handler, logging.LogRecord]]) -> Iterator[None]:
    """Records logged inside the block go to ``into`` (with the handler each was meant
    for) instead of being written."""
    holds = [_Hold(h, into) for h in _handlers()]
    for hold in holds:
        hold.handler.addFilter(hold)
    try:
        yield
    finally:
        for hold in holds:
            hold.handler.removeFilter(hold)


def emit_held(records: list[tuple[logging.Handler, logging.LogRecord]]) -> None:
    """Write the records :func:`held` kept, in order, and forget them. Call it outside any
    signal handler."""
    while records:
        handler, record = records.pop(0)
        handler.handle(record)
