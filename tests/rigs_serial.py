"""Serial rigs for the contract suites: each driver talks to its fake device on a pty.

Every rig runs on a :class:`SimClock` that :func:`pump` advances by one driver period
before polling, so health and odometry are deterministic while the bytes really cross
a pty. The device is reached through a symlink in a temporary folder (like
``/dev/serial/by-id/...``) so a rig can unplug and replug it. Leaving a rig closes the
driver, stops the fake and checks that no pty descriptor and no port was left open.

The rigs carry their fake (``device``, ``model``) and ``clock`` for the backend tests
(``tests/test_numato.py`` ...), which use them directly. Drive rigs put
``extra["silence"]`` (make the device stop answering) for the contract suite.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from drivers.base import Driver
from drivers.clock import SimClock
from drivers.fakes import LcusModel, NumatoModel, PtyDevice, RoboteqModel
from drivers.protocols.lcus import LcusLamp
from drivers.protocols.numato import NumatoLamp, NumatoSafety
from drivers.protocols.roboteq import RoboteqDrive
from drivers.registry import DriverContext, create
from tests.rigs import DRIVE_RIGS, LAMP_RIGS, SAFETY_RIGS, DriveRig, LampRig, SafetyRig, register

LAMP_RELAY = 3
_D = TypeVar("_D", bound=Driver)


def _of(kind: type[_D], driver: Driver) -> _D:
    """``driver`` (as made by the registry), which must be a ``kind``."""
    assert isinstance(driver, kind), f"{driver.name} is a {type(driver).__name__}, not a {kind.__name__}"
    return driver

SAFETY_GPIOS = {"door_closed": 0, "motion": 1, "estop_pressed": 2}
#: Level meaning "true" per input in the safety rig: the e-stop is wired active-low.
SAFETY_TRUE_LEVELS = {"door_closed": 1, "motion": 1, "estop_pressed": 0}
WHEEL_DIAMETER_M = 0.2
GEAR_RATIO = 20.0
COUNTS_PER_REV = 1024
WHEEL_BASE_M = 0.4
SENSOR_ADC = 4
# Replies come from a fake device thread on a pty, in wall time: on a loaded 2-core CI
# machine 50 ms was too short (a reply of the RoboteQ fake arrived late, once).
REPLY_TIMEOUT_S = 0.5


@dataclass
class SerialLampRig(LampRig):
    device: PtyDevice | None = None
    model: Any = None
    clock: SimClock | None = None
    sensor_device: PtyDevice | None = None
    sensor_model: NumatoModel | None = None


@dataclass
class SerialSafetyRig(SafetyRig):
    device: PtyDevice | None = None
    model: NumatoModel | None = None
    clock: SimClock | None = None


@dataclass
class SerialDriveRig(DriveRig):
    device: PtyDevice | None = None
    model: RoboteqModel | None = None
    clock: SimClock | None = None


def pty_descriptors() -> int:
    """How many of this process's descriptors are pty masters or slaves (Linux)."""
    fd_dir = Path("/proc/self/fd")
    count = 0
    for entry in fd_dir.iterdir():
        try:
            target = os.readlink(entry)
        except OSError:
            continue
        if target == "/dev/ptmx" or target.startswith("/dev/pts/"):
            count += 1
    return count


def pump_for(clock: SimClock, driver: Driver, device: PtyDevice | None = None) -> Callable[[], None]:
    """One driver period on the clock and a poll; with ``device`` (a fake that never
    replies), also wait until it handled every byte the driver wrote."""

    def pump() -> None:
        clock.advance(driver.period_s)
        driver.poll()
        if device is not None:
            settled(driver, device)

    return pump


def settled(driver: Driver, device: PtyDevice) -> bool:
    """True once ``device`` has handled every byte ``driver``'s port wrote."""
    return device.wait_received(driver.port.bytes_written)  # type: ignore[attr-defined]  # a serial driver's


