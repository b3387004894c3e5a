"""Fake devices for tests, written from the protocol facts in ``shared/protocols``.

:class:`~drivers.fakes.pty_device.PtyDevice` serves a device model on a pty pair;
the models are :class:`~drivers.fakes.numato_fake.NumatoModel`,
:class:`~drivers.fakes.lcus_fake.LcusModel` and
:class:`~drivers.fakes.roboteq_fake.RoboteqModel`. Nothing here is imported by the
drivers themselves.
"""

from __future__ import annotations

from drivers.fakes.lcus_fake import LcusModel
from drivers.fakes.numato_fake import NumatoModel
from drivers.fakes.pty_device import DeviceModel, PtyDevice
from drivers.fakes.roboteq_fake import RoboteqModel

__all__ = ["DeviceModel", "LcusModel", "NumatoModel", "PtyDevice", "RoboteqModel"]
