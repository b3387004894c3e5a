"""Contract rigs on real serial hardware, registered only when ``UVC_HARDWARE=1``.

Run e.g. ``UVC_HARDWARE=1 UVC_HW_NUMATO_URL=/dev/serial/by-id/usb-Numato... python -m
pytest tests/test_contract_lamp.py -k hw``. Each rig needs its variables; a rig whose
variables are missing is not registered. Real time (:class:`MonotonicClock`); the
rigs cannot unplug or silence a device (``unplug=None``, ``extra["silence"]=None``),
so those contract tests check the closed-driver path instead.

Numato lamp (``hw-numato``) - put a dummy load on the relay, never a UV lamp:
  ``UVC_HW_NUMATO_URL``, ``UVC_HW_NUMATO_LAMP_RELAY`` (default 0), optional
  ``UVC_HW_NUMATO_LAMP_SENSE_GPIO``: a GPIO wired to the relay's contact (1 =
  energised) for an independent check; without it "energised" is the relay read-back.
Numato safety (``hw-numato``): ``UVC_HW_NUMATO_URL``, ``UVC_HW_NUMATO_SAFETY_GPIOS``
  (``door,motion,estop`` inputs, e.g. ``0,1,2``) and ``UVC_HW_NUMATO_SAFETY_DRIVE_GPIOS``
  (three outputs wired to those inputs, e.g. ``3,4,5``: the suite sets the inputs
  through them; "true" is level 1).
LCUS lamp (``hw-lcus``): ``UVC_HW_LCUS_URL``, ``UVC_HW_LCUS_CHANNEL`` (default 1) and
  ``UVC_HW_LCUS_SENSE_GPIO`` on the Numato at ``UVC_HW_NUMATO_URL`` wired to the relay
  contact (the LCUS board cannot be read back, so the rig needs that wire).
RoboteQ drive (``hw-roboteq``) - wheels off the ground: ``UVC_HW_ROBOTEQ_URL``,
  ``UVC_HW_ROBOTEQ_WHEEL_BASE_M``, ``UVC_HW_ROBOTEQ_WHEEL_DIAMETER_M``,
  ``UVC_HW_ROBOTEQ_COUNTS_PER_REV``, optional ``UVC_HW_ROBOTEQ_GEAR_RATIO`` (1) and
  ``UVC_HW_ROBOTEQ_RIGHT_INVERT`` (0). Wheel speeds are read back with ``?S``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from drivers.base import Driver
from drivers.clock import MonotonicClock
from drivers.protocols.numato import DEFAULT_BAUDRATE as NUMATO_BAUDRATE
from drivers.protocols.numato import NumatoLink
from drivers.protocols.roboteq import RoboteqDrive, RoboteqLink
from drivers.protocols.serialport import PortClient, PortSettings, SerialPort, shared_port
from drivers.registry import DriverContext, create
from tests.rigs import DRIVE_RIGS, LAMP_RIGS, SAFETY_RIGS, DriveRig, LampRig, SafetyRig, register

ENABLED = os.environ.get("UVC_HARDWARE") == "1"
SAFETY_NAMES = ("door_closed", "motion", "estop_pressed")


def _env(name: str) -> str | None:
    value = os.environ.get(name, "").strip()
    return value or None


def _ints(name: str, count: int) -> list[int] | None:
    value = _env(name)
    if value is None:
        return None
    parts = [int(p) for p in value.split(",")]
    if len(parts) != count:
        raise ValueError(f"{name} must list {count} integers, got {value!r}")
    return parts


def _pump(driver: Driver) -> Callable[[], None]:
    def pump() -> None:
        time.sleep(driver.period_s)
        driver.poll()

    return pump


@contextmanager
def _helper(port: SerialPort) -> Iterator[PortClient]:
    """A second client on a driver's port, for the rig's own independent reads."""
    client = PortClient(port, priority=50)
    client.open()
    try:
        yield client
    finally:
        client.close()


def _numato_sense_port(context: DriverContext, url: str) -> SerialPort:
    return shared_port(
        context.shared, url, context.clock, PortSettings(NUMATO_BAUDRATE), config_file=None, field="UVC_HW_NUMATO_URL"
    )


def _register_numato(url: str) -> None:
    relay = int(_env("UVC_HW_NUMATO_LAMP_RELAY") or 0)
    sense = _env("UVC_HW_NUMATO_LAMP_SENSE_GPIO")

    @register(LAMP_RIGS, "hw-numato")
    @contextmanager
    def numato_lamp() -> Iterator[LampRig]:
        context = DriverContext(clock=MonotonicClock())
        driver: Any = create("lamp", {"kind": "numato", "url": url, "relay": relay}, context)
        with _helper(driver.port) as client:
            link = NumatoLink(client, 0.2)

            def energised() -> bool:
                if sense is not None:
                    return link.gpio_read(int(sense)) == 1
                return link.relay_read(relay)

            try:
                yield LampRig(driver, energised, _pump(driver), None, has_read_back=True)
            finally:
                driver.close()

    inputs = _ints("UVC_HW_NUMATO_SAFETY_GPIOS", 3)
    outputs = _ints("UVC_HW_NUMATO_SAFETY_DRIVE_GPIOS", 3)
    if inputs is None or outputs is None:
        return

    @register(SAFETY_RIGS, "hw-numato")
    @contextmanager
    def numato_safety() -> Iterator[SafetyRig]:
        context = DriverContext(clock=MonotonicClock())
        settings = {
            "kind": "numato", "url": url, "door_closed_gpio": inputs[0], "motion_gpio": inputs[1],
            "estop_gpio": inputs[2]
        }
        driver: Any = create("safety", settings, context)
        with _helper(driver.port) as client:
            link = NumatoLink(client, 0.2)

            def set_input(name: str, value: bool) -> None:
                link.gpio(outputs[SAFETY_NAMES.index(name)], value)

            try:
                yield SafetyRig(driver, set_input, _pump(driver), None)
            finally:
                driver.close()


def _register_lcus(url: str, numato_url: str, sense_gpio: int) -> None:
    channel = int(_env("UVC_HW_LCUS_CHANNEL") or 1)

    @register(LAMP_RIGS, "hw-lcus")
    @contextmanager
    def lcus_lamp() -> Iterator[LampRig]:
        context = DriverContext(clock=MonotonicClock())
        driver: Any = create("lamp", {"kind": "lcus", "url": url, "channel": channel}, context)
        with _helper(_numato_sense_port(context, numato_url)) as client:
            link = NumatoLink(client, 0.2)
            try:
                yield LampRig(driver, lambda: link.gpio_read(sense_gpio) == 1, _pump(driver), None, has_read_back=False)
            finally:
                driver.close()


def _register_roboteq(url: str) -> None:
    settings: dict[str, Any] = {
        "kind": "roboteq",
        "url": url,
        "wheel_base_m": float(os.environ["UVC_HW_ROBOTEQ_WHEEL_BASE_M"]),
        "wheel_diameter_m": float(os.environ["UVC_HW_ROBOTEQ_WHEEL_DIAMETER_M"]),
        "counts_per_rev": int(os.environ["UVC_HW_ROBOTEQ_COUNTS_PER_REV"]),
        "gear_ratio": float(_env("UVC_HW_ROBOTEQ_GEAR_RATIO") or 1.0),
        "right_invert": (_env("UVC_HW_ROBOTEQ_RIGHT_INVERT") or "0") == "1",
    }

    @register(DRIVE_RIGS, "hw-roboteq")
    @contextmanager
    def roboteq_drive() -> Iterator[DriveRig]:
        context = DriverContext(clock=MonotonicClock())
        driver: Any = create("drive", settings, context)
        assert isinstance(driver, RoboteqDrive)
        with _helper(driver.port) as client:
            link = RoboteqLink(client, 0.2)

            def wheel_speeds() -> tuple[float, float]:
                rpm = link.query("?S", "S", 2)
                by_channel = {1: rpm[0], 2: rpm[1]}
                out = []
                for i in range(2):
                    motor = driver.signs[i] * by_channel[driver.channels[i]]
                    out.append(motor / driver.gear_ratio / 60.0 * math.pi * driver.wheel_diameter_m)
                return (out[0], out[1])

            try:
                yield DriveRig(driver, wheel_speeds, _pump(driver), None, extra={"silence": None})
            finally:
                driver.close()


def _register_all() -> None:
    numato_url = _env("UVC_HW_NUMATO_URL")
    if numato_url is not None:
        _register_numato(numato_url)
    lcus_url, lcus_sense = _env("UVC_HW_LCUS_URL"), _env("UVC_HW_LCUS_SENSE_GPIO")
    if lcus_url is not None and numato_url is not None and lcus_sense is not None:
        _register_lcus(lcus_url, numato_url, int(lcus_sense))
    roboteq_url = _env("UVC_HW_ROBOTEQ_URL")
    if roboteq_url is not None:
        _register_roboteq(roboteq_url)


if ENABLED:
    _register_all()
