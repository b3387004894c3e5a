"""The CANSimple codec, checked with bytes and against ODrive's own DBC (cantools)."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import DriverProtocolError
from drivers.protocols import cansimple as cs

DBC_PATH = Path(__file__).resolve().parents[1] / "sim_fixtures" / "protocols" / "odrive-cansimple.dbc"
V05, V06 = cs.Firmware.V0_5, cs.Firmware.V0_6

finite_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 0xFFFFFFFF)
nodes = st.integers(0, cs.MAX_NODE)


@pytest.fixture(scope="module")
def dbc() -> cantools.database.can.Database:
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    return db


def dbc_decode(db: cantools.database.can.Database, frame: cs.Frame) -> tuple[str, dict[str, Any]]:
    """Decode with the DBC, which defines node 0 only: mask the id to the command."""
    message = db.get_message_by_frame_id(frame.arbitration_id & 0x1F)
    signals = message.decode(frame.data, decode_choices=False, scaling=False)
    assert isinstance(signals, dict)  # not multiplexed: the signals by name
    return message.name, signals


def test_readme_example_set_input_vel_node_1() -> None:
    frame = cs.encode_set_input_vel(1, -2.5, 0.25)
    assert frame.arbitration_id == 0x02D
    assert frame.data == bytes.fromhex("00 00 20 c0 00 00 80 3e")
    assert not frame.rtr
    assert (frame.node, frame.cmd) == (1, cs.Cmd.SET_INPUT_VEL)


def test_readme_example_decodes_with_dbc(dbc: cantools.database.can.Database) -> None:
    name, signals = dbc_decode(dbc, cs.encode_set_input_vel(1, -2.5, 0.25))
    assert name == "Set_Input_Vel"
    assert signals == {"Input_Vel": -2.5, "Input_Torque_FF": 0.25}


def test_arbitration_id_layout_and_range() -> None:
    assert cs.arbitration_id(0, cs.Cmd.HEARTBEAT) == 0x001
    assert cs.arbitration_id(63, 31) == 0x7FF
    assert cs.split_id(0x7E9) == (63, 9)
    with pytest.raises(ValueError, match="node id must be 0..63, got 64"):
        cs.arbitration_id(64, 1)
    with pytest.raises(ValueError, match="command id must be 0..31, got 32"):
        cs.arbitration_id(1, 32)
    with pytest.raises(DriverProtocolError, match="0x800 is not an 11-bit id"):
        cs.split_id(0x800)


@given(node=nodes, vel=finite_f32, torque=finite_f32)
def test_set_input_vel_decodes_with_dbc(
    dbc: cantools.database.can.Database, node: int, vel: float, torque: float
) -> None:
    frame = cs.encode_set_input_vel(node, vel, torque)
    assert frame.node == node and len(frame.data) == 8
    name, signals = dbc_decode(dbc, frame)
    assert name == "Set_Input_Vel"
    assert signals == {"Input_Vel": vel, "Input_Torque_FF": torque}
    assert cs.decode_set_input_vel(frame.data) == (vel, torque)


@given(node=nodes, state=st.sampled_from(list(cs.AxisState)))
def test_set_axis_state_decodes_with_dbc(dbc: cantools.database.can.Database, node: int, state: cs.AxisState) -> None:
    frame = cs.encode_set_axis_state(node, state)
    assert frame.arbitration_id == node << 5 | 0x007 and len(frame.data) == 8
    assert dbc_decode(dbc, frame) == ("Set_Axis_State", {"Axis_Requested_State": int(state)})
    assert cs.decode_set_axis_state(frame.data) == state


@given(node=nodes, control=st.sampled_from(list(cs.ControlMode)), input_mode=st.sampled_from(list(cs.InputMode)))
def test_set_controller_mode_decodes_with_dbc(
    dbc: cantools.database.can.Database, node: int, control: cs.ControlMode, input_mode: cs.InputMode
) -> None:
    frame = cs.encode_set_controller_mode(node, control, input_mode)
    assert dbc_decode(dbc, frame) == (
        "Set_Controller_Mode", {"Control_Mode": int(control), "Input_Mode": int(input_mode)}
    )
    assert cs.decode_set_controller_mode(frame.data) == (control, input_mode)


@pytest.mark.parametrize(
    ("encode", "name"),
    [
        (cs.encode_get_vbus_voltage, "Get_Vbus_Voltage"),
        (cs.encode_get_encoder_estimates, "Get_Encoder_Estimates"),
        (cs.encode_get_error, "Get_Motor_Error"),  # 0x003 is named for 0.5.x in the DBC
    ],
)
def test_requests_are_remote_frames_with_the_dbc_id(
    dbc: cantools.database.can.Database, encode: Callable[[int], cs.Frame], name: str
) -> None:
    frame = encode(7)
    assert frame.rtr and frame.data == b"" and frame.length == 8
    assert frame.node == 7
    assert dbc.get_message_by_frame_id(frame.cmd).name == name


def test_estop_and_clear_errors_layouts(dbc: cantools.database.can.Database) -> None:
    # Not in ODrive's DBC (checked here so the exception stays deliberate).
    dbc_ids = {m.frame_id for m in dbc.messages}
    assert cs.Cmd.ESTOP not in dbc_ids and cs.Cmd.CLEAR_ERRORS not in dbc_ids
    assert cs.encode_estop(3) == cs.Frame(0x062, b"")
    assert cs.encode_clear_errors(3, V05) == cs.Frame(0x078, b"")
    assert cs.encode_clear_errors(3, V06) == cs.Frame(0x078, bytes(8))


@given(error=u32, state=u32)
def test_heartbeat_0_5_matches_dbc(dbc: cantools.database.can.Database, error: int, state: int) -> None:
    data = dbc.get_message_by_name("Heartbeat").encode({"Axis_Error": error, "Axis_State": state})
    assert cs.decode_heartbeat(data, V05) == cs.Heartbeat(error, state)
    assert cs.encode_heartbeat(0, cs.Heartbeat(error, state), V05).data == data


def test_heartbeat_0_6_layout() -> None:
    data = bytes.fromhex("00 00 00 01 08 02 01 00")  # WATCHDOG_TIMER_EXPIRED, CLOSED_LOOP, result 2, done
    hb = cs.decode_heartbeat(data, V06)
    assert hb == cs.Heartbeat(0x01000000, cs.AxisState.CLOSED_LOOP_CONTROL, 2, True)
    assert cs.encode_heartbeat(5, hb, V06) == cs.Frame(0x0A1, data)
    # the same bytes under the 0.5 layout read Axis_State as a u32
    assert cs.decode_heartbeat(data, V05).axis_state == 0x00010208


def test_heartbeat_0_6_rejects_a_u32_state() -> None:
    with pytest.raises(ValueError, match="axis state must be a u8"):
        cs.encode_heartbeat(0, cs.Heartbeat(0, 256), V06)


@given(pos=finite_f32, vel=finite_f32)
def test_encoder_estimates_match_dbc(dbc: cantools.database.can.Database, pos: float, vel: float) -> None:
    frame = cs.encode_encoder_estimates(2, pos, vel)
    assert frame.arbitration_id == 0x049
    assert dbc_decode(dbc, frame) == ("Get_Encoder_Estimates", {"Pos_Estimate": pos, "Vel_Estimate": vel})
    assert cs.decode_encoder_estimates(frame.data) == cs.EncoderEstimates(pos, vel)


def test_vbus_voltage_layouts(dbc: cantools.database.can.Database) -> None:
    frame = cs.encode_vbus_voltage(1, 47.5, V05)
    assert dbc_decode(dbc, frame) == ("Get_Vbus_Voltage", {"Vbus_Voltage": 47.5})
    assert cs.decode_vbus_voltage(frame.data, V05) == cs.VbusVoltage(47.5)
    frame6 = cs.encode_vbus_voltage(1, 47.5, V06, current_a=-1.25)
    assert frame6.data == struct.pack("<ff", 47.5, -1.25)
    assert cs.decode_vbus_voltage(frame6.data, V06) == cs.VbusVoltage(47.5, -1.25)


def test_error_reply_layouts(dbc: cantools.database.can.Database) -> None:
    frame5 = cs.encode_error_reply(0, cs.ErrorReply(0x41), V05)
    assert dbc_decode(dbc, frame5) == ("Get_Motor_Error", {"Motor_Error": 0x41})
    assert cs.decode_error_reply(frame5.data, V05) == cs.ErrorReply(0x41, None)
    frame6 = cs.encode_error_reply(0, cs.ErrorReply(0x02000000, 0x02000000), V06)
    assert frame6.data == bytes.fromhex("00 00 00 02 00 00 00 02")
    assert cs.decode_error_reply(frame6.data, V06) == cs.ErrorReply(0x02000000, 0x02000000)


@pytest.mark.parametrize(
    ("decode", "data", "what"),
    [
        (
            lambda d: cs.decode_heartbeat(d, V06), b"\x00\x00\x00",
            r"Heartbeat \(0.6\): 3 data bytes, expected at least 7 \(00 00 00\)"
        ),
        (lambda d: cs.decode_heartbeat(d, V05), bytes(7), r"Heartbeat \(0.5\): 7 data bytes, expected at least 8"),
        (cs.decode_encoder_estimates, bytes(4), "Get_Encoder_Estimates: 4 data bytes"),
        (lambda d: cs.decode_vbus_voltage(d, V06), bytes(4), r"Get_Vbus_Voltage \(0.6\): 4 data bytes"),
        (lambda d: cs.decode_vbus_voltage(d, V05), b"", r"Get_Vbus_Voltage \(0.5\): 0 data bytes.*\(empty\)"),
        (lambda d: cs.decode_error_reply(d, V06), bytes(4), r"Get_Error \(0.6\): 4 data bytes"),
        (lambda d: cs.decode_error_reply(d, V05), bytes(2), r"Get_Error \(0.5\): 2 data bytes"),
        (cs.decode_set_axis_state, bytes(3), "Set_Axis_State: 3 data bytes"),
        (cs.decode_set_controller_mode, bytes(4), "Set_Controller_Mode: 4 data bytes"),
        (cs.decode_set_input_vel, bytes(7), "Set_Input_Vel: 7 data bytes"),
    ],
)
def test_short_payloads_are_rejected(decode: Callable[[bytes], object], data: bytes, what: str) -> None:
    with pytest.raises(DriverProtocolError, match=what):
        decode(data)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_setpoints_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="velocity must be finite"):
        cs.encode_set_input_vel(0, bad)
    with pytest.raises(ValueError, match="torque feed-forward must be finite"):
        cs.encode_set_input_vel(0, 0.0, bad)


def test_u32_fields_are_range_checked() -> None:
    with pytest.raises(ValueError, match="axis state must be a u32"):
        cs.encode_set_axis_state(0, -1)
    with pytest.raises(ValueError, match="control mode must be a u32"):
        cs.encode_set_controller_mode(0, 1 << 32, 1)


def test_watchdog_and_estop_bits_per_firmware() -> None:
    assert cs.watchdog_bit(V05) == 0x800
    assert cs.watchdog_bit(V06) == 0x1000000
    assert cs.estop_bit(V06) == 0x2000000
    assert cs.estop_bit(V05) == 0x4000
    with pytest.raises(KeyError, match="firmware 0.5 has no axis error 'SPINOUT_DETECTED'"):
        cs.axis_error_bit("SPINOUT_DETECTED", V05)


def test_axis_error_names() -> None:
    assert cs.axis_error_names(0, V06) == []
    assert cs.axis_error_names(0x03000200, V06) == ["DC_BUS_UNDER_VOLTAGE", "WATCHDOG_TIMER_EXPIRED", "ESTOP_REQUESTED"]
    assert cs.axis_error_names(0x800 | 0x4000, V05) == ["WATCHDOG_TIMER_EXPIRED", "ESTOP_REQUESTED"]
    # a bit the firmware does not name is shown as hex, never dropped
    assert cs.axis_error_names(0x80000000 | 0x1, V06) == ["INITIALIZING", "0x80000000"]


def test_state_names() -> None:
    assert cs.state_name(8) == "CLOSED_LOOP_CONTROL"
    assert cs.state_name(99) == "STATE_99"
