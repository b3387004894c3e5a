"""ODrive CANSimple: a pure codec (no I/O, no python-can).

A frame's arbitration id is ``node << 5 | cmd`` (11-bit ids, node 0-63, cmd 0-31);
payloads are little-endian with IEEE-754 single floats. "Get" messages are requested
with remote (RTR) frames. Every frame here is a :class:`Frame` (id, data, rtr); the
driver turns it into a ``can.Message``.

Two firmware generations differ where it matters to us:

==========================  ================================  =============================
what                        0.5.x                             0.6.x
==========================  ================================  =============================
Heartbeat (0x001)           Axis_Error u32 @0, Axis_State     Axis_Error u32 @0, Axis_State
                            u32 @4                            u8 @4, Procedure_Result u8 @5,
                                                              Trajectory_Done u8 @6 (bit 0)
Get_Error (0x003)           Motor_Error u32 @0                Active_Errors u32 @0,
                                                              Disarm_Reason u32 @4
Get_Vbus_Voltage (0x017)    Vbus f32 @0                       Vbus f32 @0, Ibus f32 @4
axis error bits             AxisError (watchdog 0x800,        ODriveError (watchdog
                            e-stop 0x4000)                    0x1000000, e-stop 0x2000000)
==========================  ================================  =============================

Decoders are strict: a payload shorter than its layout raises
:class:`drivers.errors.DriverProtocolError`.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

from drivers.errors import DriverProtocolError

#: Highest node id (6 bits).
MAX_NODE = 0x3F
#: Highest command id (5 bits).
MAX_CMD = 0x1F
#: Data length used for every data frame we encode (what ODrive's DBC declares).
FRAME_DLC = 8


class Cmd(enum.IntEnum):
    """CANSimple command ids (the low 5 bits of the arbitration id)."""

    HEARTBEAT = 0x001
    ESTOP = 0x002
    GET_ERROR = 0x003
    SET_AXIS_STATE = 0x007
    GET_ENCODER_ESTIMATES = 0x009
    SET_CONTROLLER_MODE = 0x00B
    SET_INPUT_VEL = 0x00D
    GET_VBUS_VOLTAGE = 0x017
    CLEAR_ERRORS = 0x018


class AxisState(enum.IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    SENSORLESS_CONTROL = 5
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8
    LOCKIN_SPIN = 9
    ENCODER_DIR_FIND = 10
    HOMING = 11
    ENCODER_HALL_POLARITY_CALIBRATION = 12
    ENCODER_HALL_PHASE_CALIBRATION = 13


class ControlMode(enum.IntEnum):
    VOLTAGE_CONTROL = 0
    TORQUE_CONTROL = 1
    VELOCITY_CONTROL = 2
    POSITION_CONTROL = 3


class InputMode(enum.IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2
    POS_FILTER = 3
    MIX_CHANNELS = 4
    TRAP_TRAJ = 5
    TORQUE_RAMP = 6
    MIRROR = 7
    TUNING = 8


class Firmware(enum.Enum):
    """The firmware generation, selecting payload layouts and error bits."""

    V0_5 = "0.5"
    V0_6 = "0.6"


#: Axis error bits of firmware 0.5.x (``AxisError``).
AXIS_ERRORS_0_5: dict[int, str] = {
    0x00000001: "INVALID_STATE",
    0x00000002: "DC_BUS_UNDER_VOLTAGE",
    0x00000004: "DC_BUS_OVER_VOLTAGE",
    0x00000008: "CURRENT_MEASUREMENT_TIMEOUT",
    0x00000010: "BRAKE_RESISTOR_DISARMED",
    0x00000020: "MOTOR_DISARMED",
    0x00000040: "MOTOR_FAILED",
    0x00000080: "SENSORLESS_ESTIMATOR_FAILED",
    0x00000100: "ENCODER_FAILED",
    0x00000200: "CONTROLLER_FAILED",
    0x00000400: "POS_CTRL_DURING_SENSORLESS",
    0x00000800: "WATCHDOG_TIMER_EXPIRED",
    0x00001000: "MIN_ENDSTOP_PRESSED",
    0x00002000: "MAX_ENDSTOP_PRESSED",
    0x00004000: "ESTOP_REQUESTED",
    0x00008000: "DC_BUS_UNDER_CURRENT",
    0x00010000: "DC_BUS_OVER_CURRENT",
    0x00020000: "HOMING_WITHOUT_ENDSTOP",
    0x00040000: "OVER_TEMP",
    0x00080000: "UNKNOWN_POSITION",
}

#: Axis error bits of firmware 0.6.x (``ODriveError``).
AXIS_ERRORS_0_6: dict[int, str] = {
    0x00000001: "INITIALIZING",
    0x00000002: "SYSTEM_LEVEL",
    0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE",
    0x00000010: "BAD_CONFIG",
    0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT",
    0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE",
    0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT",
    0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP",
    0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION",
    0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED",
    0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED",
    0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED",
    0x40000000: "CALIBRATION_ERROR",
}

_AXIS_ERRORS: dict[Firmware, dict[int, str]] = {Firmware.V0_5: AXIS_ERRORS_0_5, Firmware.V0_6: AXIS_ERRORS_0_6}


def axis_error_bit(name: str, firmware: Firmware) -> int:
    """The bit of the named axis error under ``firmware`` (KeyError if it has none)."""
    for bit, bit_name in _AXIS_ERRORS[firmware].items():
        if bit_name == name:
            return bit
    raise KeyError(f"firmware {firmware.value} has no axis error {name!r}")


def watchdog_bit(firmware: Firmware) -> int:
    return axis_error_bit("WATCHDOG_TIMER_EXPIRED", firmware)


def estop_bit(firmware: Firmware) -> int:
    return axis_error_bit("ESTOP_REQUESTED", firmware)


def axis_error_names(bits: int, firmware: Firmware) -> list[str]:
    """Names of the set bits, lowest first; bits unknown to ``firmware`` as ``0x...``."""
    table = _AXIS_ERRORS[firmware]
    names: list[str] = []
    for shift in range(32):
        bit = 1 << shift
        if bits & bit:
            names.append(table.get(bit, f"0x{bit:08X}"))
    return names


def state_name(state: int) -> str:
    try:
        return AxisState(state).name
    except ValueError:
        return f"STATE_{state}"


# -- frames --------------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    """One classic CAN frame with an 11-bit id. ``rtr`` frames carry no data;
    ``dlc`` is their requested length."""

    arbitration_id: int
    data: bytes = b""
    rtr: bool = False
    dlc: int | None = None

    @property
    def node(self) -> int:
        return self.arbitration_id >> 5

    @property
    def cmd(self) -> int:
        return self.arbitration_id & MAX_CMD

    @property
    def length(self) -> int:
        return self.dlc if self.dlc is not None else len(self.data)


def arbitration_id(node: int, cmd: int) -> int:
    """``node << 5 | cmd``; out-of-range values raise ValueError."""
    if not (isinstance(node, int) and 0 <= node <= MAX_NODE):
        raise ValueError(f"CANSimple node id must be 0..{MAX_NODE}, got {node!r}")
    if not (isinstance(cmd, int) and 0 <= cmd <= MAX_CMD):
        raise ValueError(f"CANSimple command id must be 0..{MAX_CMD}, got {cmd!r}")
    return node << 5 | cmd


def split_id(arb_id: int) -> tuple[int, int]:
    """``(node, cmd)`` of an 11-bit arbitration id."""
    if not 0 <= arb_id <= 0x7FF:
        raise DriverProtocolError(f"CANSimple: arbitration id 0x{arb_id:X} is not an 11-bit id")
    return arb_id >> 5, arb_id & MAX_CMD


def _pad(payload: bytes) -> bytes:
    return payload + bytes(FRAME_DLC - len(payload))


def _finite(value: float, what: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return value


def _u32(value: int, what: str) -> int:
    if not (isinstance(value, int) and 0 <= value <= 0xFFFFFFFF):
        raise ValueError(f"{what} must be a u32, got {value!r}")
    return value


def _request(node: int, cmd: Cmd) -> Frame:
    return Frame(arbitration_id(node, cmd), b"", rtr=True, dlc=FRAME_DLC)


# -- host -> ODrive ------------------------------------------------------------------
def encode_estop(node: int) -> Frame:
    """Estop (0x002): no payload. The axis disarms with ESTOP_REQUESTED."""
    return Frame(arbitration_id(node, Cmd.ESTOP), b"")


def encode_get_error(node: int) -> Frame:
    """RTR request for Get_Error (0x003)."""
    return _request(node, Cmd.GET_ERROR)


def encode_set_axis_state(node: int, state: int) -> Frame:
    """Set_Axis_State (0x007): Axis_Requested_State u32 @0."""
    return Frame(arbitration_id(node, Cmd.SET_AXIS_STATE), _pad(struct.pack("<I", _u32(int(state), "axis state"))))


def encode_get_encoder_estimates(node: int) -> Frame:
    """RTR request for Get_Encoder_Estimates (0x009)."""
    return _request(node, Cmd.GET_ENCODER_ESTIMATES)


def encode_set_controller_mode(node: int, control_mode: int, input_mode: int) -> Frame:
    """Set_Controller_Mode (0x00B): Control_Mode u32 @0, Input_Mode u32 @4."""
    payload = struct.pack("<II", _u32(int(control_mode), "control mode"), _u32(int(input_mode), "input mode"))
    return Frame(arbitration_id(node, Cmd.SET_CONTROLLER_MODE), payload)


def encode_set_input_vel(node: int, vel_turns_s: float, torque_ff_nm: float = 0.0) -> Frame:
    """Set_Input_Vel (0x00D): Input_Vel f32 @0 (turns/s), Input_Torque_FF f32 @4 (Nm)."""
    payload = struct.pack("<ff", _finite(vel_turns_s, "velocity"), _finite(torque_ff_nm, "torque feed-forward"))
    return Frame(arbitration_id(node, Cmd.SET_INPUT_VEL), payload)


def encode_get_vbus_voltage(node: int) -> Frame:
    """RTR request for Get_Vbus_Voltage (0x017)."""
    return _request(node, Cmd.GET_VBUS_VOLTAGE)


def encode_clear_errors(node: int, firmware: Firmware) -> Frame:
    """Clear_Errors (0x018): no payload on 0.5.x; Identify u8 @0 (= 0) on 0.6.x."""
    data = b"" if firmware is Firmware.V0_5 else _pad(b"\x00")
    return Frame(arbitration_id(node, Cmd.CLEAR_ERRORS), data)


# -- ODrive -> host (also used by the fake device) -------------------------------------
@dataclass(frozen=True)
class Heartbeat:
    axis_error: int
    axis_state: int
    procedure_result: int = 0
    trajectory_done: bool = False


@dataclass(frozen=True)
class EncoderEstimates:
    pos_turns: float
    vel_turns_s: float


@dataclass(frozen=True)
class VbusVoltage:
    volts: float
    #: DC bus current (0.6.x only).
    current_a: float | None = None


@dataclass(frozen=True)
class ErrorReply:
    """Get_Error's reply: 0.6.x Active_Errors / Disarm_Reason; 0.5.x Motor_Error in
    ``active_errors`` and ``disarm_reason`` None."""

    active_errors: int
    disarm_reason: int | None = None


def encode_heartbeat(node: int, heartbeat: Heartbeat, firmware: Firmware) -> Frame:
    error = _u32(heartbeat.axis_error, "axis error")
    if firmware is Firmware.V0_5:
        payload = struct.pack("<II", error, _u32(heartbeat.axis_state, "axis state"))
    else:
        for value, what in ((heartbeat.axis_state, "axis state"), (heartbeat.procedure_result, "procedure result")):
            if not (isinstance(value, int) and 0 <= value <= 0xFF):
                raise ValueError(f"{what} must be a u8 on firmware 0.6, got {value!r}")
        payload = _pad(
            struct.pack(
                "<IBBB", error, heartbeat.axis_state, heartbeat.procedure_result, int(heartbeat.trajectory_done)
            )
        )
    return Frame(arbitration_id(node, Cmd.HEARTBEAT), payload)


def encode_encoder_estimates(node: int, pos_turns: float, vel_turns_s: float) -> Frame:
    return Frame(
        arbitration_id(node, Cmd.GET_ENCODER_ESTIMATES), struct.pack("<ff", float(pos_turns), float(vel_turns_s))
    )


def encode_vbus_voltage(node: int, volts: float, firmware: Firmware, current_a: float = 0.0) -> Frame:
    if firmware is Firmware.V0_5:
        payload = _pad(struct.pack("<f", float(volts)))
    else:
        payload = struct.pack("<ff", float(volts), float(current_a))
    return Frame(arbitration_id(node, Cmd.GET_VBUS_VOLTAGE), payload)


def encode_error_reply(node: int, reply: ErrorReply, firmware: Firmware) -> Frame:
    if firmware is Firmware.V0_5:
        payload = _pad(struct.pack("<I", _u32(reply.active_errors, "motor error")))
    else:
        reason = 0 if reply.disarm_reason is None else reply.disarm_reason
        payload = struct.pack("<II", _u32(reply.active_errors, "active errors"), _u32(reason, "disarm reason"))
    return Frame(arbitration_id(node, Cmd.GET_ERROR), payload)


# -- decoders ---------------------------------------------------------------------------
def _need(data: bytes, size: int, what: str) -> bytes:
    data = bytes(data)
    if len(data) < size:
        raise DriverProtocolError(
            f"CANSimple {what}: {len(data)} data bytes, expected at least {size} ({data.hex(' ') or 'empty'})"
        )
    return data


def decode_heartbeat(data: bytes, firmware: Firmware) -> Heartbeat:
    if firmware is Firmware.V0_5:
        error, state = struct.unpack_from("<II", _need(data, 8, "Heartbeat (0.5)"))
        return Heartbeat(error, state)
    error, state, result, done = struct.unpack_from("<IBBB", _need(data, 7, "Heartbeat (0.6)"))
    return Heartbeat(error, state, result, bool(done & 0x01))


def decode_encoder_estimates(data: bytes) -> EncoderEstimates:
    pos, vel = struct.unpack_from("<ff", _need(data, 8, "Get_Encoder_Estimates"))
    return EncoderEstimates(pos, vel)


def decode_vbus_voltage(data: bytes, firmware: Firmware) -> VbusVoltage:
    if firmware is Firmware.V0_5:
        (volts,) = struct.unpack_from("<f", _need(data, 4, "Get_Vbus_Voltage (0.5)"))
        return VbusVoltage(volts)
    volts, current = struct.unpack_from("<ff", _need(data, 8, "Get_Vbus_Voltage (0.6)"))
    return VbusVoltage(volts, current)


def decode_error_reply(data: bytes, firmware: Firmware) -> ErrorReply:
    if firmware is Firmware.V0_5:
        (motor_error,) = struct.unpack_from("<I", _need(data, 4, "Get_Error (0.5)"))
        return ErrorReply(motor_error)
    active, reason = struct.unpack_from("<II", _need(data, 8, "Get_Error (0.6)"))
    return ErrorReply(active, reason)


def decode_set_axis_state(data: bytes) -> int:
    (state,) = struct.unpack_from("<I", _need(data, 4, "Set_Axis_State"))
    return int(state)


def decode_set_controller_mode(data: bytes) -> tuple[int, int]:
    control, input_mode = struct.unpack_from("<II", _need(data, 8, "Set_Controller_Mode"))
    return control, input_mode


def decode_set_input_vel(data: bytes) -> tuple[float, float]:
    vel, torque = struct.unpack_from("<ff", _need(data, 8, "Set_Input_Vel"))
    return vel, torque
