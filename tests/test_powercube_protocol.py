"""The PowerCube M5 protocol codec and the CAN bus-time calculator (SPEC §7.2)."""

import math
import struct

import pytest

from optiguide.powercube.protocol import (
    Command,
    CommandReply,
    Frame,
    GetParameter,
    Halt,
    Home,
    MalformedFrame,
    Motion,
    MotionReply,
    Parameter,
    ParameterReply,
    Reset,
    SetMotion,
    SetParameter,
    StartMove,
    Watchdog,
    decode,
    encode,
    frame_bits,
    frame_time,
    state_flags,
)
from optiguide.powercube.state import ModuleState


def test_framp_ext_example_of_spec_is_byte_exact():
    frame = encode(SetMotion(Motion.FRAMP_EXT, 0.5), module_id=3)
    assert frame.arbitration_id == 0x0E3
    assert frame.data == bytes.fromhex("0B 0E 00 00 00 3F")


def test_identifiers_and_payloads():
    assert encode(GetParameter(Parameter.ACT_STATE), 7) == Frame(0x0C7, bytes([0x0A, 0x27]))
    assert encode(Halt(), 31) == Frame(0x0FF, bytes([0x02]))
    assert encode(Watchdog()) == Frame(0x100, bytes([0x07, 0x00]))  # libm5api writeAll
    assert encode(StartMove()) == Frame(0x100, bytes([0x0F, 0x00]))
    step = encode(SetMotion(Motion.FSTEP, -1.25, step_time_ms=300), 2)
    assert step == Frame(0x0E2, bytes([0x0B, 0x06]) + struct.pack("<f", -1.25) + struct.pack("<H", 300))
    reply = encode(MotionReply(Motion.FRAMP_EXT, 0.25, 0x20, 0), 3)
    assert reply.arbitration_id == 0x0A3 and len(reply.data) == 8


@pytest.mark.parametrize(
    "message, module",
    [
        (Reset(), 1), (Home(), 2), (Halt(), 3), (Watchdog(), None), (StartMove(), None),
        (SetParameter(Parameter.FMAXVEL, 0.75), 4), (SetParameter(Parameter.CONFIG, 0x1234), 5),
        (GetParameter(Parameter.FPOS), 6),
        (ParameterReply(Command.GET_PARAM, Parameter.FPOS, -0.5), 7),
        (ParameterReply(Command.GET_PARAM, Parameter.ACT_STATE, 0x8802), 8),
        (ParameterReply(Command.SET_PARAM, Parameter.FRAMP_ACC, 2.0), 9),
        *((SetMotion(motion, 0.125, 40 if motion.has_step_time else None), 10) for motion in Motion),
        *((MotionReply(motion, -0.375, 0x31, 0x05), 11) for motion in Motion if motion.acknowledged),
        (CommandReply(Command.HALT), 12), (CommandReply(Command.HOME), 13),
    ],
)
def test_round_trip(message, module):
    frame = encode(message, module)
    decoded_module, decoded = decode(frame)
    assert decoded_module == module
    assert decoded == message, f"{message} -> {frame} -> {decoded}"


@pytest.mark.parametrize(
    "frame, reason",
    [
        (Frame(0x0E3, b""), "empty"),
        (Frame(0x123, bytes([0x0B])), "not a PowerCube identifier"),
        (Frame(0x0E0, bytes([0x02])), "not a PowerCube identifier"),  # module 0
        (Frame(0x0E3, bytes([0x55])), "unknown command"),
        (Frame(0x0E3, bytes.fromhex("0B 0E 00 00")), "length"),  # truncated float
        (Frame(0x0E3, bytes.fromhex("0B 77 00 00 00 3F")), "not a valid Motion"),  # unknown motion
        (Frame(0x0A3, bytes.fromhex("0B 04 00 00 00 3F 00 00")), "length or command"),  # reply to non-EXT
        (Frame(0x0C3, bytes([0x0A, 0x99])), "153"),  # unknown parameter
        (Frame(0x100, bytes([0x02])), "broadcast"),
    ],
)
def test_malformed_frames_are_refused_with_a_reason(frame, reason):
    with pytest.raises(MalformedFrame, match=reason):
        decode(frame)


def test_bad_messages_are_refused():
    with pytest.raises(ValueError, match="1..31"):
        encode(Halt(), 32)
    with pytest.raises(ValueError, match="finite"):
        encode(SetMotion(Motion.FRAMP, math.nan), 1)
    with pytest.raises(ValueError, match="step time"):
        encode(SetMotion(Motion.FSTEP, 0.1), 1)
    with pytest.raises(ValueError, match="u32"):
        encode(SetParameter(Parameter.ACT_STATE, -1), 1)
    with pytest.raises(ValueError, match="8 bytes"):
        Frame(0x0E1, bytes(9))


def test_state_word_flags():
    flags = state_flags(0x8802)
    assert ModuleState.HOME_OK in flags and ModuleState.MOTION in flags and ModuleState.RAMP_END in flags
    assert ModuleState.ERROR not in flags


def test_bus_time_of_standard_frames():
    # 47 + 8n bits, plus worst-case stuffing of the 34 + 8n bits from SOF to CRC.
    assert frame_bits(8) == 135 and frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(0) == 55
    assert frame_time(8, 1_000_000) == pytest.approx(135e-6)
    assert frame_time(6, 250_000) == pytest.approx(115 / 250_000)
    # SPEC §7.2: seven request/reply pairs do not fit into 1 ms at 1 Mbit/s.
    pair = frame_time(6, 1_000_000) + frame_time(8, 1_000_000)
    assert 7 * pair > 1e-3
    with pytest.raises(ValueError, match="bit rate"):
        frame_time(8, 100_000)
