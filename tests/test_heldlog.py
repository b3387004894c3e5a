"""Log records of a signal handler that interrupts a log write (mission.heldlog)."""

from __future__ import annotations

import io
import logging
from collections.abc import Callable, Iterator

import pytest

from mission.heldlog import emit_held, held


class _Raw(io.RawIOBase):
    """A raw stream that runs ``during`` once, in the middle of a write: as a signal
    handler would run while the buffered stream above it is flushing."""

    def __init__(self, during: Callable[[], None]) -> None:
        self.data = bytearray()
        self.during: Callable[[], None] | None = during

    def writable(self) -> bool:
        return True

    def write(self, b: bytes) -> int:  # type: ignore[override]
        step, self.during = self.during, None
        if step is not None:
            step()
        self.data += bytes(b)
        return len(b)


@pytest.fixture
def logger() -> Iterator[logging.Logger]:
    log = logging.getLogger("test_heldlog")
    log.propagate = False
    yield log
    log.handlers.clear()
    log.propagate = True


def _attach(log: logging.Logger, during: Callable[[], None]) -> tuple[_Raw, io.TextIOWrapper]:
    raw = _Raw(during)
    stream = io.TextIOWrapper(io.BufferedWriter(raw, buffer_size=1 << 16), write_through=False)  # type: ignore[type-var]
    log.addHandler(logging.StreamHandler(stream))
    log.setLevel(logging.INFO)
    return raw, stream


def test_logging_inside_an_interrupted_write_is_refused_without_holding(
    logger: logging.Logger, capsys: pytest.CaptureFixture[str]
) -> None:
    # what the mission's signal handler ran into: a traceback on stderr
    raw, stream = _attach(logger, lambda: logger.info("lamp OFF commanded"))
    logger.info("stop 3 done")
    assert "reentrant call" in capsys.readouterr().err


def test_records_held_in_an_interrupted_write_are_written_after_it(
    logger: logging.Logger, capsys: pytest.CaptureFixture[str]
) -> None:
    kept: list[tuple[logging.Handler, logging.LogRecord]] = []

    def handler() -> None:
        with held(kept):
            logger.info("lamp OFF commanded")
            logger.warning("motors: stop refused")

    raw, stream = _attach(logger, handler)
    logger.info("stop 3 done")
    assert capsys.readouterr().err == ""
    assert [r.getMessage() for _, r in kept] == ["lamp OFF commanded", "motors: stop refused"]
    emit_held(kept)
    stream.flush()
    assert kept == []
    assert raw.data.decode().splitlines() == ["stop 3 done", "lamp OFF commanded", "motors: stop refused"]
    logger.info("after")  # the handler is no longer held
    stream.flush()
    assert raw.data.decode().splitlines()[-1] == "after"
