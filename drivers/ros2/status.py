"""Mission status out, so RViz / Foxglove / ``ros2 topic echo`` show the mission live:

* ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics``: one ``DiagnosticStatus`` each
  for the lamp (``uvc: lamp``; OK off or on as commanded, ERROR when the read-back
  disagrees), the hazards (``uvc: hazards``; ERROR with the list while there is any) and
  the mission (``uvc: mission``; phase, stop k of n, dose delivered of planned, outcome);
* the dose map as ``nav_msgs/OccupancyGrid`` on ``uvc/dose_map`` (transient local, so a
  late RViz gets the last one): per cell the percent of the target dose delivered so far
  (0..100, capped), -1 outside the room.

The publisher takes plain values (:class:`Status`, a grid of ratios); the mission layer
(:mod:`mission.ros2`) computes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg
from numpy.typing import NDArray

from drivers.ros2.runtime import LATCHED_QOS, RELIABLE_QOS, Ros2Runtime


@dataclass(frozen=True)
class Status:
    lamp_commanded: str
    lamp_state: str
    hazards: list[str] = field(default_factory=list)
    phase: str = ""
    stop: int | None = None  #: 1-based position of the stop being visited
    stops: int = 0
    stops_done: int = 0
    delivered_s: float = 0.0
    planned_s: float = 0.0
    outcome: str | None = None


def _kv(key: str, value: object) -> KeyValue:
    kv = KeyValue()
    kv.key, kv.value = key, str(value)
    return kv


def _status(name: str, level: bytes, message: str, values: dict[str, object]) -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.name, st.level, st.message, st.hardware_id = name, level, message, "uvc-mission"
    st.values = [_kv(k, v) for k, v in values.items()]
    return st


def diagnostics(status: Status, stamp: Any = None) -> DiagnosticArray:
    ok, error = DiagnosticStatus.OK, DiagnosticStatus.ERROR
    lamp_ok = status.lamp_state in (status.lamp_commanded, "unknown") or status.lamp_commanded == "on"
    msg = DiagnosticArray()
    if stamp is not None:
        msg.header.stamp = stamp
    pct = 100.0 * status.delivered_s / status.planned_s if status.planned_s > 0 else 0.0
    stop = "-" if status.stop is None else f"{status.stop} of {status.stops}"
    msg.status = [
        _status("uvc: lamp", ok if lamp_ok else error, f"lamp {status.lamp_state} (commanded {status.lamp_commanded})",
                {"commanded": status.lamp_commanded, "state": status.lamp_state}),
        _status("uvc: hazards", error if status.hazards else ok,
                "; ".join(status.hazards) if status.hazards else "clear", {"count": len(status.hazards)}),
        _status("uvc: mission", ok, f"{status.phase}: stop {stop}, dose {pct:.1f} %",
                {"phase": status.phase, "stop": stop, "stops_done": status.stops_done, "stops": status.stops,
                 "delivered_s": f"{status.delivered_s:.1f}", "planned_s": f"{status.planned_s:.1f}",
                 "dose_pct": f"{pct:.2f}", "outcome": status.outcome or ""}),
    ]
    return msg


def dose_grid(ratio: NDArray[np.float64], *, x0_m: float, y0_m: float, resolution_m: float, frame_id: str = "map",
              stamp: Any = None) -> OccupancyGridMsg:
    """An OccupancyGrid of the dose: ``ratio`` (rows bottom-up, as ROS grids are; NaN outside
    the room) as percent of the target, capped at 100."""
    msg = OccupancyGridMsg()
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    h, w = ratio.shape
    msg.info.resolution = float(resolution_m)
    msg.info.width, msg.info.height = int(w), int(h)
    msg.info.origin.position.x, msg.info.origin.position.y = float(x0_m), float(y0_m)
    msg.info.origin.orientation.w = 1.0
    pct = np.where(np.isnan(ratio), -1, np.clip(np.floor(100.0 * np.nan_to_num(ratio) + 1e-9), 0, 100))
    msg.data = pct.astype(np.int8).ravel().tolist()
    return msg


class StatusPublisher:
    """The diagnostics and dose-map publishers (open / publish / close)."""

    def __init__(self, runtime: Ros2Runtime, *, diagnostics_topic: str = "/diagnostics",
                 dose_map_topic: str = "uvc/dose_map") -> None:
        self.runtime = runtime
        self.diagnostics_topic = diagnostics_topic
        self.dose_map_topic = dose_map_topic
        self._diag: Any = None
        self._map: Any = None
        self.published = 0

    def open(self) -> None:
        if self._diag is not None:
            return
        node = self.runtime.acquire()
        self._diag = node.create_publisher(DiagnosticArray, self.diagnostics_topic, RELIABLE_QOS)
        self._map = node.create_publisher(OccupancyGridMsg, self.dose_map_topic, LATCHED_QOS)

    def close(self) -> None:
        if self._diag is None:
            return
        self.runtime.destroy(self._diag, self._map)
        self._diag = self._map = None
        self.runtime.release()

    def publish(self, status: Status, dose: OccupancyGridMsg | None = None) -> None:
        if self._diag is None:
            return
        stamp = self.runtime.node.get_clock().now().to_msg()
        self._diag.publish(diagnostics(status, stamp))
        if dose is not None:
            dose.header.stamp = stamp
            self._map.publish(dose)
        self.published += 1
