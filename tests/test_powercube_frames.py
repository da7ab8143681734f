"""Byte-exact M5 frames, written from the protocol's documentation (SPEC §7.2 and
Schunk's libm5api: ProtocolCommands.h for the ids, ProtocolDevice.cpp for the layouts),
not from the codec: every expected frame below is a literal, so a layout error shared by
the codec and the emulator (both use optiguide.powercube.protocol) fails here.

Floats are little-endian IEEE-754: 0.5 = 0x3F000000 -> 00 00 00 3F, 1.0 -> 00 00 80 3F,
0.25 -> 00 00 80 3E, -1.5 = 0xBFC00000 -> 00 00 C0 BF.
"""

import pytest

from optiguide.powercube import protocol as m5

MODULE = 3  # host -> module 0x0E3 (set) / 0x0C3 (get), module -> host 0x0A3


def frame(identifier: int, hex_bytes: str) -> m5.Frame:
    return m5.Frame(identifier, bytes.fromhex(hex_bytes))


# (message, module id, the frame on the wire): host -> module requests.
REQUESTS = [
    # writeCommand: MSGID_SET + id, one byte, the command id.
    (m5.Reset(), MODULE, frame(0x0E3, "00")),
    (m5.Home(), MODULE, frame(0x0E3, "01")),
    (m5.Halt(), MODULE, frame(0x0E3, "02")),
    # writeAll: MSGID_ALL (0x100), two bytes [command, parameter = 0].
    (m5.Watchdog(), None, frame(0x100, "07 00")),
    (m5.StartMove(), None, frame(0x100, "0F 00")),
    # writeFloat: [SETPARAM 0x08, parameter id, f32]; FMAXVEL 0x48, FMAXACC 0x4A.
    (m5.SetParameter(m5.Parameter(0x48), 1.0), MODULE, frame(0x0E3, "08 48 00 00 80 3F")),
    (m5.SetParameter(m5.Parameter(0x4A), 0.25), MODULE, frame(0x0E3, "08 4A 00 00 80 3E")),
    # readFloat / readLong: MSGID_GET + id, [GETPARAM 0x0A, parameter id].
    (m5.GetParameter(m5.Parameter(0x27)), MODULE, frame(0x0C3, "0A 27")),
    (m5.GetParameter(m5.Parameter(0x3C)), MODULE, frame(0x0C3, "0A 3C")),
    # SETMOVE 0x0B: FRAMP 0x04 and FRAMP_EXT 0x0E [0x0B, motion, f32] (DLC 6).
    (m5.SetMotion(m5.Motion(0x04), 0.5), MODULE, frame(0x0E3, "0B 04 00 00 00 3F")),
    (m5.SetMotion(m5.Motion(0x0E), 0.5), MODULE, frame(0x0E3, "0B 0E 00 00 00 3F")),
    (m5.SetMotion(m5.Motion(0x0E), -1.5), MODULE, frame(0x0E3, "0B 0E 00 00 C0 BF")),
    # writeFloatShort: FSTEP_EXT 0x10 [0x0B, 0x10, f32 target, u16 step time in ms].
    (m5.SetMotion(m5.Motion(0x10), 0.5, 300), MODULE, frame(0x0E3, "0B 10 00 00 00 3F 2C 01")),
    # FVEL_EXT 0x11 [0x0B, 0x11, f32 velocity].
    (m5.SetMotion(m5.Motion(0x11), -1.5), MODULE, frame(0x0E3, "0B 11 00 00 C0 BF")),
]

