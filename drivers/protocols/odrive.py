"""ODrive axes over CAN (CANSimple, python-can): a differential-drive base and its battery.

Wiring. Each driver opens its own ``can.Bus`` (any python-can interface: ``socketcan``
on a robot, ``virtual`` in tests) and a ``can.Notifier`` whose listener implements
``on_error``: an exception while handling a frame is surfaced as a latched fault and the
bus keeps being read (python-can stops delivery to every listener otherwise). Error
frames (``msg.is_error_frame``) are dropped before decoding: their ids look like real
CANSimple ids (bus-off is 0x040) but are the adapter's error class bits; bus-off is
recorded as a fault.

Drive. Both axes run closed-loop velocity control: :meth:`Driver.open` sends
Set_Controller_Mode(VELOCITY_CONTROL, input mode), a zero Set_Input_Vel and
Set_Axis_State(CLOSED_LOOP_CONTROL). Wheel speeds (m/s) become motor turns/s with the
wheel diameter, the gear ratio (motor turns per wheel turn) and a sign per side
(mirrored motors). The setpoints are re-sent on every :meth:`Driver.poll`, which the
mission calls once per control period; ``period_s`` must be well inside the axis
watchdog (``watchdog_timeout_s``, configured on the ODrive), so a hung controller lets
the watchdog stop the wheels. Odometry integrates wheel travel from the encoder
position estimates (differences of positions, so a lost frame costs no distance).

Supervision (on the injected clock): an axis whose heartbeat has been silent for more
than ``SILENT_PERIODS`` heartbeat periods is a fault; axis error bits from the
heartbeat (watchdog, e-stop, ...) are faults; any axis fault zeroes the setpoints, and
motion requests are refused until the fault is gone. Axis errors stay until
:meth:`ODriveDrive.clear_errors`, which also clears the driver's latched faults and
re-arms closed-loop control; :meth:`ODriveDrive.estop` disarms both axes.

Send failures (``can.CanOperationError``, bus-off) raise :class:`DriverDisconnected`;
a receive failure marks the driver disconnected until frames arrive again.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Annotated, Any, ClassVar, Literal

import can
from pydantic import Field, model_validator

from drivers.base import SILENT_PERIODS, Battery, BatteryReading, DriveBase, Odometry
from drivers.clock import Clock
from drivers.errors import (
    DriverConfigError,
    DriverDisconnected,
    DriverError,
    DriverFault,
    DriverProtocolError,
    DriverTimeout,
)
from drivers.protocols import cansimple as cs
from drivers.registry import DriverContext, driver_settings
from drivers.settings import Bool, Expect, PositiveFloat, PositiveInt, Settings, refuse

log = logging.getLogger(__name__)

#: SocketCAN error-class bits carried in an error frame's arbitration id.
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100

FrameHandler = Callable[[int, int, bytes, float], None]


# ----------------------------------------------------------------------------------
class _Listener(can.Listener):
    """The Notifier's listener: hands frames to the link, and implements ``on_error``
    so an exception does not stop delivery."""

    def __init__(self, link: CanLink) -> None:
        self._link = link

    def on_message_received(self, msg: can.Message) -> None:
        self._link._receive(msg)

    def on_error(self, exc: Exception) -> None:
        self._link._receive_error(exc)


class CanLink:
    """One python-can bus read by a ``can.Notifier``, shared by the ODrive drivers.

    Frames from ``nodes`` (11-bit, not remote, not error frames) go to ``handler(node,
    cmd, data, t_s)`` on the Notifier's thread, ``t_s`` read from the injected clock at
    arrival. State shared with the caller's thread is guarded by a lock.
    """

    #: How long the Notifier's thread blocks in ``recv`` (bounds :meth:`close`).
    RECV_TIMEOUT_S = 0.05
    #: Pause after a receive failure, so a dead bus does not spin the thread.
    RECV_ERROR_BACKOFF_S = 0.1
    SEND_TIMEOUT_S = 0.05

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        interface: str,
        channel: str | int,
        bitrate: int | None,
        nodes: Sequence[int],
        handler: FrameHandler,
    ) -> None:
        self.name = name
        self.clock = clock
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.nodes = frozenset(nodes)
        self._handler = handler
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._handler_exc: BaseException | None = None
        # guarded by _lock
        self.error_frames = 0
        self.listener_errors = 0
        self._listener_fault: str | None = None
        self._bus_off: str | None = None
        self._recv_error: str | None = None
        self._send_error: str | None = None

    # -- lifecycle --------------------------------------------------------------
    def open(self) -> None:
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        try:
            bus = can.Bus(**kwargs)
        except can.CanInterfaceNotImplementedError as err:
            raise DriverConfigError(
                f"python-can cannot use this interface: {err}", field="interface", value=self.interface
            ) from err
        except (can.CanError, OSError, ValueError) as err:
            raise DriverDisconnected(f"{self.name}: cannot open CAN {self.interface} {self.channel!r}: {err}") from err
        self._stop.clear()
        self.bus = bus
        self._notifier = can.Notifier(bus, [_Listener(self)], timeout=self.RECV_TIMEOUT_S)

    def close(self) -> None:
        self._stop.set()
        notifier, bus = self._notifier, self.bus
        self._notifier = None
        self.bus = None
        if notifier is not None:
            notifier.stop(timeout=2.0)
        if bus is not None:
            bus.shutdown()

    # -- sending ----------------------------------------------------------------
    def send(self, frame: cs.Frame) -> None:
        bus = self.bus
        if bus is None:
            raise DriverDisconnected(f"{self.name}: CAN bus is not open")
        msg = can.Message(
            arbitration_id=frame.arbitration_id,
            is_extended_id=False,
            is_remote_frame=frame.rtr,
            data=None if frame.rtr else frame.data,
            dlc=frame.length,
        )
        try:
            bus.send(msg, timeout=self.SEND_TIMEOUT_S)
        except can.CanTimeoutError as err:
            raise DriverTimeout(f"{self.name}: CAN send of 0x{frame.arbitration_id:03X} timed out: {err}") from err
        except (can.CanError, OSError) as err:
            reason = f"{self.name}: CAN send of 0x{frame.arbitration_id:03X} failed: {err}"
            with self._lock:
                self._send_error = reason
            raise DriverDisconnected(reason) from err
        with self._lock:
            self._send_error = None

    # -- receiving (Notifier thread) ----------------------------------------------
    def _receive(self, msg: can.Message) -> None:
        if msg.is_error_frame:  # adapter status, not a CANSimple frame: never decoded
            self._error_frame(msg)
            return
        with self._lock:
            self._recv_error = None
        if msg.is_extended_id or msg.is_remote_frame or msg.arbitration_id > 0x7FF:
            return
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & cs.MAX_CMD
        if node not in self.nodes:
            return
        try:
            self._handler(node, cmd, bytes(msg.data[: msg.dlc]), self.clock.now())
        except Exception as err:
            self._handler_exc = err
            raise  # to the Notifier, which hands it to on_error and keeps reading

    def _error_frame(self, msg: can.Message) -> None:
        with self._lock:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                if self._bus_off is None:
                    log.warning("%s: CAN bus-off (error frame 0x%03X)", self.name, msg.arbitration_id)
                self._bus_off = f"CAN bus-off (error frame 0x{msg.arbitration_id:03X})"
            elif msg.arbitration_id & CAN_ERR_RESTARTED:
                if self._bus_off is not None:
                    log.info("%s: CAN controller restarted after bus-off", self.name)
                self._bus_off = None
            else:
                log.debug("%s: CAN error frame 0x%03X %s", self.name, msg.arbitration_id, bytes(msg.data).hex())

    def _receive_error(self, exc: Exception) -> None:
        if exc is self._handler_exc:
            self._handler_exc = None
            reason = f"listener error: {type(exc).__name__}: {exc}"
            log.warning("%s: %s", self.name, reason)
            with self._lock:
                self.listener_errors += 1
                self._listener_fault = reason
            return
        reason = f"{self.name}: CAN receive failed: {type(exc).__name__}: {exc}"
        with self._lock:
            first = self._recv_error is None
            self._recv_error = reason
        if first:
            log.warning("%s", reason)
        self._stop.wait(self.RECV_ERROR_BACKOFF_S)

    # -- state (caller's thread) --------------------------------------------------
    def down_reason(self) -> str | None:
        """Why the bus is unusable now (the last send failed, or receiving fails), else
        None. A send failure clears with the next successful send, a receive failure
        with the next frame received."""
        with self._lock:
            return self._send_error or self._recv_error

    def faults(self) -> list[str]:
        with self._lock:
            return [f for f in (self._bus_off, self._listener_fault) if f]

    def clear_latched(self) -> None:
        with self._lock:
            self._listener_fault = None
            self._bus_off = None


# ----------------------------------------------------------------------------------
@dataclass
class AxisStatus:
    """What the driver knows of one axis (times on the injected clock)."""

    node: int
    axis_error: int = 0
    axis_state: int | None = None
    procedure_result: int = 0
    trajectory_done: bool = False
    heartbeat_s: float | None = None
    heartbeats: int = 0
    pos_turns: float | None = None
    vel_turns_s: float | None = None
    estimate_s: float | None = None
    #: The first position heard since open: odometry counts travel from there.
    first_pos_turns: float | None = None


def _positive(v: float) -> bool:
    return math.isfinite(v) and v > 0


def _node(v: int) -> bool:
    return 0 <= v <= cs.MAX_NODE


Node = Annotated[int, Expect(f"a node id 0..{cs.MAX_NODE}", _node)]
Sign = Annotated[int, Expect("1 or -1", lambda v: v in (1, -1))]
_CURVE = "a list of [volts, fraction] pairs, volts increasing, fractions 0..1 non-decreasing"


class CanSettings(Settings):
    """The CAN bus settings of the ODrive drivers."""

    interface: Annotated[
        str, Expect("a python-can interface (" + ", ".join(sorted(can.VALID_INTERFACES)) + ")",
                    lambda v: v in can.VALID_INTERFACES)
    ] = Field(default="socketcan", description="the python-can interface")
    channel: Annotated[str | int, Expect("a string or an integer")] = Field(description="the bus (e.g. can0)")
    bitrate: PositiveInt | None = Field(default=None, description="bus bitrate (unset: as the interface is set up)")
    firmware: Annotated[Literal["0.5", "0.6"], Expect('"0.5" or "0.6"')] = Field(
        default="0.6", description="the ODrive firmware's CAN protocol"
    )


class ODriveDriveSettings(CanSettings):
    """``[drivers.drive]`` of ``kind = "odrive-can"`` (see :class:`ODriveDrive`)."""

    left_node: Node = Field(default=0, description="the left axis's node id")
    right_node: Node = Field(default=1, description="the right axis's node id")
    left_sign: Sign = Field(default=1, description="the left wheel's direction")
    right_sign: Sign | None = Field(default=None, description="the right wheel's direction (or invert_right)")
    invert_right: Bool | None = Field(default=None, description="the right motor is mirrored (right_sign = -1)")
    period_s: PositiveFloat = Field(default=0.05, description="poll period (s)")
    watchdog_timeout_s: Annotated[float, Expect(f"0 (disabled) or at least {SILENT_PERIODS} x period_s")] = Field(
        default=0.5, description="the axes' watchdog (s)"
    )
    input_mode: Annotated[Literal["passthrough", "vel_ramp"], Expect('"passthrough" or "vel_ramp"')] = Field(
        default="passthrough", description="the axes' input mode"
    )
    wheel_diameter_m: PositiveFloat = Field(description="wheel diameter (m)")
    gear_ratio: PositiveFloat = Field(default=1.0, description="motor turns per wheel turn")
    wheel_base_m: PositiveFloat = Field(default=0.5, description="distance between the wheels (m)")
    max_wheel_speed_mps: PositiveFloat = Field(default=0.5, description="top wheel speed (m/s)")
    heartbeat_period_s: PositiveFloat = Field(default=0.1, description="the axes' heartbeat period (s)")

    @model_validator(mode="after")
    def _consistent(self) -> ODriveDriveSettings:
        if self.left_node == self.right_node:
            raise refuse("right_node", "must differ from left_node", self.right_node)
        if self.right_sign is not None and self.invert_right is not None:
            raise refuse("invert_right", "give either right_sign or invert_right, not both", self.invert_right)
        least = SILENT_PERIODS * self.period_s
        if not (self.watchdog_timeout_s == 0 or self.watchdog_timeout_s >= least):
            raise refuse("watchdog_timeout_s",
                         f"must be 0 (disabled) or at least {SILENT_PERIODS} x period_s ({least:g} s)",
                         self.watchdog_timeout_s)
        return self


class ODriveBatterySettings(CanSettings):
    """``[drivers.battery]`` of ``kind = "odrive-can"``: the bus volts through a curve."""

    node: Node = Field(default=0, description="the axis whose bus voltage is read")
    period_s: PositiveFloat = Field(default=1.0, description="poll period (s)")
    curve: Annotated[list[Any], Expect(_CURVE, lambda v: valid_curve(v))] = Field(
        description="[volts, fraction] pairs: the battery's charge by bus volts"
    )


class ODriveDrive(DriveBase):
    """Two ODrive axes (left and right wheel) on one CAN bus."""

    kind: ClassVar[str] = "odrive-can"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        interface: str,
        channel: str | int,
        wheel_diameter_m: float,
        bitrate: int | None = None,
        left_node: int = 0,
        right_node: int = 1,
        left_sign: int = 1,
        right_sign: int = 1,
        gear_ratio: float = 1.0,
        wheel_base_m: float = 0.5,
        max_wheel_speed_mps: float = 0.5,
        period_s: float = 0.05,
        heartbeat_period_s: float = 0.1,
        watchdog_timeout_s: float = 0.5,
        firmware: cs.Firmware = cs.Firmware.V0_6,
        input_mode: cs.InputMode = cs.InputMode.PASSTHROUGH,
    ) -> None:
        super().__init__(
            name, clock, period_s=period_s, wheel_base_m=wheel_base_m, max_wheel_speed_mps=max_wheel_speed_mps
        )
        for what, node in (("left_node", left_node), ("right_node", right_node)):
            if not (isinstance(node, int) and _node(node)):
                raise ValueError(f"{what} must be 0..{cs.MAX_NODE}, got {node!r}")
        if left_node == right_node:
            raise ValueError(f"left_node and right_node must differ, both are {left_node}")
        for what, sign in (("left_sign", left_sign), ("right_sign", right_sign)):
            if sign not in (1, -1):
                raise ValueError(f"{what} must be 1 or -1, got {sign!r}")
        positives = (
            ("wheel_diameter_m", wheel_diameter_m), ("gear_ratio", gear_ratio),
            ("heartbeat_period_s", heartbeat_period_s)
        )
        for what, value in positives:
            if not _positive(value):
                raise ValueError(f"{what} must be positive, got {value!r}")
        if not (math.isfinite(watchdog_timeout_s) and watchdog_timeout_s >= 0):
            raise ValueError(
                f"watchdog_timeout_s must be >= 0 (0 = disabled on the ODrive), got {watchdog_timeout_s!r}"
            )
        if watchdog_timeout_s and period_s * SILENT_PERIODS > watchdog_timeout_s:
            raise ValueError(
                f"period_s = {period_s!r} is not well inside watchdog_timeout_s = {watchdog_timeout_s!r} "
                f"(setpoints are re-sent every period; need period_s <= watchdog_timeout_s / {SILENT_PERIODS})"
            )
        if watchdog_timeout_s == 0:
            log.warning(
                "%s: the ODrive axis watchdog is declared disabled: a hung controller will not stop the wheels", name
            )
        self.left_node, self.right_node = left_node, right_node
        self.left_sign, self.right_sign = left_sign, right_sign
        self.wheel_diameter_m = float(wheel_diameter_m)
        self.gear_ratio = float(gear_ratio)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self.firmware = firmware
        self.input_mode = cs.InputMode(input_mode)
        self._lock = threading.Lock()
        self._axes = {left_node: AxisStatus(left_node), right_node: AxisStatus(right_node)}
        self._link = CanLink(
            name, clock, interface=interface, channel=channel, bitrate=bitrate,
            nodes=(left_node, right_node), handler=self._on_frame,
        )
        self._setpoint_turns_s = {left_node: 0.0, right_node: 0.0}
        self._armed = False
        self._estopped = False
        self._closed_loop_requested_s: float | None = None
        self._link_opened_s: float | None = None
        self._odo = Odometry()
        self._odo_ref: tuple[float, float] | None = None

    # -- configuration ------------------------------------------------------------
    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> ODriveDrive:
        s = driver_settings(ODriveDriveSettings, role, settings, context)
        right_sign = s.right_sign if s.right_sign is not None else -1 if s.invert_right else 1
        return cls(
            role, context.clock, interface=s.interface, channel=s.channel, bitrate=s.bitrate,
            left_node=s.left_node, right_node=s.right_node, left_sign=s.left_sign, right_sign=right_sign,
            wheel_diameter_m=s.wheel_diameter_m, gear_ratio=s.gear_ratio, wheel_base_m=s.wheel_base_m,
            max_wheel_speed_mps=s.max_wheel_speed_mps, period_s=s.period_s, heartbeat_period_s=s.heartbeat_period_s,
            watchdog_timeout_s=s.watchdog_timeout_s, firmware=cs.Firmware(s.firmware),
            input_mode=cs.InputMode[s.input_mode.upper()],
        )

    # -- conversions ----------------------------------------------------------------
    @property
    def _wheel_circumference_m(self) -> float:
        return math.pi * self.wheel_diameter_m

    def _sign(self, node: int) -> int:
        return self.left_sign if node == self.left_node else self.right_sign

    def motor_turns_s(self, node: int, wheel_mps: float) -> float:
        """Motor velocity (turns/s) for a wheel speed (m/s) on axis ``node``."""
        return self._sign(node) * wheel_mps / self._wheel_circumference_m * self.gear_ratio

    def wheel_mps(self, node: int, motor_turns_s: float) -> float:
        """Wheel speed (m/s) for a motor velocity (turns/s) on axis ``node``."""
        return self._sign(node) * motor_turns_s / self.gear_ratio * self._wheel_circumference_m

    def _side(self, node: int) -> str:
        return "left" if node == self.left_node else "right"

    # -- lifecycle hooks ----------------------------------------------------------------
    def _open(self) -> None:
        self._link.open()
        now = self.clock.now()
        self._link_opened_s = now
        with self._lock:
            self._axes = {n: AxisStatus(n) for n in self._axes}
            self._odo_ref = None
            self._odo = Odometry(t_s=now)
        self._estopped = False
        try:
            self._arm()
        except DriverError:
            self._link.close()
            raise

    def _arm(self) -> None:
        """Zero setpoints, velocity control, closed loop (in that order) on both axes."""
        for node in self._axes:
            self._setpoint_turns_s[node] = 0.0
        self._cmd_left_mps = self._cmd_right_mps = 0.0
        for node in self._axes:
            self._link.send(cs.encode_set_controller_mode(node, cs.ControlMode.VELOCITY_CONTROL, self.input_mode))
            self._link.send(cs.encode_set_input_vel(node, 0.0))
            self._link.send(cs.encode_set_axis_state(node, cs.AxisState.CLOSED_LOOP_CONTROL))
        self._armed = True
        self._closed_loop_requested_s = self.clock.now()

    def _close(self) -> None:
        try:
            for node in self._axes:
                self._link.send(cs.encode_set_input_vel(node, 0.0))
                self._link.send(cs.encode_set_axis_state(node, cs.AxisState.IDLE))
        except DriverError as err:
            log.warning("%s: could not idle the axes while closing: %s", self.name, err)
        finally:
            self._armed = False
            self._link.close()

    # -- frames (Notifier thread) -----------------------------------------------------
    def _on_frame(self, node: int, cmd: int, data: bytes, t_s: float) -> None:
        if cmd == cs.Cmd.HEARTBEAT:
            hb = cs.decode_heartbeat(data, self.firmware)
            with self._lock:
                axis = self._axes[node]
                axis.axis_error, axis.axis_state = hb.axis_error, hb.axis_state
                axis.procedure_result, axis.trajectory_done = hb.procedure_result, hb.trajectory_done
                axis.heartbeat_s = t_s
                axis.heartbeats += 1
        elif cmd == cs.Cmd.GET_ENCODER_ESTIMATES:
            est = cs.decode_encoder_estimates(data)
            if not (math.isfinite(est.pos_turns) and math.isfinite(est.vel_turns_s)):
                raise DriverProtocolError(
                    f"node {node}: non-finite encoder estimate {est.pos_turns!r}, {est.vel_turns_s!r}"
                )
            with self._lock:
                axis = self._axes[node]
                axis.pos_turns, axis.vel_turns_s, axis.estimate_s = est.pos_turns, est.vel_turns_s, t_s
                if axis.first_pos_turns is None:
                    axis.first_pos_turns = est.pos_turns
        # other commands (our own requests echoed by other hosts, replies we did not ask for) are ignored

    # -- state ----------------------------------------------------------------------
    def axes(self) -> dict[str, AxisStatus]:
        """Snapshots of both axes, keyed ``"left"`` / ``"right"``."""
        with self._lock:
            return {self._side(n): dataclasses.replace(a) for n, a in self._axes.items()}

    @property
    def link(self) -> CanLink:
        return self._link

    def _label(self, node: int) -> str:
        return f"{self._side(node)} axis (node {node})"

    def _heartbeat_faults(self, now: float, axes: Sequence[AxisStatus]) -> list[str]:
        """Axes silent for more than SILENT_PERIODS heartbeat periods (or never heard
        that long after open)."""
        faults: list[str] = []
        for axis in axes:
            ref = axis.heartbeat_s if axis.heartbeat_s is not None else self._link_opened_s
            if ref is not None and now - ref > SILENT_PERIODS * self.heartbeat_period_s:
                what = "heartbeat silent" if axis.heartbeat_s is not None else "no heartbeat since open"
                faults.append(
                    f"{self._label(axis.node)}: {what} for {now - ref:.3f} s"
                    f" (> {SILENT_PERIODS} x {self.heartbeat_period_s:g} s)"
                )
        return faults

    def _axis_faults(self, now: float) -> list[str]:
        with self._lock:
            axes = [dataclasses.replace(a) for a in self._axes.values()]
        faults = self._heartbeat_faults(now, axes)
        for axis in axes:
            label = self._label(axis.node)
            if axis.axis_error:
                names = ", ".join(cs.axis_error_names(axis.axis_error, self.firmware))
                faults.append(f"{label}: axis error 0x{axis.axis_error:08X} ({names})")
            elif self._not_closed_loop(axis):
                faults.append(f"{label}: {cs.state_name(axis.axis_state or 0)} while closed-loop control is requested")
        return faults

    def _not_closed_loop(self, axis: AxisStatus) -> bool:
        """True when a heartbeat sent well after our closed-loop request shows another state."""
        if not self._armed or self._closed_loop_requested_s is None or axis.heartbeat_s is None:
            return False
        fresh = axis.heartbeat_s - self._closed_loop_requested_s > self.heartbeat_period_s
        return fresh and axis.axis_state != cs.AxisState.CLOSED_LOOP_CONTROL

    def faults(self) -> list[str]:
        if not self.is_open:
            return []
        faults = self._axis_faults(self.clock.now())
        if self._estopped:
            faults.append("e-stop sent by the driver (clear_errors() re-arms)")
        return faults + self._link.faults()

    # -- motion ---------------------------------------------------------------------
    def _raise_if_down(self) -> None:
        reason = self._link.down_reason()
        if reason is not None:
            raise DriverDisconnected(reason)

    def _set_wheels(self, left_mps: float, right_mps: float) -> None:
        if left_mps or right_mps:
            faults = self.faults()
            if faults:
                raise DriverFault(f"{self.name}: motion refused: {'; '.join(faults)}")
        self._setpoint_turns_s[self.left_node] = self.motor_turns_s(self.left_node, left_mps)
        self._setpoint_turns_s[self.right_node] = self.motor_turns_s(self.right_node, right_mps)
        self._send_setpoints()

    def _send_setpoints(self) -> None:
        for node, vel in self._setpoint_turns_s.items():
            self._link.send(cs.encode_set_input_vel(node, vel))

    def _zero_setpoints(self) -> None:
        for node in self._setpoint_turns_s:
            self._setpoint_turns_s[node] = 0.0
        self._cmd_left_mps = self._cmd_right_mps = 0.0

    def _stop(self) -> None:
        self._zero_setpoints()
        try:
            self._send_setpoints()
        except DriverError as err:  # stop() must be safe to call; the failure shows in health
            self._set_disconnected(str(err))
            log.warning("%s: stop could not be sent: %s", self.name, err)

    def estop(self) -> None:
        """Send Estop to both axes (they disarm with ESTOP_REQUESTED) and stay disarmed
        until :meth:`clear_errors`. Raises :class:`DriverDisconnected` if it could not be
        sent to an axis (it is tried on both)."""
        self._zero_setpoints()
        self._armed = False
        self._estopped = True
        failures: list[str] = []
        for node in self._axes:
            try:
                self._link.send(cs.encode_estop(node))
            except DriverError as err:
                failures.append(str(err))
        log.warning("%s: e-stop sent", self.name)
        if failures:
            raise DriverDisconnected("; ".join(failures))

    def clear_errors(self) -> None:
        """Clear both axes' errors and the driver's latched faults, then re-arm
        closed-loop velocity control with zero setpoints."""
        if not self.is_open:
            raise DriverError(f"{self.name}: clear_errors requested while the driver is not open")
        self._raise_if_down()
        for node in self._axes:
            self._link.send(cs.encode_clear_errors(node, self.firmware))
        self._link.clear_latched()
        self._set_fault(None)
        self._estopped = False
        self._arm()
        log.info("%s: errors cleared, axes re-armed", self.name)

    # -- polling and odometry ----------------------------------------------------------
    def _poll(self) -> None:
        now = self.clock.now()
        self._integrate()
        axes = list(self.axes().values())
        if any(a.axis_error for a in axes) or self._estopped:
            self._zero_setpoints()
        elif self._armed and any(self._not_closed_loop(a) for a in axes):
            # a missed request or an idled axis without error: zero first, then re-request
            requested_s = self._closed_loop_requested_s
            if requested_s is not None and now - requested_s > SILENT_PERIODS * self.heartbeat_period_s:
                log.warning("%s: axis not in closed loop; re-requesting", self.name)
                self._arm()
        self._send_setpoints()  # raises DriverDisconnected while sending fails
        self._raise_if_down()  # receiving failed (cleared when frames arrive again)
        if all(a.heartbeat_s is not None for a in axes) and not self._heartbeat_faults(now, axes):
            self._seen()

    def _integrate(self) -> None:
        with self._lock:
            left, right = self._axes[self.left_node], self._axes[self.right_node]
            if left.pos_turns is None or right.pos_turns is None:
                return
            pos = (left.pos_turns, right.pos_turns)
            vel = (left.vel_turns_s or 0.0, right.vel_turns_s or 0.0)
            t_s = max(left.estimate_s or 0.0, right.estimate_s or 0.0)
            if self._odo_ref is None:
                if left.first_pos_turns is None or right.first_pos_turns is None:
                    raise RuntimeError("an encoder position without a first one")
                self._odo_ref = (left.first_pos_turns, right.first_pos_turns)
            d_left = self.wheel_mps(self.left_node, pos[0] - self._odo_ref[0])
            d_right = self.wheel_mps(self.right_node, pos[1] - self._odo_ref[1])
            self._odo_ref = pos
            odo = self._odo
            ds = 0.5 * (d_left + d_right)
            dyaw = (d_right - d_left) / self.wheel_base_m
            heading = odo.yaw_rad + 0.5 * dyaw
            v_left, v_right = self.wheel_mps(self.left_node, vel[0]), self.wheel_mps(self.right_node, vel[1])
            self._odo = Odometry(
                x_m=odo.x_m + ds * math.cos(heading),
                y_m=odo.y_m + ds * math.sin(heading),
                yaw_rad=math.remainder(odo.yaw_rad + dyaw, math.tau),
                v_mps=0.5 * (v_left + v_right),
                w_radps=(v_right - v_left) / self.wheel_base_m,
                t_s=t_s,
            )

    def _odometry(self) -> Odometry:
        self._integrate()
        with self._lock:
            return self._odo


# ----------------------------------------------------------------------------------
def valid_curve(curve: Any) -> bool:
    """A volts -> fraction curve: at least two ``[volts, fraction]`` pairs, volts strictly
    increasing, fractions in 0..1 and non-decreasing."""
    if not isinstance(curve, (list, tuple)) or len(curve) < 2:
        return False
    points: list[tuple[float, float]] = []
    for point in curve:
        if not (isinstance(point, (list, tuple)) and len(point) == 2):
            return False
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in point):
            return False
        points.append((float(point[0]), float(point[1])))
    volts_ok = all(b[0] > a[0] for a, b in pairwise(points))
    fractions_ok = all(0.0 <= p[1] <= 1.0 for p in points) and all(b[1] >= a[1] for a, b in pairwise(points))
    return volts_ok and fractions_ok


def curve_fraction(curve: Sequence[tuple[float, float]], volts: float) -> float:
    """Piecewise-linear fraction at ``volts``, held at the curve's ends."""
    if volts <= curve[0][0]:
        return curve[0][1]
    for (v0, f0), (v1, f1) in pairwise(curve):
        if volts <= v1:
            return f0 + (f1 - f0) * (volts - v0) / (v1 - v0)
    return curve[-1][1]


