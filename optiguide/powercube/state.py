"""PowerCube module state words (ACT_STATE, parameter 0x27; SPEC §7.2) and the layout
of the robot block's ``status`` output, shared by the simulated and the CAN robot."""

from __future__ import annotations

from enum import IntFlag

import numpy as np


class ModuleState(IntFlag):
    """Bits of the full 32-bit module state (libm5api's STATEID_MOD_*)."""

    ERROR = 0x1
    HOME_OK = 0x2
    HALTED = 0x4
    POWERFAULT = 0x8
    TOW_ERROR = 0x10
    COMM_ERROR = 0x20
    BRAKEACTIVE = 0x200
    CURLIMIT = 0x400
    MOTION = 0x800
    RAMP_ACC = 0x1000
    RAMP_STEADY = 0x2000
    RAMP_DEC = 0x4000
    RAMP_END = 0x8000
    BEYOND_HARD = 0x2000000
    BEYOND_SOFT = 0x4000000


def flag_names(flags: ModuleState) -> str:
    """The set bits of a state word by name, e.g. ``HOME_OK|HALTED`` ("0": none)."""
    names = [flag.name for flag in ModuleState if flag & flags]
    return "|".join(names) if names else "0"


def module_state_word(moving: bool, ramp_end: bool, homed: bool = True, error: bool = False,
                      halted: bool = False) -> float:
    """A state word as the float the ``status`` port carries (exact below 2^24)."""
    word = ModuleState(0)
    if homed:
        word |= ModuleState.HOME_OK
    if moving:
        word |= ModuleState.MOTION
    if ramp_end:
        word |= ModuleState.RAMP_END
    if error:
        word |= ModuleState.ERROR
    if halted:
        word |= ModuleState.HALTED
    return float(int(word))


def module_state_words(moving, ramp_end, halted: bool = False):
    """:func:`module_state_word` (homed, no error) for many modules at once: ``moving``
    and ``ramp_end`` boolean arrays; the words as floats (the bits are distinct, so
    their sum is their OR)."""
    return (float(ModuleState.HOME_OK) + np.where(moving, float(ModuleState.MOTION), 0.0)
            + np.where(ramp_end, float(ModuleState.RAMP_END), 0.0) + (float(ModuleState.HALTED) if halted else 0.0))


# The ``status`` output of a robot block with n modules: n state words, then the
# block's fault flag and its halted flag (0.0 or 1.0).
def status_size(num_modules: int) -> int:
    return num_modules + 2


def status_fault_index(num_modules: int) -> int:
    return num_modules


def status_halted_index(num_modules: int) -> int:
    return num_modules + 1
