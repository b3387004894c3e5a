"""``uvc drivers check CONFIG.toml [--json]``: open every configured driver, read it once.

Reads the ``[drivers.ROLE]`` tables of a mission TOML, builds every driver with
:func:`drivers.registry.create` (a bad table fails before anything is opened: one line,
exit code 3), then opens each, polls it once, reports its health and the values read
(lamp read-back, safety inputs with their read times, odometry and encoder counts, fault
flags, battery volts) and closes it. It never switches the lamp on, and it never sets
the beacon; opening a lamp driver does switch its relay off (the drivers' safe state).
Exit code 0 when every driver opened and is healthy, 5 otherwise. Sim drivers
(``kind = "sim"``) are checked against an open-floor sim world on a sim clock.

ROS 2 drivers (``kind = "ros2"``) also report their topics: per topic the publishers the
graph knows (for a topic the driver subscribes) or the subscribers (for one it publishes:
``cmd_vel``, the lamp command), the messages received and the age of the last one. After
opening, the check waits up to ``--wait-s`` (default 2 s) for every subscribed topic's
first message (discovery takes a moment) before it polls.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from drivers.base import Battery, DriveBase, Driver, Health, Lamp, SafetyInputs
from drivers.clock import Clock, MonotonicClock, SimClock
from drivers.errors import DriverConfigError, DriverError
from drivers.registry import ROLES, DriverContext, create
from mission.errors import CliError
from mission.exitcodes import ExitCode

log = logging.getLogger(__name__)


@dataclass
class DriverCheck:
    """What ``drivers check`` found for one configured driver."""

    name: str
    kind: str
    health: str
    reason: str = ""
    values: dict[str, Any] = field(default_factory=dict)
    opened: bool = False

    @property
    def ok(self) -> bool:
        return self.opened and self.health == Health.OK.value

    def as_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "health": self.health,
            "reason": self.reason,
            "opened": self.opened,
            "values": self.values,
        }


def load_driver_tables(path: Path) -> dict[str, dict[str, Any]]:
    """The ``[drivers.*]`` tables of a mission TOML, in file order."""
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise CliError(f"{path}: no such file", ExitCode.INPUT) from None
    except OSError as err:
        raise CliError(f"{path}: cannot read: {err.strerror or err}", ExitCode.INPUT) from err
    except tomllib.TOMLDecodeError as err:
        raise CliError(f"{path}: not valid TOML: {err}", ExitCode.INPUT) from err
    tables = doc.get("drivers")
    if tables is None:
        raise DriverConfigError("missing (no [drivers.ROLE] tables)", file=str(path), field="drivers")
    if not isinstance(tables, dict) or not tables:
        raise DriverConfigError("must be tables [drivers.ROLE]", file=str(path), field="drivers", value=tables)
    for role, table in tables.items():
        if role not in ROLES:
            raise DriverConfigError(
                f"unknown driver role (expected one of {', '.join(ROLES)})", file=str(path), field=f"drivers.{role}"
            )
        if not isinstance(table, dict):
            raise DriverConfigError("must be a table", file=str(path), field=f"drivers.{role}", value=table)
    return tables


def _values(driver: Driver) -> dict[str, Any]:
    """The values a driver read (never commands anything)."""
    if isinstance(driver, Lamp):
        return {
            "state": driver.state().value,
            "commanded": driver.commanded().value,
            "sensor": driver.sensor(),
            "lamp_hours": round(driver.lamp_hours, 6),
        }
    if isinstance(driver, SafetyInputs):
        r = driver.read()
        return {
            "door_closed": r.door_closed,
            "door_read_s": r.door_read_s,
            "motion": r.motion,
            "motion_read_s": r.motion_read_s,
            "estop_pressed": r.estop_pressed,
            "estop_read_s": r.estop_read_s,
        }
    if isinstance(driver, DriveBase):
        o = driver.odometry()
        counts = driver.encoder_counts()
        return {
            "odometry": {"x_m": o.x_m, "y_m": o.y_m, "yaw_rad": o.yaw_rad, "v_mps": o.v_mps, "w_radps": o.w_radps},
            "encoder_counts": list(counts) if counts is not None else None,
            "faults": driver.faults(),
        }
    if isinstance(driver, Battery):
        b = driver.read()
        return {"volts": b.volts, "fraction": b.fraction}
    return {}


def _sim_clock(tables: dict[str, dict[str, Any]], shared: dict[str, Any]) -> Clock | None:
    """Sim drivers need a world: with any ``kind = "sim"`` the check runs on a
    :class:`SimClock` with an open-floor :class:`drivers.sim.world.SimWorld` (unless the
    caller put one in ``shared``)."""
    if not any(table.get("kind") == "sim" for table in tables.values()):
        return None
    world = shared.get("sim_world")
    if world is not None:
        return world.clock
    from drivers.sim.world import SimWorld  # imported only when a sim driver is configured

    sim_clock = SimClock()
    shared["sim_world"] = SimWorld(sim_clock)
    return sim_clock


def _topics(driver: Driver) -> dict[str, Any] | None:
    """A ROS 2 driver's topics: publishers seen (subscribers, for a topic it publishes),
    messages received, age of the last one (s); None for a driver without topics."""
    topics = getattr(driver, "topics", None)
    runtime = getattr(driver, "runtime", None)
    if topics is None or runtime is None or not runtime.running:
        return None
    out: dict[str, Any] = {}
    for topic, box in topics().items():
        name = runtime.resolve(topic)
        if box is None:
            out[name] = {"direction": "out", "subscribers": runtime.subscribers_of(topic)}
        else:
            got = box.latest()
            age = box.age_s()
            out[name] = {"direction": "in", "publishers": runtime.publishers_of(topic), "messages": got.count,
                         "last_age_s": None if age is None else round(age, 3)}
    return out


def _wait_for_topics(drivers: list[Driver], wait_s: float) -> None:
    """Wait (wall clock) until every subscribed topic of the ROS 2 drivers had a message."""
    import time

    boxes = [box for d in drivers for box in (getattr(d, "topics", dict)() or {}).values() if box is not None]
    deadline = time.monotonic() + wait_s
    while boxes and time.monotonic() < deadline and any(box.latest().count == 0 for box in boxes):
        time.sleep(0.02)


def check_drivers(path: Path, *, clock: Clock | None = None, shared: dict[str, Any] | None = None,
                  wait_s: float = 2.0) -> list[DriverCheck]:
    """Build every configured driver, then open, poll, report and close each one."""
    tables = load_driver_tables(path)
    shared = {} if shared is None else shared
    if clock is None:
        clock = _sim_clock(tables, shared) or MonotonicClock()
    context = DriverContext(clock=clock, config_file=str(path), shared=shared)
    built: list[tuple[str, str, Driver]] = []
    for role, table in tables.items():
        built.append((role, str(table.get("kind", "?")), create(role, table, context)))
    results: list[DriverCheck | None] = []
    opened: list[Driver] = []
    try:
        for role, kind, driver in built:
            try:
                driver.open()
            except DriverError as err:
                reason = str(err) if "cannot open" in str(err) else f"cannot open: {err}"
                results.append(DriverCheck(role, kind, Health.DISCONNECTED.value, reason))
                continue
            opened.append(driver)
            results.append(None)
        _wait_for_topics(opened, wait_s)
        for i, (role, kind, driver) in enumerate(built):
            if results[i] is not None:
                continue
            driver.poll()
            report = driver.health()
            values = _values(driver)
            topics = _topics(driver)
            if topics is not None:
                values["topics"] = topics
            results[i] = DriverCheck(role, kind, report.state.value, report.reason, values, opened=True)
    finally:
        for driver in reversed(opened):
            driver.close()
    return [r for r in results if r is not None]


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, dict):
        return "(" + " ".join(f"{k}={_fmt(v)}" for k, v in value.items()) + ")"
    return str(value)


def print_text(results: list[DriverCheck], out: TextIO) -> None:
    for r in results:
        values = " ".join(f"{k}={_fmt(v)}" for k, v in r.values.items() if not k.endswith("_read_s"))
        reason = f" ({r.reason})" if r.reason else ""
        print(f"{r.name:<8} {r.kind:<10} {r.health:<12} {values}{reason}".rstrip(), file=out)


def run_check(args: argparse.Namespace) -> int:
    results = check_drivers(Path(args.config), wait_s=args.wait_s)
    if args.json:
        doc = {"config": str(args.config), "ok": all(r.ok for r in results), "drivers": [r.as_json() for r in results]}
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print_text(results, sys.stdout)
    return ExitCode.OK if all(r.ok for r in results) else ExitCode.DRIVER


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "drivers", help="inspect the configured drivers", description="Inspect the configured drivers."
    )
    sub = parser.add_subparsers(dest="drivers_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="open every configured driver, read it once, close it (never switches the lamp on)",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    check.add_argument("config", metavar="CONFIG.toml", help="mission config with [drivers.ROLE] tables")
    check.add_argument("--json", action="store_true", help="print JSON: driver name, kind, health and the values read")
    check.add_argument("--wait-s", type=float, default=2.0,
                       help="ROS 2 drivers: wait this long for each topic's first message (default 2)")
    check.set_defaults(func=run_check)
