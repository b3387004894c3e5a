"""Drive rig "odrive-can": :class:`drivers.protocols.odrive.ODriveDrive` on a python-can virtual bus
with the ODrive fake (:mod:`drivers.fakes.odrive_fake`) answering on the same channel.

Each rig gets its own channel name. Periods are short (20 ms heartbeats and control
period, 10 ms encoder estimates) because the virtual bus runs in real time. Leaving the
context closes the driver and the fake and checks that neither left a thread or a
virtual channel behind.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import can.interfaces.virtual

from drivers.clock import Clock, MonotonicClock
from drivers.fakes.odrive_fake import ODriveFake
from drivers.protocols import cansimple as cs
from drivers.protocols.odrive import ODriveDrive
from tests.rigs import DRIVE_RIGS, DriveRig, register

HEARTBEAT_PERIOD_S = 0.02
ENCODER_PERIOD_S = 0.01
CONTROL_PERIOD_S = 0.02
WATCHDOG_TIMEOUT_S = 1.0  # generous: a loaded test machine must not trip it; tests of the watchdog shorten it

_channel_numbers = itertools.count()


def new_channel() -> str:
    return f"uvc-odrive-{next(_channel_numbers)}-{time.monotonic_ns()}"


def assert_released(channel: str, timeout_s: float = 2.0) -> None:
    """Nothing of ``channel`` is left: no Notifier or fake thread, no virtual channel."""
    deadline = time.monotonic() + timeout_s
    while True:
        threads = [t.name for t in threading.enumerate() if channel in t.name and t.is_alive()]
        open_channel = channel in can.interfaces.virtual.channels
        if not threads and not open_channel:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"left open on {channel}: threads {threads}, virtual channel open: {open_channel}")
        time.sleep(0.01)


@dataclass
class ODriveRig(DriveRig):
    """The rig of the ODrive tests: an ODrive driver, and ``extra`` always given."""

    driver: ODriveDrive
    extra: dict[str, Any] = field(default_factory=dict)


def make_drive(channel: str, clock: Clock, **overrides: Any) -> ODriveDrive:
    settings: dict[str, Any] = dict(
        interface="virtual",
        channel=channel,
        wheel_diameter_m=0.165,
        gear_ratio=2.0,
        left_node=0,
        right_node=1,
        left_sign=1,
        right_sign=-1,  # mirrored motor on the right
        wheel_base_m=0.4,
        max_wheel_speed_mps=0.5,
        period_s=CONTROL_PERIOD_S,
        heartbeat_period_s=HEARTBEAT_PERIOD_S,
        watchdog_timeout_s=WATCHDOG_TIMEOUT_S,
    )
    settings.update(overrides)
    return ODriveDrive("drive", clock, **settings)


@contextmanager
def odrive_rig(
    *,
    clock: Clock | None = None,
    firmware: cs.Firmware = cs.Firmware.V0_6,
    nodes: tuple[int, ...] | None = None,
    start_fake: bool = True,
    **overrides: Any,
) -> Iterator[ODriveRig]:
    """A rig with knobs for the ODrive tests; ``extra`` holds ``fake``, ``clock``,
    ``channel`` and ``silence`` (the fake stops sending, the bus stays up)."""
    channel = new_channel()
    clock = clock if clock is not None else MonotonicClock()
    driver = make_drive(channel, clock, firmware=firmware, **overrides)
    fake = ODriveFake(
        channel,
        nodes=nodes if nodes is not None else (driver.left_node, driver.right_node),
        firmware=firmware,
        heartbeat_period_s=overrides.get("heartbeat_period_s", HEARTBEAT_PERIOD_S),
        encoder_period_s=ENCODER_PERIOD_S,
        watchdog_timeout_s=overrides.get("watchdog_timeout_s", WATCHDOG_TIMEOUT_S),
    )
    if start_fake:
        fake.start()

    def pump() -> None:
        # the virtual bus and the fake run in real time: one pump is one heartbeat
        # period, so "silent for 3 periods" means the same in pumps and in frames
        time.sleep(max(driver.period_s, driver.heartbeat_period_s))
        driver.poll()

    def wheel_speeds() -> tuple[float, float]:
        left, right = fake.axis(driver.left_node), fake.axis(driver.right_node)
        return (
            driver.wheel_mps(driver.left_node, left.vel_turns_s), driver.wheel_mps(driver.right_node, right.vel_turns_s)
        )

    def unplug() -> None:
        bus = driver.link.bus
        if bus is not None:
            bus.shutdown()  # the adapter is gone under the driver: send and recv now fail

    # extra["silence"]: the contract suite's "device stops answering, bus stays up"
    extra = {"fake": fake, "clock": clock, "channel": channel, "silence": fake.go_silent}
    rig = ODriveRig(driver, wheel_speeds, pump, unplug, extra=extra)
    try:
        yield rig
    finally:
        driver.close()
        fake.close()
        assert_released(channel)


@register(DRIVE_RIGS, "odrive-can")
@contextmanager
def odrive_can_rig() -> Iterator[ODriveRig]:
    # ODrive's own 100 ms heartbeat for the contract suite: a 60 ms silence limit
    # faulted spuriously when both cores were busy (seen once with 8 test runs at once)
    with odrive_rig(heartbeat_period_s=0.1) as rig:
        yield rig
