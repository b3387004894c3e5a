"""Reading the sim's config table (a mission's ``[sim]``): typed reads with one-line
``section.key`` errors, for :meth:`drivers.sim.world.SimWorld.from_settings`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivers.errors import DriverConfigError
from drivers.sim.checks import _is_number


class _TableReader:
    """Typed reads from a config table with ``section.key`` one-line errors."""

    def __init__(self, settings: Mapping[str, Any], *, file: str | None, section: str) -> None:
        self.settings = settings
        self.file = file
        self.section = section
        self.used: set[str] = set()

    def err(self, key: str, reason: str) -> DriverConfigError:
        field = f"{self.section}.{key}"
        if key in self.settings:
            return DriverConfigError(reason, file=self.file, field=field, value=self.settings[key])
        return DriverConfigError(reason, file=self.file, field=field)

    def number(
        self, key: str, default: float | None, *, positive: bool = False, minimum: float | None = None,
        maximum: float | None = None
    ) -> float:
        self.used.add(key)
        if key not in self.settings:
            if default is None:
                raise self.err(key, "missing")
            return default
        value = self.settings[key]
        if not _is_number(value):
            raise self.err(key, "must be a finite number")
        if positive and not value > 0:
            raise self.err(key, "must be > 0")
        if minimum is not None and value < minimum:
            raise self.err(key, f"must be >= {minimum:g}")
        if maximum is not None and value > maximum:
            raise self.err(key, f"must be <= {maximum:g}")
        return float(value)

    def integer(self, key: str, default: int) -> int:
        self.used.add(key)
        value = self.settings.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.err(key, "must be an integer")
        return value

    def text(self, key: str) -> str | None:
        self.used.add(key)
        if key not in self.settings:
            return None
        value = self.settings[key]
        if not isinstance(value, str) or not value:
            raise self.err(key, "must be a non-empty string")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.settings) - self.used)
        if unknown:
            raise self.err(unknown[0], "unknown setting")
