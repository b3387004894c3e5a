"""A :class:`~mission.runner.Mission` run in its own thread, publishing snapshots: what
the operator console drives (:class:`mission.snapshot.MissionController`)."""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from typing import Any

import py_trees

from mission.runner import Mission, RunResult
from mission.snapshot import DriverHealthView, MissionSnapshot, MissionStatic, StopView

__all__ = ["ThreadedMission", "mission_snapshot", "mission_static"]

log = logging.getLogger(__name__)


class ThreadedMission:
    """A :class:`Mission` run in its own thread, publishing snapshots (for the console).

    Implements :class:`mission.snapshot.MissionController`.
    """

    def __init__(self, mission: Mission, *, publish_hz: float = 10.0) -> None:
        self.mission = mission
        if mission.ticker is None:
            mission.prepare()
        self.static = mission_static(mission)
        self._latest: MissionSnapshot | None = None
        self._seq = 0
        self._period = 1.0 / publish_hz
        self._last_pub = -math.inf
        self._thread: threading.Thread | None = None
        self.result: RunResult | None = None
        self.error: BaseException | None = None
        mission.on_tick = self._publish

    def _publish(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_pub < self._period:
            return
        self._last_pub = now
        self._seq += 1
        self._latest = mission_snapshot(self.mission, self._seq)

    def start(self) -> None:
        if self._thread is not None:
            return

        def body() -> None:
            try:
                self.result = self.mission.run()
            except BaseException as err:  # the UI shows it; the lamp is already off
                self.error = err
                log.exception("mission loop failed")
            finally:
                try:
                    self._publish(force=True)
                except Exception:
                    pass

        self._thread = threading.Thread(target=body, name="mission-loop", daemon=True)
        self._thread.start()

    def latest(self) -> MissionSnapshot | None:
        return self._latest

    def send(self, command: str) -> None:
        self.mission.operator.send(command)

    def shutdown(self) -> None:
        self.mission.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        self.mission.shutdown()

    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()


def mission_static(mission: Mission) -> MissionStatic:
    """What does not change during a run: the room, the legs, the names."""
    if mission.prepared is None:
        raise RuntimeError("the mission is not prepared (call prepare() first)")
    plan = mission.prepared.mission_plan
    room = plan.room
    rings = tuple(tuple((float(x), float(y)) for x, y in ring.coords) for ring in [room.exterior, *room.interiors])
    legs = tuple(tuple((float(x), float(y)) for x, y in leg) for leg in plan.legs)
    return MissionStatic(name=mission.cfg.name, room_rings=rings, legs=legs, dry_run=mission.options.dry_run,
                         run_dir=str(mission.run_dir))

def mission_snapshot(mission: Mission, seq: int) -> MissionSnapshot:
    """The mission as it is now, for a UI (``seq`` numbers the snapshots)."""
    ctx = mission.ctx
    if ctx is None or mission.ticker is None:
        raise RuntimeError("the mission is not prepared (call prepare() first)")
    reading = ctx.drivers.safety.read()
    battery = ctx.drivers.battery.read() if ctx.drivers.battery is not None else None
    pose = ctx.drivers.drive.odometry()
    tip = mission.ticker.tree.tip()
    mission_s, wall_s = mission.elapsed_s()
    closed = mission.lamp_at_close
    return MissionSnapshot(
        t_s=mission_s,
        wall_s=wall_s,
        seq=seq,
        phase=tip.name if tip is not None else "",
        outcome=ctx.progress.outcome,
        lamp_commanded=(closed[0] if closed else ctx.drivers.lamp.commanded()).value,
        lamp_state=(closed[1] if closed else ctx.drivers.lamp.state()).value,
        hazards=tuple(_bb_get("hazards") or ()),
        door_closed=reading.door_closed,
        motion=reading.motion,
        estop_pressed=reading.estop_pressed,
        battery_fraction=None if battery is None else battery.fraction,
        battery_volts=None if battery is None else battery.volts,
        drivers=tuple(DriverHealthView(h.name, h.kind, h.state.value, h.reason)
                      for h in (d.health() for d in ctx.drivers.all())),
        pose_xy_yaw=(pose.x_m, pose.y_m, pose.yaw_rad),
        stops=tuple(StopView(s.x_m, s.y_m, s.planned_s, s.delivered_s, s.status.value) for s in ctx.progress.stops),
        current_stop=ctx.progress.next_stop(),
        awaiting_confirmation=ctx.operator.awaiting_confirmation,
        paused=ctx.operator.paused,
        tree_text=_ANSI.sub("", py_trees.display.unicode_tree(mission.ticker.tree.root, show_status=True)),
        events=tuple(ctx.events[-50:]),
    )


_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _bb_get(key: str) -> Any:
    try:
        return py_trees.blackboard.Blackboard.get(f"/{key}")
    except KeyError:
        return None
