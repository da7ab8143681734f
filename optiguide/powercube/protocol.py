"""The PowerCube "M5" CAN protocol (SPEC §7.2): typed messages, their 11-bit frames, and
the time a frame occupies the bus. Pure Python; no CAN library needed here.

Identifiers: host -> module set/command/motion ``0x0E0 + id``, host -> module get
``0x0C0 + id``, module -> host reply ``0x0A0 + id``, broadcast ``0x100``; module ids
1..31. Values are little-endian IEEE-754 float32 (rad, rad/s, rad/s^2), u32 for the
state word, u16 [ms] for step times.

Example (SPEC §7.2): a FRAMP_EXT request to module 3 with 0.5 rad is
``0x0E3: 0B 0E 00 00 00 3F``. Where SPEC §7.2 gives no layout, Schunk's libm5api
(ProtocolDevice.cpp) does: broadcasts are ``[command, 0]`` (writeAll), and of the echo of
RESET / HOME / HALT only byte 0 is read (writeCommand). tests/test_powercube_frames.py
checks every message type against literal frames.

The scheduler, the python-can interface and the module emulator build on this module
(``scheduler.py``, ``driver.py``, ``emulator.py``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from optiguide.errors import ProtocolError
from optiguide.powercube.state import ModuleState

SET_BASE = 0x0E0
GET_BASE = 0x0C0
REPLY_BASE = 0x0A0
BROADCAST_ID = 0x100
MODULE_IDS = range(1, 32)


class Command(IntEnum):
    """Byte 0 of a frame."""

    RESET = 0x00
    HOME = 0x01
    HALT = 0x02
    WATCHDOG = 0x07
    SET_PARAM = 0x08
    GET_PARAM = 0x0A
    SET_MOVE = 0x0B
    START_MOVE = 0x0F


class Motion(IntEnum):
    """Byte 1 of SET_MOVE: motion modes, plain and acknowledged ("EXT")."""

    FRAMP = 0x04
    FSTEP = 0x06
    FVEL = 0x07
    FCUR = 0x08
    FRAMP_EXT = 0x0E
    FSTEP_EXT = 0x10
    FVEL_EXT = 0x11
    FCUR_EXT = 0x12

    @property
    def acknowledged(self) -> bool:
        return self in _ACKNOWLEDGED

    @property
    def has_step_time(self) -> bool:
        return self in (Motion.FSTEP, Motion.FSTEP_EXT)


_ACKNOWLEDGED = {Motion.FRAMP_EXT, Motion.FSTEP_EXT, Motion.FVEL_EXT, Motion.FCUR_EXT}


class Parameter(IntEnum):
    """Parameter ids of GET_PARAM / SET_PARAM (SPEC §7.2)."""

    CONFIG = 0x39
    ACT_STATE = 0x27
    FPOS = 0x3C
    MAXDELTAPOS = 0x40
    FVEL = 0x41
    FMINPOS = 0x45
    FMAXPOS = 0x46
    FMAXVEL = 0x48
    FMAXACC = 0x4A
    FRAMP_VEL = 0x4F
    FRAMP_ACC = 0x50

    @property
    def is_integer(self) -> bool:
        return self in (Parameter.ACT_STATE, Parameter.CONFIG)


class ShortState(IntEnum):
    """Bits of the short state byte in motion replies."""

    NOT_OK = 0x01
    SWR = 0x02
    SW1 = 0x04
    SW2 = 0x08
    MOTION = 0x10
    RAMP_END = 0x20
    IN_PROGRESS = 0x40
    FULL_BUFFER = 0x80


# -- messages -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Reset:
    """Clear a module's error state."""


@dataclass(frozen=True)
class Home:
    """Start the homing run."""


@dataclass(frozen=True)
class Halt:
    """Stop now and hold (until RESET)."""


@dataclass(frozen=True)
class Watchdog:
    """Broadcast keep-alive."""


@dataclass(frozen=True)
class StartMove:
    """Broadcast: start the moves set before (synchronised start)."""


@dataclass(frozen=True)
class SetParameter:
    parameter: Parameter
    value: float | int


@dataclass(frozen=True)
class GetParameter:
    parameter: Parameter


@dataclass(frozen=True)
class ParameterReply:
    """A module's answer to GET_PARAM (and its echo of SET_PARAM; ``value`` None where
    the echo carries only [command, parameter])."""

    command: Command
    parameter: Parameter
    value: float | int | None


