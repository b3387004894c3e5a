"""Test rigs: a driver wired to the thing it drives (a fake device on a pty, an ODrive
fake on a python-can virtual bus, the sim world), for the contract suites
``tests/test_contract_*.py``, which run every interface's tests over every rig.

Each backend's test module contributes rig factories to the lists below via
``tests/rigs_<backend>.py`` (imported at the bottom). A factory is a context manager
function yielding a rig with its driver constructed but not opened; leaving the
context closes the driver and the fake and checks nothing was left open.

Rigs for real hardware are added when ``UVC_HARDWARE=1`` (see ``rigs_hardware``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any

from drivers.base import DriveBase, Lamp, SafetyInputs


@dataclass
class LampRig:
    driver: Lamp
    #: True if the device's lamp output is energised right now (fake's own state).
    energised: Callable[[], bool]
    #: Give the device / clock time to act (one control period), then poll the driver.
    pump: Callable[[], None]
    #: Simulate unplugging (port closed, bus gone); None when the rig cannot.
    unplug: Callable[[], None] | None = None
    #: True when the device can report the lamp state back (relay read-back / sensor).
    has_read_back: bool = True


@dataclass
class SafetyRig:
    driver: SafetyInputs
    #: Set a physical input: name in {"door_closed", "motion", "estop_pressed"}.
    set_input: Callable[[str, bool], None]
    pump: Callable[[], None]
    unplug: Callable[[], None] | None = None


@dataclass
class DriveRig:
    driver: DriveBase
    #: The wheel speeds (m/s) the device is actually running at (fake's own state).
    wheel_speeds: Callable[[], tuple[float, float]]
    pump: Callable[[], None]
    unplug: Callable[[], None] | None = None
    extra: dict[str, Any] | None = None


RigFactory = Callable[[], AbstractContextManager[Any]]

LAMP_RIGS: dict[str, RigFactory] = {}
SAFETY_RIGS: dict[str, RigFactory] = {}
DRIVE_RIGS: dict[str, RigFactory] = {}


def register(table: dict[str, RigFactory], name: str) -> Callable[[RigFactory], RigFactory]:
    def deco(factory: RigFactory) -> RigFactory:
        table[name] = factory
        return factory

    return deco


def _load() -> Iterator[str]:
    import importlib

    for mod in ("tests.rigs_sim", "tests.rigs_serial", "tests.rigs_odrive", "tests.rigs_hardware"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as err:
            if err.name != mod:
                raise
            continue
        yield mod


LOADED = list(_load())
