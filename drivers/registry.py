"""Driver registry: ``"role.kind" -> "module:Class"``, imported lazily.

Roles are ``drive``, ``lamp``, ``safety``, ``battery`` and ``beacon``; a mission's TOML
selects a backend per role with ``kind``. Third-party backends register under the
entry-point group ``uvc.drivers`` with the name ``"role.kind"`` and the value
``"module:Class"``; a plugin that fails to load fails start-up loudly. Each backend
class provides ``from_config(name, settings, context)``, validating its settings
(unknown key or bad value -> :class:`DriverConfigError`, one line).
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, TypeVar

from drivers.base import Driver
from drivers.clock import Clock
from drivers.errors import DriverConfigError
from drivers.settings import Settings, Words, parse

log = logging.getLogger(__name__)

ROLES: tuple[str, ...] = ("drive", "lamp", "safety", "battery", "beacon")
ENTRY_POINT_GROUP = "uvc.drivers"

#: Built-in backends. Modules are imported only when a backend is asked for.
BUILTIN: dict[str, str] = {
    "lamp.numato": "drivers.protocols.numato:NumatoLamp",
    "safety.numato": "drivers.protocols.numato:NumatoSafety",
    "beacon.numato": "drivers.protocols.numato:NumatoBeacon",
    "lamp.lcus": "drivers.protocols.lcus:LcusLamp",
    "drive.roboteq": "drivers.protocols.roboteq:RoboteqDrive",
    "battery.roboteq": "drivers.protocols.roboteq:RoboteqBattery",
    "drive.odrive-can": "drivers.protocols.odrive:ODriveDrive",
    "battery.odrive-can": "drivers.protocols.odrive:ODriveBattery",
    "drive.sim": "drivers.sim.devices:SimDrive",
    "lamp.sim": "drivers.sim.devices:SimLamp",
    "safety.sim": "drivers.sim.devices:SimSafety",
    "battery.sim": "drivers.sim.devices:SimBattery",
    "beacon.sim": "drivers.sim.devices:SimBeacon",
    "drive.ros2": "drivers.ros2.drive:Ros2Drive",
    "lamp.ros2": "drivers.ros2.lamp:Ros2Lamp",
    "safety.ros2": "drivers.ros2.safety:Ros2Safety",
}


@dataclass
class DriverContext:
    """What every backend may need besides its own settings."""

    clock: Clock
    #: The config file the settings came from (for one-line errors).
    config_file: str | None = None
    #: Folder for persisted driver state (lamp hours).
    state_dir: Path | None = None
    #: Shared objects for backends that need them, e.g. ``{"sim_world": SimWorld}``.
    shared: dict[str, Any] = field(default_factory=dict)


def available() -> dict[str, str]:
    """Every known ``"role.kind" -> "module:Class"``, built-ins and entry points."""
    table = dict(BUILTIN)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        table[ep.name] = ep.value
    return table


def resolve(role: str, kind: str, *, config_file: str | None = None) -> type[Driver]:
    """The backend class for ``role`` and ``kind``; import errors fail loudly."""
    field_name = f"drivers.{role}.kind"
    if role not in ROLES:
        raise DriverConfigError(
            f"unknown driver role (expected one of {', '.join(ROLES)})", file=config_file, field=f"drivers.{role}"
        )
    table = available()
    key = f"{role}.{kind}"
    target = table.get(key)
    if target is None:
        kinds = sorted(k.split(".", 1)[1] for k in table if k.startswith(role + "."))
        raise DriverConfigError(
            f"unknown {role} driver (known: {', '.join(kinds)})", file=config_file, field=field_name, value=kind
        )
    module_name, _, class_name = target.partition(":")
    try:
        module = importlib.import_module(module_name)
        cls = getattr(module, class_name)
    except (ImportError, AttributeError) as err:
        raise DriverConfigError(
            f"driver {target} failed to load: {type(err).__name__}: {err}", file=config_file, field=field_name,
            value=kind
        ) from err
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise DriverConfigError(f"{target} is not a Driver class", file=config_file, field=field_name, value=kind)
    return cls


def create(role: str, settings: Mapping[str, Any], context: DriverContext) -> Driver:
    """Build (but do not open) the driver configured by ``settings`` for ``role``."""
    if "kind" not in settings:
        raise DriverConfigError("missing 'kind'", file=context.config_file, field=f"drivers.{role}")
    kind = settings["kind"]
    if not isinstance(kind, str):
        raise DriverConfigError("must be a string", file=context.config_file, field=f"drivers.{role}.kind", value=kind)
    cls = resolve(role, kind, config_file=context.config_file)
    rest = {k: v for k, v in settings.items() if k != "kind"}
    factory: Callable[[str, Mapping[str, Any], DriverContext], Driver] | None = getattr(cls, "from_config", None)
    if factory is None:
        raise DriverConfigError(
            f"{cls.__name__} has no from_config", file=context.config_file, field=f"drivers.{role}.kind", value=kind
        )
    return factory(role, rest, context)


#: How driver settings errors name their problems (``drivers.ROLE.KEY: missing``).
DRIVER_WORDS = Words(unknown="unknown setting", missing="missing")
S = TypeVar("S", bound=Settings)


def driver_settings(model: type[S], role: str, settings: Mapping[str, Any], context: DriverContext) -> S:
    """``settings`` (a ``[drivers.ROLE]`` table without ``kind``) validated by a driver's
    settings model; the first problem raises a one-line :class:`DriverConfigError`
    naming ``drivers.ROLE.KEY``, the value and what was expected."""
    return parse(model, settings, error=DriverConfigError, file=context.config_file, prefix=f"drivers.{role}",
                 words=DRIVER_WORDS)

