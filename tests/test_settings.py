"""The typed settings base (drivers/settings.py): strict, closed, one-line errors."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import Field, ValidationError

from drivers.clock import SimClock
from drivers.errors import DriverConfigError
from drivers.registry import DriverContext, create
from drivers.settings import Bool, PositiveFloat, PositiveInt, Settings, Words, parse


class Table(Settings):
    retired = {"old_s": "renamed: write period_s"}

    period_s: PositiveFloat = Field(default=1.0, description="a period")
    count: PositiveInt = Field(default=1, description="a count")
    flag: Bool = Field(default=False, description="a flag")


def refused(table: dict[str, Any]) -> str:
    with pytest.raises(DriverConfigError) as info:
        parse(Table, table, error=DriverConfigError, file="t.toml", prefix="x", words=Words(unknown="unknown setting"))
    text = str(info.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ({"period": 2.0}, "t.toml: x.period = 2.0: unknown setting (did you mean period_s?)"),
        ({"qqq": 2.0}, "t.toml: x.qqq = 2.0: unknown setting (expected one of period_s, count, flag)"),
        ({"period_s": True}, "t.toml: x.period_s = True: must be a positive number"),
        ({"period_s": "1"}, "t.toml: x.period_s = '1': must be a positive number"),
        ({"period_s": -1}, "t.toml: x.period_s = -1.0: must be a positive number"),
        ({"period_s": float("nan")}, "t.toml: x.period_s = nan: must be a finite number"),
        ({"count": 2.0}, "t.toml: x.count = 2.0: must be a positive integer"),
        ({"count": True}, "t.toml: x.count = True: must be a positive integer"),
        ({"flag": 1}, "t.toml: x.flag = 1: must be true or false"),
        ({"old_s": 3}, "t.toml: x.old_s = 3: renamed: write period_s"),
    ],
)
def test_bad_values_are_one_line(table: dict[str, Any], expected: str) -> None:
    assert refused(table) == expected


class Listed(Settings):
    events: list[Table] = Field(default_factory=list, description="tables in a list")
    pose: list[float] = Field(default_factory=list, description="numbers in a list")


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        ({"events": [{}, {}, {"period_s": -2}]}, "t.toml: events[2].period_s = -2.0: must be a positive number"),
        ({"events": [{"perod_s": 1.0}]}, "t.toml: events[0].perod_s = 1.0: unknown setting (did you mean period_s?)"),
        ({"events": [{}, 3]}, "t.toml: events[1] = 3: must be a table"),
        ({"events": 5}, "t.toml: events = 5: must be a list"),
        ({"pose": [0.0, True]}, "t.toml: pose = [0.0, True]: must be"),  # a list of numbers is named whole
    ],
)
def test_an_index_into_a_list_of_tables_is_named(table: dict[str, Any], expected: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        parse(Listed, table, error=DriverConfigError, file="t.toml", words=Words(unknown="unknown setting"))
    assert str(info.value).startswith(expected), str(info.value)


def test_good_values_are_typed() -> None:
    table = parse(Table, {"period_s": 2, "count": 3, "flag": True}, error=DriverConfigError)
    assert (table.period_s, table.count, table.flag) == (2.0, 3, True) and isinstance(table.period_s, float)


def test_a_bad_value_in_code_names_the_field() -> None:
    with pytest.raises(ValidationError, match="period_s must be a positive number, got 0.0"):
        Table(period_s=0)


@pytest.mark.parametrize(
    ("role", "table", "expected"),
    [
        ("lamp", {"kind": "numato", "url": "/dev/null", "rellay": 1},
         "m.toml: drivers.lamp.rellay = 1: unknown setting (did you mean relay?)"),
        ("lamp", {"kind": "numato", "url": "/dev/null", "relay": True}, "m.toml: drivers.lamp.relay = True: must be"),
        ("drive", {"kind": "roboteq", "url": "/dev/null", "wheel_base_m": True, "wheel_diameter_m": 0.2,
                   "counts_per_rev": 4096}, "m.toml: drivers.drive.wheel_base_m = True: must be a positive number"),
        ("battery", {"kind": "roboteq", "url": "/dev/null", "empty_volts": 21, "full_volts": 25.4, "period_s": False},
         "m.toml: drivers.battery.period_s = False: must be a positive number of seconds"),
        ("drive", {"kind": "roboteq", "url": "/dev/null", "wheel_base_m": 0.4, "wheel_diameter_m": 0.2,
                   "counts_per_rev": 4096, "max_rpm": 100.0},
         "m.toml: drivers.drive.max_rpm = 100.0: unknown setting unless command = \"go\""),
        ("lamp", {"kind": "lcus", "url": "/dev/null", "sensor_scale": 2.0},
         "m.toml: drivers.lamp.sensor_scale = 2.0: unknown setting without sensor_url"),
    ],
)
def test_driver_settings_are_strict_and_closed(role: str, table: dict[str, Any], expected: str) -> None:
    with pytest.raises(DriverConfigError) as info:
        create(role, table, DriverContext(clock=SimClock(), config_file="m.toml"))
    assert str(info.value).startswith(expected), str(info.value)
