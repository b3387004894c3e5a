"""TimeWindow: whole-minute inclusive ends, midnight crossing, open ends, finish check, DST."""

from __future__ import annotations

import os
import time as _time
from collections.abc import Iterator
from datetime import UTC, datetime, time, timedelta

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.errors import ConfigError
from mission.window import TimeWindow, parse_hhmm

NIGHT = TimeWindow(time(22, 0), time(6, 0))
DAY = TimeWindow(time(9, 30), time(17, 0))


def at(hh: int, mm: int, ss: int = 0, day: int = 14) -> datetime:
    return datetime(2026, 12, day, hh, mm, ss)


@pytest.mark.parametrize(
    ("window", "now", "allowed"),
    [
        (DAY, at(9, 29, 59), False),
        (DAY, at(9, 30), True),
        (DAY, at(12, 0), True),
        (DAY, at(17, 0, 59), True),  # not_after is an inclusive minute
        (DAY, at(17, 1), False),
        (NIGHT, at(21, 59, 59), False),
        (NIGHT, at(22, 0), True),
        (NIGHT, at(23, 59, 59), True),
        (NIGHT, at(0, 0), True),
        (NIGHT, at(6, 0, 30), True),
        (NIGHT, at(6, 1), False),
        (NIGHT, at(12, 0), False),
        (TimeWindow(time(22, 0), None), at(23, 0), True),
        (TimeWindow(time(22, 0), None), at(1, 0), False),  # only not_before: until midnight
        (TimeWindow(None, time(6, 0)), at(0, 0), True),
        (TimeWindow(None, time(6, 0)), at(7, 0), False),
        (TimeWindow(), at(13, 13), True),
        (TimeWindow(time(2, 0), time(2, 0)), at(2, 0, 59), True),  # a one-minute window
        (TimeWindow(time(2, 0), time(2, 0)), at(2, 1), False),
        (TimeWindow(time(2, 0), time(2, 0)), at(1, 59), False),
    ],
)
def test_allows(window: TimeWindow, now: datetime, allowed: bool) -> None:
    assert window.allows(now) is allowed