class ODriveBattery(Battery):
    """DC bus voltage of one ODrive (Get_Vbus_Voltage, requested once per ``period_s``),
    with the charge fraction from a volts -> fraction curve."""

    kind: ClassVar[str] = "odrive-can"

    def __init__(
        self,
        name: str,
        clock: Clock,
        *,
        interface: str,
        channel: str | int,
        curve: Sequence[Sequence[float]],
        bitrate: int | None = None,
        node: int = 0,
        period_s: float = 1.0,
        firmware: cs.Firmware = cs.Firmware.V0_6,
    ) -> None:
        super().__init__(name, clock, period_s=period_s)
        if not (isinstance(node, int) and _node(node)):
            raise ValueError(f"node must be 0..{cs.MAX_NODE}, got {node!r}")
        if not valid_curve(curve):
            raise ValueError(
                f"curve must be [volts, fraction] pairs, volts increasing, fractions 0..1 non-decreasing, got {curve!r}"
            )
        self.node = node
        self.firmware = firmware
        self.curve: list[tuple[float, float]] = [(float(v), float(f)) for v, f in curve]
        self._lock = threading.Lock()
        self._volts: float | None = None
        self._volts_s: float | None = None
        self._consumed_s: float | None = None
        self._requested_s: float | None = None
        self._link = CanLink(
            name, clock, interface=interface, channel=channel, bitrate=bitrate, nodes=(node,), handler=self._on_frame
        )

    @classmethod
    def from_config(cls, role: str, settings: Mapping[str, Any], context: DriverContext) -> ODriveBattery:
        s = driver_settings(ODriveBatterySettings, role, settings, context)
        return cls(role, context.clock, interface=s.interface, channel=s.channel, bitrate=s.bitrate, node=s.node,
                   period_s=s.period_s, curve=s.curve, firmware=cs.Firmware(s.firmware))

    @property
    def link(self) -> CanLink:
        return self._link

    def _open(self) -> None:
        with self._lock:
            self._volts = self._volts_s = self._consumed_s = None
        self._requested_s = None
        self._link.open()

    def _close(self) -> None:
        self._link.close()

    def _on_frame(self, node: int, cmd: int, data: bytes, t_s: float) -> None:
        if cmd != cs.Cmd.GET_VBUS_VOLTAGE:
            return
        reply = cs.decode_vbus_voltage(data, self.firmware)
        if not (math.isfinite(reply.volts) and reply.volts >= 0):
            raise DriverProtocolError(f"node {node}: implausible bus voltage {reply.volts!r}")
        with self._lock:
            self._volts, self._volts_s = reply.volts, t_s

    def _poll(self) -> None:
        reason = self._link.down_reason()
        if reason is not None:
            raise DriverDisconnected(reason)
        now = self.clock.now()
        with self._lock:
            volts_s = self._volts_s
        if volts_s is not None and volts_s != self._consumed_s:
            self._consumed_s = volts_s
            self._seen()
        if self._requested_s is None or now - self._requested_s >= self.period_s:
            self._requested_s = now
            self._link.send(cs.encode_get_vbus_voltage(self.node))

    def _device_fault(self) -> str | None:
        faults = self._link.faults()
        return "; ".join(faults) if faults else None

    def clear_errors(self) -> None:
        """Clear the latched listener / bus-off faults."""
        self._link.clear_latched()

    def _reading(self) -> BatteryReading:
        with self._lock:
            volts, t_s = self._volts, self._volts_s
        if volts is None:
            return BatteryReading()
        return BatteryReading(volts=volts, fraction=curve_fraction(self.curve, volts), t_s=t_s)
