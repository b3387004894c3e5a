"""Rigs for the sim backends (:mod:`drivers.sim.devices`), registered under ``"sim"``.

Each rig owns a fresh :class:`SimClock` and :class:`SimWorld` (open floor, wheels that
follow commands at once); ``pump`` steps the world by one driver period and polls.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from drivers.clock import SimClock
from drivers.sim.devices import SimDrive, SimLamp, SimSafety
from drivers.sim.world import RobotSpec, SimWorld
from tests.rigs import DRIVE_RIGS, LAMP_RIGS, SAFETY_RIGS, DriveRig, LampRig, SafetyRig, register


def _world() -> SimWorld:
    return SimWorld(SimClock(), robot=RobotSpec(wheel_accel_mps2=None))


@register(LAMP_RIGS, "sim")
@contextmanager
def sim_lamp_rig() -> Iterator[LampRig]:
    world = _world()
    lamp = SimLamp("lamp", world)

    def pump() -> None:
        world.step(lamp.period_s)
        lamp.poll()

    try:
        yield LampRig(
            driver=lamp, energised=lambda: world.lamp_energised, pump=pump, unplug=lambda: world.unplug("lamp")
        )
    finally:
        lamp.close()
        assert not lamp.is_open


@register(SAFETY_RIGS, "sim")
@contextmanager
def sim_safety_rig() -> Iterator[SafetyRig]:
    world = _world()
    safety = SimSafety("safety", world)

    def pump() -> None:
        world.step(safety.period_s)
        safety.poll()

    try:
        yield SafetyRig(driver=safety, set_input=world.set_input, pump=pump, unplug=lambda: world.unplug("safety"))
    finally:
        safety.close()
        assert not safety.is_open


@register(DRIVE_RIGS, "sim")
@contextmanager
def sim_drive_rig() -> Iterator[DriveRig]:
    world = _world()
    drive = SimDrive("drive", world)

    def pump() -> None:
        world.step(drive.period_s)
        drive.poll()

    try:
        yield DriveRig(
            driver=drive,
            wheel_speeds=world.wheel_speeds,
            pump=pump,
            unplug=lambda: world.unplug("drive"),
            extra={"world": world, "silence": lambda: world.silence("drive")},
        )
    finally:
        drive.close()
        assert not drive.is_open
        assert world.commanded_wheels() == (0.0, 0.0), "closing the drive must leave the motors stopped"