@dataclass(frozen=True)
class SetMotion:
    """SET_MOVE: a target (rad, rad/s or A, by mode), and the step time for FSTEP [ms]."""

    motion: Motion
    value: float
    step_time_ms: int | None = None


@dataclass(frozen=True)
class MotionReply:
    """The acknowledge of an EXT motion: actual position [rad], short state, DIO byte."""

    motion: Motion
    position: float
    short_state: int
    dio: int = 0


@dataclass(frozen=True)
class CommandReply:
    """A module's echo of RESET / HOME / HALT."""

    command: Command


Message = (Reset | Home | Halt | Watchdog | StartMove | SetParameter | GetParameter
           | ParameterReply | SetMotion | MotionReply | CommandReply)
_COMMANDS = {Reset: Command.RESET, Home: Command.HOME, Halt: Command.HALT}


@dataclass(frozen=True)
class Frame:
    """One standard CAN data frame."""

    arbitration_id: int
    data: bytes

    def __post_init__(self):
        if not 0 <= self.arbitration_id <= 0x7FF:
            raise ValueError(f"not an 11-bit identifier: {self.arbitration_id:#x}")
        if len(self.data) > 8:
            raise ValueError(f"a CAN frame carries at most 8 bytes, got {len(self.data)}")


def _module(module_id: int) -> int:
    if module_id not in MODULE_IDS:
        raise ValueError(f"PowerCube module ids are 1..31, got {module_id}")
    return module_id


def _float32(value: float, what: str) -> bytes:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value}")
    return struct.pack("<f", value)


def encode(message: Message, module_id: int | None = None) -> Frame:
    """The frame that carries ``message`` (to or from ``module_id``; broadcasts take none)."""
    # Broadcasts as libm5api's writeAll sends them: [command, parameter = 0] (DLC 2).
    if isinstance(message, Watchdog):
        return Frame(BROADCAST_ID, bytes([Command.WATCHDOG, 0]))
    if isinstance(message, StartMove):
        return Frame(BROADCAST_ID, bytes([Command.START_MOVE, 0]))
    module = _module(module_id)
    if type(message) in _COMMANDS:
        return Frame(SET_BASE + module, bytes([_COMMANDS[type(message)]]))
    if isinstance(message, SetParameter):
        return Frame(SET_BASE + module, bytes([Command.SET_PARAM, message.parameter])
                     + _parameter_bytes(message.parameter, message.value))
    if isinstance(message, GetParameter):
        return Frame(GET_BASE + module, bytes([Command.GET_PARAM, message.parameter]))
    if isinstance(message, ParameterReply):
        return Frame(REPLY_BASE + module, bytes([message.command, message.parameter])
                     + _parameter_bytes(message.parameter, message.value))
    if isinstance(message, SetMotion):
        data = bytes([Command.SET_MOVE, message.motion]) + _float32(message.value, "motion value")
        if message.motion.has_step_time:
            if message.step_time_ms is None or not 0 <= message.step_time_ms <= 0xFFFF:
                raise ValueError(f"FSTEP needs a step time of 0..65535 ms, got {message.step_time_ms}")
            data += struct.pack("<H", message.step_time_ms)
        elif message.step_time_ms is not None:
            raise ValueError(f"{message.motion.name} takes no step time")
        return Frame(SET_BASE + module, data)
    if isinstance(message, MotionReply):
        if not (0 <= message.short_state <= 0xFF and 0 <= message.dio <= 0xFF):
            raise ValueError("short state and DIO are single bytes")
        return Frame(REPLY_BASE + module, bytes([Command.SET_MOVE, message.motion])
                     + _float32(message.position, "position") + bytes([message.short_state, message.dio]))
    if isinstance(message, CommandReply):
        return Frame(REPLY_BASE + module, bytes([message.command]))
    raise ValueError(f"cannot encode {message!r}")


def _parameter_bytes(parameter: Parameter, value) -> bytes:
    if parameter.is_integer:
        if int(value) != value or not 0 <= int(value) <= 0xFFFFFFFF:
            raise ValueError(f"{parameter.name} is a u32, got {value}")
        return struct.pack("<I", int(value))
    return _float32(value, parameter.name)


class MalformedFrame(ProtocolError):
    """A frame that does not parse as a PowerCube message (to be ignored and counted)."""