def relay_after_settling(driver: Driver, device: PtyDevice, model: LcusModel) -> Callable[[], bool]:
    def energised() -> bool:
        settled(driver, device)
        return model.relay(1)

    return energised


@contextmanager
def _devices(*models: Any, names: tuple[str, ...]) -> Iterator[list[PtyDevice]]:
    """Fakes on ptys behind symlinks; on exit, checks no pty descriptor leaked."""
    before = pty_descriptors()
    with tempfile.TemporaryDirectory(prefix="uvc-rig-") as folder:
        devices = [
            PtyDevice(m, link_path=Path(folder) / name, name=name) for m, name in zip(models, names, strict=True)
        ]
        try:
            for d in devices:
                d.start()
            yield devices
        finally:
            for d in devices:
                d.stop()
    leaked = pty_descriptors() - before
    assert leaked <= 0, f"{leaked} pty descriptor(s) left open by {names}"


def _check_closed(driver: Driver) -> None:
    driver.close()
    for attr in ("port",):
        port = getattr(driver, attr, None)
        if port is not None:
            assert port.users == 0 and not port.connected, f"{driver.name}: port {port.url} left open"


# -- lamps -------------------------------------------------------------------------
@register(LAMP_RIGS, "numato")
@contextmanager
def numato_lamp_rig() -> Iterator[SerialLampRig]:
    model = NumatoModel()
    with _devices(model, names=("numato-lamp",)) as (device,):
        clock = SimClock()
        settings = {
            "kind": "numato", "url": device.url, "relay": LAMP_RELAY, "timeout_s": REPLY_TIMEOUT_S, "period_s": 0.1
        }
        driver = create("lamp", settings, DriverContext(clock=clock))
        rig = SerialLampRig(
            driver=_of(NumatoLamp, driver),
            energised=lambda: model.relay(LAMP_RELAY),
            pump=pump_for(clock, driver),
            unplug=device.unplug,
            has_read_back=True,
            device=device,
            model=model,
            clock=clock,
        )
        try:
            yield rig
        finally:
            _check_closed(driver)


@register(LAMP_RIGS, "lcus")
@contextmanager
def lcus_lamp_rig() -> Iterator[SerialLampRig]:
    model = LcusModel()
    with _devices(model, names=("lcus",)) as (device,):
        clock = SimClock()
        driver = create("lamp", {"kind": "lcus", "url": device.url, "period_s": 0.1}, DriverContext(clock=clock))
        rig = SerialLampRig(
            driver=_of(LcusLamp, driver),
            energised=relay_after_settling(driver, device, model),
            pump=pump_for(clock, driver, device),
            unplug=device.unplug,
            has_read_back=False,
            device=device,
            model=model,
            clock=clock,
        )
        try:
            yield rig
        finally:
            _check_closed(driver)


@register(LAMP_RIGS, "lcus+numato-adc")
@contextmanager
def lcus_sensed_lamp_rig() -> Iterator[SerialLampRig]:
    """An LCUS relay whose lamp current is measured on a Numato ADC channel."""
    relay = LcusModel()
    sensor = NumatoModel()
    with _devices(relay, sensor, names=("lcus", "numato-adc")) as (device, sensor_device):
        clock = SimClock()
        settings = {
            "kind": "lcus",
            "url": device.url,
            "period_s": 0.1,
            "timeout_s": REPLY_TIMEOUT_S,
            "sensor_url": sensor_device.url,
            "sensor_adc": SENSOR_ADC,
            "sensor_on_counts": 400,
            "sensor_off_counts": 100,
            "sensor_scale": 0.01,
        }
        driver = create("lamp", settings, DriverContext(clock=clock))
        energised = relay_after_settling(driver, device, relay)
        # The lamp current follows the relay at once: the ADC reads the relay as the
        # board has it after every frame sent so far was handled.
        sensor.adc[SENSOR_ADC] = lambda: 700 if energised() else 12
        rig = SerialLampRig(
            driver=_of(LcusLamp, driver),
            energised=energised,
            pump=pump_for(clock, driver, device),
            unplug=device.unplug,
            has_read_back=True,
            device=device,
            model=relay,
            clock=clock,
            sensor_device=sensor_device,
            sensor_model=sensor,
        )
        try:
            yield rig
        finally:
            _check_closed(driver)
            lcus = _of(LcusLamp, driver)
            assert lcus._sensor_client is not None and lcus._sensor_client.port.users == 0