# (frame on the wire, module id, the message it must decode to): module -> host replies.
REPLIES = [
    # The echo of a command: MSGID_ACK + id, byte 0 the command (all libm5api checks).
    (frame(0x0A3, "00"), MODULE, m5.CommandReply(m5.Command(0x00))),
    (frame(0x0A3, "01"), MODULE, m5.CommandReply(m5.Command(0x01))),
    (frame(0x0A3, "02"), MODULE, m5.CommandReply(m5.Command(0x02))),
    # GETPARAM replies: [0x0A, parameter id, 4 data bytes]. ACT_STATE is a u32:
    # HOME_OK 0x2 | RAMP_END 0x8000 = 0x00008002 -> 02 80 00 00.
    (frame(0x0A3, "0A 27 02 80 00 00"), MODULE, m5.ParameterReply(m5.Command(0x0A), m5.Parameter(0x27), 0x8002)),
    (frame(0x0A3, "0A 3C 00 00 80 3E"), MODULE, m5.ParameterReply(m5.Command(0x0A), m5.Parameter(0x3C), 0.25)),
    # SETPARAM's echo. libm5api (writeFloat) reads only [0x08, parameter id]; that the
    # module repeats the value in bytes 2-5 is this project's assumption (the emulator
    # does), so both forms are read.
    (frame(0x0A3, "08 48 00 00 80 3F"), MODULE, m5.ParameterReply(m5.Command(0x08), m5.Parameter(0x48), 1.0)),
    # FRAMP_EXT's reply (DLC 8): [0x0B, 0x0E, f32 actual position, short state, DIO];
    # short state MOTION 0x10 | RAMP_END 0x20 = 0x30.
    (frame(0x0A3, "0B 0E 00 00 80 3E 30 00"), MODULE, m5.MotionReply(m5.Motion(0x0E), 0.25, 0x30, 0)),
    (frame(0x0A3, "0B 0E 00 00 C0 BF 01 05"), MODULE, m5.MotionReply(m5.Motion(0x0E), -1.5, 0x01, 0x05)),
]


@pytest.mark.parametrize("message, module, expected", REQUESTS, ids=[f"{r[2].arbitration_id:#05x} "
                                                                      f"{r[2].data.hex(' ')}" for r in REQUESTS])
def test_requests_are_encoded_byte_exact(message, module, expected):
    assert m5.encode(message, module) == expected


@pytest.mark.parametrize("message, module, wire", REQUESTS, ids=[f"{r[2].arbitration_id:#05x} "
                                                                  f"{r[2].data.hex(' ')}" for r in REQUESTS])
def test_documented_requests_decode(message, module, wire):
    """What the emulator reads: the documented frame decodes to the message."""
    assert m5.decode(wire) == (module, message)


@pytest.mark.parametrize("wire, module, expected", REPLIES, ids=[f"{r[0].arbitration_id:#05x} "
                                                                  f"{r[0].data.hex(' ')}" for r in REPLIES])
def test_documented_replies_decode(wire, module, expected):
    assert m5.decode(wire) == (module, expected)


@pytest.mark.parametrize("wire, module, message", REPLIES, ids=[f"{r[0].arbitration_id:#05x} "
                                                                 f"{r[0].data.hex(' ')}" for r in REPLIES])
def test_replies_are_encoded_byte_exact(wire, module, message):
    """What the emulator sends."""
    assert m5.encode(message, module) == wire


def test_broadcasts_of_one_byte_are_read_too():
    """libm5api sends its broadcasts with two bytes; a one-byte frame of another host
    carries the same command."""
    assert m5.decode(frame(0x100, "07")) == (None, m5.Watchdog())
    assert m5.decode(frame(0x100, "0F")) == (None, m5.StartMove())


def test_command_echo_with_more_bytes_is_still_the_echo():
    """libm5api checks only byte 0 of the echo of RESET / HOME / HALT (writeCommand), so
    a module that pads it is answering."""
    assert m5.decode(frame(0x0A3, "02 00")) == (MODULE, m5.CommandReply(m5.Command(0x02)))


def test_a_set_parameter_echo_without_the_value_is_read():
    """The part of the echo libm5api checks, [0x08, parameter id], is enough."""
    assert m5.decode(frame(0x0A3, "08 48")) == (MODULE, m5.ParameterReply(m5.Command(0x08), m5.Parameter(0x48), None))
    with pytest.raises(m5.MalformedFrame):
        m5.decode(frame(0x0A3, "0A 48"))  # a GETPARAM reply must carry its value
