"""The driver layer's exceptions.

Every error raised by :mod:`drivers` derives from :class:`DriverError`; transport
errors (``serial.SerialException``, ``can.CanError``) are re-raised ``from`` the
original so the cause stays visible in logs.
"""

from __future__ import annotations

from typing import Any

_UNSET: Any = object()


class DriverError(Exception):
    """Base of every error raised by the driver layer."""


class DriverConfigError(DriverError):
    """A driver's configuration is invalid (unknown kind, bad field or value).

    ``str(err)`` is one line naming the config file, the field and the value.
    """

    def __init__(
        self, reason: str, *, file: str | None = None, field: str | None = None, value: Any = _UNSET
    ) -> None:
        self.reason = reason
        self.file = file
        self.field = field
        self.value = None if value is _UNSET else value
        parts: list[str] = []
        if file is not None:
            parts.append(str(file))
        if field is not None:
            parts.append(field if value is _UNSET else f"{field} = {value!r}")
        super().__init__(" ".join(": ".join(parts + [reason]).split()))


class DriverTimeout(DriverError):
    """A device did not answer within its timeout."""


class DriverDisconnected(DriverError):
    """The device's port or bus went away (unplugged, closed, bus-off)."""


class DriverProtocolError(DriverError):
    """A device sent a reply that does not parse under its protocol."""


class DriverFault(DriverError):
    """A device reports a fault (axis error, fault flags, e-stop) or went silent."""
