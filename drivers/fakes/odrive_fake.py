"""A fake ODrive on a python-can bus (``virtual`` in tests), written from the CANSimple
facts in ``shared/protocols``.

Per node it sends heartbeats (default every 100 ms) and encoder estimates (~10 ms),
obeys Set_Controller_Mode, Set_Input_Vel, Set_Axis_State, Clear_Errors, Estop and the
RTR requests Get_Encoder_Estimates, Get_Error and Get_Vbus_Voltage, integrates each
axis' position from its velocity, and runs the axis watchdog: an axis in closed loop
that gets no setpoint within ``watchdog_timeout_s`` disarms (IDLE, zero speed) with
WATCHDOG_TIMER_EXPIRED set. Like the real device it keeps the last ``input_vel``
across a disarm, so a host that re-arms without zeroing it resumes the old speed.

Test hooks: :meth:`ODriveFake.go_silent`, :meth:`ODriveFake.inject_error_frame`,
:meth:`ODriveFake.raise_axis_error`, :meth:`ODriveFake.send_raw`; every frame received
is kept in :meth:`ODriveFake.received` for checking against ODrive's DBC.

The fake runs on real time (it is the device; the virtual bus is real time too).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from types import TracebackType

import can

from drivers.errors import DriverProtocolError
from drivers.protocols import cansimple as cs

log = logging.getLogger(__name__)


@dataclass
class FakeAxis:
    node: int
    state: int = cs.AxisState.IDLE
    error: int = 0
    control_mode: int = cs.ControlMode.POSITION_CONTROL
    input_mode: int = cs.InputMode.PASSTHROUGH
    input_vel_turns_s: float = 0.0
    vel_turns_s: float = 0.0
    pos_turns: float = 0.0
    last_setpoint_s: float | None = None
    silent: bool = False
    heartbeats_sent: int = 0
    setpoints: int = 0

    @property
    def closed_loop(self) -> bool:
        return self.state == cs.AxisState.CLOSED_LOOP_CONTROL


class ODriveFake:
    """Fake ODrive axes ``nodes`` on ``channel`` of python-can ``interface``."""

    def __init__(
        self,
        channel: str,
        *,
        nodes: Iterable[int] = (0, 1),
        interface: str = "virtual",
        firmware: cs.Firmware = cs.Firmware.V0_6,
        heartbeat_period_s: float = 0.1,
        encoder_period_s: float = 0.01,
        watchdog_timeout_s: float = 0.5,
        vbus_v: float = 48.0,
    ) -> None:
        if heartbeat_period_s <= 0 or encoder_period_s <= 0 or watchdog_timeout_s < 0:
            raise ValueError("periods must be positive and the watchdog timeout >= 0")
        self.channel = channel
        self.interface = interface
        self.firmware = firmware
        self.heartbeat_period_s = heartbeat_period_s
        self.encoder_period_s = encoder_period_s
        self.watchdog_timeout_s = watchdog_timeout_s
        self.vbus_v = vbus_v
        self._axes = {n: FakeAxis(n) for n in nodes}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._received: list[tuple[float, can.Message]] = []
        self.bad_frames = 0
        self._bus: can.BusABC | None = None
        self._thread: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------
    def start(self) -> ODriveFake:
        if self._thread is not None:
            return self
        self._bus = can.Bus(interface=self.interface, channel=self.channel)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"ODriveFake {self.channel}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> ODriveFake:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- test hooks ---------------------------------------------------------------
    def axis(self, node: int) -> FakeAxis:
        """A snapshot of one axis."""
        with self._lock:
            return dataclasses.replace(self._axes[node])

    def received(self) -> list[can.Message]:
        """Every frame received so far (oldest first)."""
        with self._lock:
            return [m for _, m in self._received]

    def clear_received(self) -> None:
        with self._lock:
            self._received.clear()

    def go_silent(self, node: int | None = None, silent: bool = True) -> None:
        """Stop (or resume) everything ``node`` (default: every node) sends."""
        with self._lock:
            for axis in self._axes.values():
                if node is None or axis.node == node:
                    axis.silent = silent

    def raise_axis_error(self, node: int, bits: int) -> None:
        """Set axis error ``bits``; the axis disarms like the real one."""
        with self._lock:
            axis = self._axes[node]
            axis.error |= bits
            self._disarm(axis)

    def set_vbus(self, volts: float) -> None:
        with self._lock:
            self.vbus_v = volts

    def inject_error_frame(self, arbitration_id: int = 0x040, data: bytes = bytes(8)) -> None:
        """Put an error frame on the bus (0x040 = bus-off in SocketCAN's error classes)."""
        self.send_raw(can.Message(arbitration_id=arbitration_id, is_error_frame=True, is_extended_id=False, data=data))

    def send_raw(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            raise RuntimeError("the fake is not started")
        bus.send(msg)

    def wait_until(self, predicate: Callable[[ODriveFake], bool], timeout_s: float = 2.0) -> bool:
        """Real-time wait (for tests) until ``predicate(self)``; returns whether it held."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            time.sleep(0.002)
        return predicate(self)

    # -- device loop ----------------------------------------------------------------
    def _run(self) -> None:
        bus = self._bus
        if bus is None:
            raise RuntimeError("the device loop runs without a bus (start() opens it first)")
        last_s = time.monotonic()
        next_hb_s = last_s
        next_enc_s = last_s
        while not self._stop.is_set():
            now = time.monotonic()
            timeout_s = max(0.0, min(next_hb_s, next_enc_s) - now)
            try:
                msg = bus.recv(min(timeout_s, 0.005))
            except can.CanError:
                if self._stop.wait(0.01):
                    break
                continue
            now = time.monotonic()
            out: list[cs.Frame] = []
            with self._lock:
                self._step(now - last_s, now)
                last_s = now
                if msg is not None:
                    self._received.append((now, msg))
                    out.extend(self._handle(msg, now))
                if now >= next_hb_s:
                    next_hb_s = now + self.heartbeat_period_s
                    out.extend(self._heartbeats())
                if now >= next_enc_s:
                    next_enc_s = now + self.encoder_period_s
                    out.extend(
                        cs.encode_encoder_estimates(a.node, a.pos_turns, a.vel_turns_s)
                        for a in self._axes.values()
                        if not a.silent
                    )
            for frame in out:
                try:
                    bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))
                except can.CanError:
                    log.debug("fake ODrive: send failed", exc_info=True)

    def _step(self, dt_s: float, now: float) -> None:
        for axis in self._axes.values():
            if axis.closed_loop and self.watchdog_timeout_s > 0 and axis.last_setpoint_s is not None:
                if now - axis.last_setpoint_s > self.watchdog_timeout_s:
                    axis.error |= cs.watchdog_bit(self.firmware)
                    self._disarm(axis)
            axis.vel_turns_s = (
                axis.input_vel_turns_s
                if axis.closed_loop and axis.control_mode == cs.ControlMode.VELOCITY_CONTROL
                else 0.0
            )
            axis.pos_turns += axis.vel_turns_s * dt_s

    def _disarm(self, axis: FakeAxis) -> None:
        axis.state = cs.AxisState.IDLE
        axis.vel_turns_s = 0.0

    def _heartbeats(self) -> list[cs.Frame]:
        frames = []
        for axis in self._axes.values():
            if axis.silent:
                continue
            axis.heartbeats_sent += 1
            hb = cs.Heartbeat(axis.error, int(axis.state), 0, False)
            frames.append(cs.encode_heartbeat(axis.node, hb, self.firmware))
        return frames

    def _handle(self, msg: can.Message, now: float) -> list[cs.Frame]:
        if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id > 0x7FF:
            return []
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & cs.MAX_CMD
        axis = self._axes.get(node)
        if axis is None:
            return []
        data = bytes(msg.data)
        try:
            return self._command(axis, cmd, data, msg.is_remote_frame, now)
        except DriverProtocolError:
            self.bad_frames += 1
            log.debug("fake ODrive node %d: malformed command 0x%02X %s", node, cmd, data.hex())
            return []

    def _command(self, axis: FakeAxis, cmd: int, data: bytes, rtr: bool, now: float) -> list[cs.Frame]:
        if rtr:
            if axis.silent:
                return []
            if cmd == cs.Cmd.GET_VBUS_VOLTAGE:
                return [cs.encode_vbus_voltage(axis.node, self.vbus_v, self.firmware, 1.5)]
            if cmd == cs.Cmd.GET_ENCODER_ESTIMATES:
                return [cs.encode_encoder_estimates(axis.node, axis.pos_turns, axis.vel_turns_s)]
            if cmd == cs.Cmd.GET_ERROR:
                return [cs.encode_error_reply(axis.node, cs.ErrorReply(axis.error, axis.error), self.firmware)]
            return []
        if cmd == cs.Cmd.SET_INPUT_VEL:
            axis.input_vel_turns_s, _torque = cs.decode_set_input_vel(data)
            axis.last_setpoint_s = now
            axis.setpoints += 1
        elif cmd == cs.Cmd.SET_AXIS_STATE:
            requested = cs.decode_set_axis_state(data)
            if requested == cs.AxisState.CLOSED_LOOP_CONTROL:
                if axis.error == 0:  # the real axis refuses to arm while an error is set
                    axis.state = requested
                    axis.last_setpoint_s = now
            elif requested == cs.AxisState.IDLE:
                self._disarm(axis)
        elif cmd == cs.Cmd.SET_CONTROLLER_MODE:
            axis.control_mode, axis.input_mode = cs.decode_set_controller_mode(data)
        elif cmd == cs.Cmd.ESTOP:
            axis.error |= cs.estop_bit(self.firmware)
            self._disarm(axis)
        elif cmd == cs.Cmd.CLEAR_ERRORS:
            axis.error = 0
        return []