@given(
    st.integers(0, 1439), st.integers(0, 1439), st.integers(0, 1439),
)
def test_allows_minute_matches_walking_the_clock(nb: int, na: int, minute: int) -> None:
    window = TimeWindow(time(nb // 60, nb % 60), time(na // 60, na % 60))
    allowed = set()
    m = nb
    while True:  # reference: walk from not_before to not_after, wrapping at midnight
        allowed.add(m)
        if m == na:
            break
        m = (m + 1) % 1440
    assert window.allows_minute(minute) is (minute in allowed)
    assert window.crosses_midnight is (nb > na)


def test_aware_now_is_converted_to_local_time() -> None:
    aware = datetime(2026, 12, 14, 23, 30, tzinfo=UTC)
    local = aware.astimezone().replace(tzinfo=None)
    assert NIGHT.allows(aware) is NIGHT.allows(local)
    assert NIGHT.explain(aware) == NIGHT.explain(local)


def test_default_now_is_the_local_clock() -> None:
    assert TimeWindow().allows() is True
    assert TimeWindow(time(0, 0), time(23, 59)).allows() is True
    later = datetime.now() + timedelta(hours=12)  # a one-minute window half a day away
    assert TimeWindow(time(later.hour, later.minute), time(later.hour, later.minute)).allows() is False


def test_from_config() -> None:
    assert TimeWindow.from_config({"not_before": "22:00", "not_after": "06:00"}) == NIGHT
    assert TimeWindow.from_config({"not_before": None, "not_after": "06:00"}) == TimeWindow(None, time(6, 0))
    assert TimeWindow.from_config({}) == TimeWindow()


@pytest.mark.parametrize("value", ["6:00", "24:00", "06:60", "0600", "ab:cd", "06:00:00", "", "٠٦:٠٠", 600])
def test_from_config_rejects_bad_times_in_one_line(value: object) -> None:
    with pytest.raises(ConfigError) as info:
        TimeWindow.from_config({"not_after": value}, file="m.toml")
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"m.toml: schedule.not_after = {value!r}: must be a time of day HH:MM")


def test_from_config_rejects_unknown_key() -> None:
    with pytest.raises(ConfigError, match=r"schedule.not_befor = '22:00': unknown key"):
        TimeWindow.from_config({"not_befor": "22:00"})


def test_parse_hhmm() -> None:
    assert parse_hhmm("00:00", field="f") == time(0, 0)
    assert parse_hhmm("23:59", field="f") == time(23, 59)


def test_constructor_rejects_seconds_and_non_times() -> None:
    with pytest.raises(ValueError, match="whole-minute"):
        TimeWindow(time(22, 0, 30), None)
    with pytest.raises(ValueError, match="naive"):
        TimeWindow(None, time(6, 0, tzinfo=UTC))
    with pytest.raises(TypeError):
        TimeWindow("22:00", None)  # type: ignore[arg-type]  # the error under test


def test_ends_at_and_remaining_across_midnight() -> None:
    assert NIGHT.ends_at(at(23, 0)) == at(6, 1, day=15)  # evening part closes tomorrow
    assert NIGHT.ends_at(at(3, 0)) == at(6, 1)  # morning part closes today
    assert NIGHT.ends_at(at(12, 0)) is None  # outside
    assert TimeWindow(time(22, 0), None).ends_at(at(23, 0)) is None
    assert NIGHT.remaining_s(at(23, 0)) == pytest.approx(7 * 3600 + 60)
    assert NIGHT.remaining_s(at(12, 0)) == 0.0
    assert TimeWindow().remaining_s(at(12, 0)) is None


def test_opens_at() -> None:
    assert NIGHT.opens_at(at(12, 0)) == at(22, 0)
    assert DAY.opens_at(at(18, 0)) == at(9, 30, day=15)
    assert DAY.opens_at(at(8, 0)) == at(9, 30)
    assert TimeWindow(None, time(6, 0)).opens_at(at(7, 0)) == at(0, 0, day=15)
    assert NIGHT.opens_at(at(23, 0)) == at(23, 0)


def test_latest_finish_ok() -> None:
    left_s = 7 * 3600 + 60  # 23:00 -> 06:01 (06:00 is an allowed minute)
    assert NIGHT.latest_finish_ok(at(23, 0), left_s) is True
    assert NIGHT.latest_finish_ok(at(23, 0), left_s + 1) is False
    assert NIGHT.latest_finish_ok(at(12, 0), 60) is False  # outside the window: never ok
    assert TimeWindow(time(22, 0), None).latest_finish_ok(at(23, 0), 10 * 3600) is True  # no end
    assert TimeWindow().latest_finish_ok(at(12, 0), 1e9) is True
    with pytest.raises(ValueError):
        NIGHT.latest_finish_ok(at(23, 0), -1)


def test_check_finish_reasons() -> None:
    assert NIGHT.check_finish(at(23, 0), 3600) is None
    late = NIGHT.check_finish(at(5, 0), 2 * 3600)
    assert late is not None and "\n" not in late
    assert "2 h 00 min" in late and "05:00" in late and "1 h 01 min left" in late
    outside = NIGHT.check_finish(at(12, 0), 60)
    assert outside is not None and "outside" in outside


def test_explain() -> None:
    assert NIGHT.explain(at(23, 0)) == (
        "23:00 is inside the window 22:00..06:00 (crosses midnight); it closes after 06:00 (in 7 h 01 min)"
    )
    assert NIGHT.explain(at(12, 0)) == (
        "12:00 is outside the window 22:00..06:00 (crosses midnight); it opens at 22:00 (in 10 h 00 min)"
    )
    assert TimeWindow(time(22, 0), None).explain(at(23, 0)) == "23:00 is inside the window 22:00..--:--; no end time"
    assert TimeWindow().explain(at(3, 0)) == "03:00: no time window set, a start is always allowed"


@pytest.fixture
def berlin() -> Iterator[None]:
    old = os.environ.get("TZ")
    os.environ["TZ"] = "Europe/Berlin"
    _time.tzset()
    try:
        yield
    finally:
        if old is None:
            del os.environ["TZ"]
        else:
            os.environ["TZ"] = old
        _time.tzset()


def test_remaining_counts_real_seconds_across_dst(berlin: None) -> None:
    # Night of 28/29 March 2026: Berlin clocks jump from 02:00 to 03:00.
    now = datetime(2026, 3, 28, 23, 0)
    wall_clock_s = (datetime(2026, 3, 29, 6, 1) - now).total_seconds()
    assert wall_clock_s == 7 * 3600 + 60
    assert NIGHT.remaining_s(now) == pytest.approx(6 * 3600 + 60)
    assert NIGHT.latest_finish_ok(now, 6.5 * 3600) is False
    assert NIGHT.latest_finish_ok(now, 6 * 3600) is True
    assert timedelta(seconds=NIGHT.remaining_s(now) or 0) < timedelta(seconds=wall_clock_s)