def decode(frame: Frame) -> tuple[int | None, Message]:
    """(module id, or None for a broadcast; message) of a frame. Raises MalformedFrame."""
    data, identifier = bytes(frame.data), frame.arbitration_id
    if not data:
        raise MalformedFrame(f"{identifier:#05x}: empty frame")
    if identifier == BROADCAST_ID:
        if data[0] == Command.WATCHDOG:
            return None, Watchdog()
        if data[0] == Command.START_MOVE:
            return None, StartMove()
        raise MalformedFrame(f"broadcast with unknown command {data[0]:#04x}")
    base, module = identifier & ~0x1F, identifier & 0x1F
    if base not in (SET_BASE, GET_BASE, REPLY_BASE) or module not in MODULE_IDS:
        raise MalformedFrame(f"{identifier:#05x} is not a PowerCube identifier")
    try:
        command = Command(data[0])
    except ValueError as error:
        raise MalformedFrame(f"{identifier:#05x}: unknown command {data[0]:#04x}") from error
    try:
        if base == GET_BASE:
            _expect(command == Command.GET_PARAM and len(data) == 2, frame)
            return module, GetParameter(Parameter(data[1]))
        if command in (Command.RESET, Command.HOME, Command.HALT):
            if base == REPLY_BASE:  # libm5api's writeCommand checks byte 0 only
                return module, CommandReply(command)
            _expect(len(data) == 1, frame)
            return module, {Command.RESET: Reset, Command.HOME: Home, Command.HALT: Halt}[command]()
        if command == Command.SET_PARAM and base == REPLY_BASE and 2 <= len(data) < 6:
            # libm5api's writeFloat reads only [command, parameter] of this echo: a module
            # may leave the value out (the driver then reads it back where it must know).
            return module, ParameterReply(command, Parameter(data[1]), None)
        if command in (Command.SET_PARAM, Command.GET_PARAM):
            _expect(len(data) == 6, frame)
            parameter = Parameter(data[1])
            value = (struct.unpack("<I", data[2:6])[0] if parameter.is_integer
                     else struct.unpack("<f", data[2:6])[0])
            if base == REPLY_BASE:
                return module, ParameterReply(command, parameter, value)
            _expect(command == Command.SET_PARAM, frame)
            return module, SetParameter(parameter, value)
        if command == Command.SET_MOVE:
            motion = Motion(data[1])
            value = struct.unpack("<f", data[2:6])[0] if len(data) >= 6 else None
            if base == REPLY_BASE:
                _expect(len(data) == 8 and motion.acknowledged, frame)
                return module, MotionReply(motion, value, data[6], data[7])
            if motion.has_step_time:
                _expect(len(data) == 8, frame)
                return module, SetMotion(motion, value, struct.unpack("<H", data[6:8])[0])
            _expect(len(data) == 6, frame)
            return module, SetMotion(motion, value)
    except (ValueError, struct.error) as error:
        if isinstance(error, MalformedFrame):
            raise
        raise MalformedFrame(f"{identifier:#05x} {data.hex(' ')}: {error}") from error
    raise MalformedFrame(f"{identifier:#05x} {data.hex(' ')}: command {command.name} not valid here")


def _expect(condition: bool, frame: Frame) -> None:
    if not condition:
        raise MalformedFrame(
            f"{frame.arbitration_id:#05x} {bytes(frame.data).hex(' ')}: unexpected length or command"
        )


def state_flags(word: int) -> ModuleState:
    """The ACT_STATE word as flags."""
    return ModuleState(word & sum(int(flag) for flag in ModuleState))


# -- bus time -----------------------------------------------------------------------------

BIT_RATES = (125_000, 250_000, 500_000, 1_000_000)


def frame_bits(data_length: int, worst_case_stuffing: bool = True) -> int:
    """Bits of a standard (11-bit) data frame with ``data_length`` bytes, including the
    3-bit interframe space: 47 + 8 n fixed bits, plus at most one stuff bit per 4 bits
    of the 34 + 8 n bits from SOF to the CRC (worst case)."""
    if not 0 <= data_length <= 8:
        raise ValueError(f"data length must be 0..8, got {data_length}")
    bits = 47 + 8 * data_length
    if worst_case_stuffing:
        bits += (34 + 8 * data_length - 1) // 4
    return bits


def frame_time(data_length: int, bit_rate: int, worst_case_stuffing: bool = True) -> float:
    """Seconds a frame occupies the bus at ``bit_rate`` (125k, 250k, 500k or 1M)."""
    if bit_rate not in BIT_RATES:
        raise ValueError(f"bit rate must be one of {BIT_RATES}, got {bit_rate}")
    return frame_bits(data_length, worst_case_stuffing) / bit_rate