# -- safety ------------------------------------------------------------------------
@register(SAFETY_RIGS, "numato")
@contextmanager
def numato_safety_rig() -> Iterator[SerialSafetyRig]:
    model = NumatoModel()
    with _devices(model, names=("numato-io",)) as (device,):
        clock = SimClock()
        settings = {
            "kind": "numato",
            "url": device.url,
            "door_closed_gpio": SAFETY_GPIOS["door_closed"],
            "motion_gpio": SAFETY_GPIOS["motion"],
            "estop_gpio": SAFETY_GPIOS["estop_pressed"],
            "door_closed_level": SAFETY_TRUE_LEVELS["door_closed"],
            "motion_level": SAFETY_TRUE_LEVELS["motion"],
            "estop_pressed_level": SAFETY_TRUE_LEVELS["estop_pressed"],
            "timeout_s": REPLY_TIMEOUT_S,
            "period_s": 0.1,
        }
        driver = create("safety", settings, DriverContext(clock=clock))

        def set_input(name: str, value: bool) -> None:
            level = SAFETY_TRUE_LEVELS[name] if value else 1 - SAFETY_TRUE_LEVELS[name]
            model.set_input(SAFETY_GPIOS[name], level)

        rig = SerialSafetyRig(
            driver=_of(NumatoSafety, driver),
            set_input=set_input,
            pump=pump_for(clock, driver),
            unplug=device.unplug,
            device=device,
            model=model,
            clock=clock,
        )
        try:
            yield rig
        finally:
            _check_closed(driver)


# -- drive -------------------------------------------------------------------------
def roboteq_settings(url: str, **overrides: Any) -> dict[str, Any]:
    settings: dict[str, Any] = {
        "kind": "roboteq",
        "url": url,
        "wheel_base_m": WHEEL_BASE_M,
        "wheel_diameter_m": WHEEL_DIAMETER_M,
        "counts_per_rev": COUNTS_PER_REV,
        "gear_ratio": GEAR_RATIO,
        "right_invert": True,  # mirrored motor: forward is negative RPM on channel 2
        "watchdog_ms": 1000,
        "timeout_s": REPLY_TIMEOUT_S,
        "period_s": 0.05,
    }
    settings.update(overrides)
    return settings


def wheel_mps(rpm: float, sign: int) -> float:
    import math

    return sign * rpm / GEAR_RATIO / 60.0 * math.pi * WHEEL_DIAMETER_M


@register(DRIVE_RIGS, "roboteq")
@contextmanager
def roboteq_drive_rig() -> Iterator[SerialDriveRig]:
    clock = SimClock()
    model = RoboteqModel(clock, counts_per_rev=COUNTS_PER_REV)
    with _devices(model, names=("roboteq",)) as (device,):
        driver = create("drive", roboteq_settings(device.url), DriverContext(clock=clock))

        def speeds() -> tuple[float, float]:
            left, right = model.output_rpm()
            return (wheel_mps(left, 1), wheel_mps(right, -1))

        def silence() -> None:
            device.silent = True

        rig = SerialDriveRig(
            driver=_of(RoboteqDrive, driver),
            wheel_speeds=speeds,
            pump=pump_for(clock, driver),
            unplug=device.unplug,
            extra={"silence": silence, "clock": clock},
            device=device,
            model=model,
            clock=clock,
        )
        try:
            yield rig
        finally:
            _check_closed(driver)
