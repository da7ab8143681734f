"""Diode multiplexing (seed §3, §6.4; SPEC §5.2; issue 14 item 5): when each diode is
lit, which A/D samples count, and how much of the cell the station must record for the
camera. Pure Python; the one owner of the camera's timing.

Time multiplexing (the seed's, ``mode="time"``): the four diodes are lit one after
another for one slot each (20 ms), then a pause slot with all of them off (20 ms): a
100 ms camera cycle. The A/D samples both cameras every 1 ms. The settled-sample rule:
the samples of a slot before ``settling_time`` (4 ms) carry the previous diode's
afterglow and are skipped; a slot's value is the mean of the rest. A pose per cycle.

Colour multiplexing (``mode="colour"``, issue 14 item 5; the decisions are
:mod:`optiguide.camera.colour_camera`): all four diodes lit at
once on four wavelengths, except a dark interval of ``dark_duration`` (6 ms) at the
start of every cycle; the dark interval's samples after ``settling_time`` (the diodes'
afterglow) measure the background. A pose per A/D sample.

The station records the cell at the last ``record_samples`` A/D instants: a cycle and
one more sample (the camera reads a cycle just after the next cycle's first sample, and
the controllers' per-diode fits read the joints of the same samples).

One :class:`Multiplexing` is made per run (:func:`scenario_multiplexing`, called by
``control_diagram.make_camera_config``) and handed on: the camera's parameters hold it
(``StereoCameraParameters.multiplexing``), the station takes it from there
(``build_station(..., multiplexing=camera_config.multiplexing)``), and the camera, the
controllers and the analysis derive their periods and sample counts from it. A slot of
another length is one value here (``slot_duration``); tests/test_multiplexing.py builds
the cell and the camera with 25 ms slots and checks that every part follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from optiguide.errors import ConfigurationError

if TYPE_CHECKING:
    from optiguide.scenario import Scenario

# The diodes on the EE (the tetrahedron of optiguide.cell). Not a field: the compiled
# camera kernels and the ports' sizes are built for four, and the linear pose estimator
# (eq. 6.73) needs four non-coplanar diodes.
NUM_DIODES = 4
# Time multiplexing: the four diode slots, then the pause slot (the kernels index the
# pause as the fifth slot, so it lasts one slot: see Multiplexing.pause_duration).
NUM_SLOTS = NUM_DIODES + 1
PAUSE_SLOT = NUM_DIODES
# The scenario's camera.multiplexing values.
MULTIPLEXING_MODES = ("time", "colour")


class MultiplexingError(ConfigurationError):
    """A diode schedule that cannot be sampled (the message names the field and the fix)."""


@dataclass(frozen=True)
class Multiplexing:
    """The diode schedule and the A/D sampling of the stereo camera; SI units. The
    defaults are the seed's (time) and issue 14's (colour)."""

    # "time" (one diode per slot, then the pause; a pose per cycle) or "colour" (all
    # diodes at every sample, a dark interval per cycle; a pose per sample).
    mode: str = "time"
    # The A/D's sample period [s] (both cameras, every channel).
    sample_period: float = 0.001
    # How long each diode is lit (time multiplexing); the pause lasts as long. The
    # colour camera's cycle (the interval between two dark intervals) is as long as the
    # time-multiplexed cycle. [s]
    slot_duration: float = 0.020
    # The settled-sample rule: the samples of a slot (colour: of the dark interval)
    # before this time are skipped, they carry the previous diode's afterglow [s].
    settling_time: float = 0.004
    # Colour only: all diodes off for this long at the start of every cycle [s].
    dark_duration: float = 0.006

    # Derived in __post_init__ (whole numbers of A/D samples):
    # samples per slot (W_s) and per cycle (W).
    samples_per_slot: int = field(init=False, repr=False, compare=False)
    samples_per_cycle: int = field(init=False, repr=False, compare=False)
    # The first settled sample within a slot (colour: within the dark interval): the
    # first at or after settling_time.
    first_settled_sample: int = field(init=False, repr=False, compare=False)
    # Colour: the dark interval's samples at the start of each cycle.
    dark_samples: int = field(init=False, repr=False, compare=False)
    # The A/D instants the station records for the camera: a cycle and one more.
    record_samples: int = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if self.mode not in MULTIPLEXING_MODES:
            raise MultiplexingError(
                f"camera.multiplexing must be one of {MULTIPLEXING_MODES}, got {self.mode!r}")
        if not (math.isfinite(self.sample_period) and self.sample_period > 0.0):
            raise MultiplexingError(f"Multiplexing.sample_period must be a positive number of seconds, "
                                    f"got {self.sample_period}")
        samples = self.slot_duration / self.sample_period
        if not math.isfinite(samples) or abs(samples - round(samples)) > 1e-9 or samples < 1:
            raise MultiplexingError(
                f"Multiplexing.slot_duration ({self.slot_duration} s) must be a whole number (>= 1) of "
                f"sample periods ({self.sample_period} s): e.g. {max(1, round(samples)) * self.sample_period:g}")
        if not 0.0 <= self.settling_time < self.slot_duration:
            raise MultiplexingError(
                f"Multiplexing.settling_time must lie in [0, slot_duration = {self.slot_duration} s), "
                f"got {self.settling_time}: a slot must keep a settled sample")
        set_ = object.__setattr__
        set_(self, "samples_per_slot", int(round(samples)))
        set_(self, "samples_per_cycle", NUM_SLOTS * self.samples_per_slot)
        # The rule of is_settled, of the compiled sample kernels and of the controllers'
        # per-diode means.
        set_(self, "first_settled_sample", next(
            (w for w in range(self.samples_per_slot)
             if w * self.sample_period >= self.settling_time - 1e-12), self.samples_per_slot))
        set_(self, "record_samples", self.samples_per_cycle + 1)
        dark = self.dark_duration / self.sample_period
        set_(self, "dark_samples", int(round(dark)) if math.isfinite(dark) else 0)
        if self.colour and (abs(dark - round(dark)) > 1e-9
                            or not self.first_settled_sample < self.dark_samples < self.samples_per_cycle):
            raise MultiplexingError(
                f"Multiplexing.dark_duration must be a whole number of sample periods ({self.sample_period} s), "
                f"longer than the settling time ({self.settling_time} s) and shorter than the cycle "
                f"({self.cycle_duration} s), got {self.dark_duration}")

    @property
    def colour(self) -> bool:
        return self.mode == "colour"

    @property
    def num_diodes(self) -> int:
        return NUM_DIODES

    @property
    def pause_duration(self) -> float:
        """The pause slot after the four diode slots [s]. **Decision:** one slot long, as
        the seed's; the compiled kernels find a sample's slot as its index in the cycle
        over the samples per slot, the pause being slot 4."""
        return self.slot_duration

    @property
    def cycle_duration(self) -> float:
        """The camera cycle: the diode slots and the pause (time multiplexing), or the
        interval between two dark intervals (colour) [s]."""
        return NUM_SLOTS * self.slot_duration

    @property
    def frame_period(self) -> float:
        """How often the camera delivers a pose (its LeafSystem's period) [s]: one cycle
        (time multiplexing) or one A/D sample (colour)."""
        return self.sample_period if self.colour else self.cycle_duration

    @property
    def settled_samples_per_slot(self) -> int:
        """How many samples of a slot enter its mean."""
        return self.samples_per_slot - self.first_settled_sample

    def frame_end_sample(self, frame: int) -> int:
        """The index of the newest A/D sample the joint record holds when frame ``frame``
        (a cycle, or in colour a sample) is read: the next cycle's first sample, or in
        colour the frame's own sample."""
        return int(frame) if self.colour else (int(frame) + 1) * self.samples_per_cycle

    def slot_of_sample(self, sample_index: int) -> tuple[int, int]:
        """(slot 0..4, sample index within the slot) of A/D sample ``sample_index``."""
        within_cycle = int(sample_index) % self.samples_per_cycle
        return within_cycle // self.samples_per_slot, within_cycle % self.samples_per_slot

    def is_settled(self, within_slot: int) -> bool:
        """Whether the sample ``within_slot`` samples into its slot enters the slot's mean."""
        return within_slot >= self.first_settled_sample

    def settled_slot_samples(self, slot: int) -> range:
        """The settled samples of slot ``slot`` (0..4), as indices within the cycle."""
        start = slot * self.samples_per_slot
        return range(start + self.first_settled_sample, start + self.samples_per_slot)

    def diode_lit_index(self, t: float) -> int:
        """Time multiplexing: which diode is on at time t, 0..3 in its slot, -1 in the
        pause slot."""
        if self.colour:
            raise ValueError("the colour camera lights every diode at once: use diodes_lit(t)")
        slot = int(math.floor(t / self.slot_duration + 1e-9)) % NUM_SLOTS
        return slot if slot < NUM_DIODES else -1

    def diodes_lit(self, t: float) -> tuple[bool, ...]:
        """Which diodes are on at time t (four flags): one (or none in the pause) with
        time multiplexing; all but in the dark interval with colour."""
        if self.colour:
            within = t - math.floor(t / self.cycle_duration + 1e-9) * self.cycle_duration
            return (within >= self.dark_duration - 1e-9,) * NUM_DIODES
        lit = self.diode_lit_index(t)
        return tuple(i == lit for i in range(NUM_DIODES))

    @property
    def switching_events(self) -> tuple[tuple[float, float], ...]:
        """(period, offset) [s] of the instants at which the lit diodes change: every
        slot start (time), or each cycle's start and its dark interval's end (colour)."""
        if self.colour:
            return (self.cycle_duration, 0.0), (self.cycle_duration, self.dark_duration)
        return ((self.slot_duration, 0.0),)

    def is_dark(self, sample_index: int) -> bool:
        """Colour: the diodes are off at this sample (the cycle's dark interval)."""
        return int(sample_index) % self.samples_per_cycle < self.dark_samples

    def measures_background(self, sample_index: int) -> bool:
        """Colour: a settled dark sample (the diodes' afterglow has decayed): it measures
        the background of every channel."""
        within = int(sample_index) % self.samples_per_cycle
        return self.first_settled_sample <= within < self.dark_samples


def scenario_multiplexing(scenario: "Scenario") -> Multiplexing:
    """The diode schedule a scenario runs: its ``camera.multiplexing`` mode with the
    seed's timing. The camera's parameters hold it (``control_diagram.make_camera_config``);
    a station built without a camera takes it from here."""
    return Multiplexing(mode=scenario.camera.multiplexing)
