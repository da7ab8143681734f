"""The PSD stereo camera block of Fig. 2.3 as a LeafSystem (SPEC §1, §5)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from optiguide.camera.stereo_camera import (
    NUM_CAMERAS,
    NUM_DIODES,
    NUM_SLOTS,
    PAUSE_SLOT,
    StereoCameraConfig,
    accumulate_samples,
    process_cycle,
)

# One pose sample on a vector port: the rotation row-major (9), then the translation (3).
POSE_SAMPLE_SIZE = 12

# Discrete state layout. Accumulators of the running cycle: per camera and slot the sums
# of X, Y, S over its settled samples; per slot the sample count and the sum of the
# sample times.
_SUMS = NUM_CAMERAS * NUM_SLOTS * 3
_ACCUMULATOR_SIZE = _SUMS + 2 * NUM_SLOTS
# The last finished cycle: X_OE (12: rotation row-major, then translation), valid flag,
# the five slot time stamps, raw slot means (2 x 5 x 3), corrected diode points
# (2 x 4 x 2), cycles, invalid cycles.
_SIGNALS = NUM_CAMERAS * NUM_SLOTS * 3 + NUM_CAMERAS * NUM_DIODES * 2
_RESULT_SIZE = 12 + 1 + NUM_SLOTS + _SIGNALS + 2


def pose_samples_vector(X_OE: np.ndarray) -> np.ndarray:
    """Poses (n, 4, 4) as the vector of the camera's ``object_to_end_effector_samples``
    port (n * 12)."""
    X_OE = np.asarray(X_OE, dtype=float)
    return np.concatenate([X_OE[:, :3, :3].reshape(-1, 9), X_OE[:, :3, 3]], axis=1).ravel()


def pose_samples_from_vector(vector: np.ndarray) -> np.ndarray:
    """The inverse of :func:`pose_samples_vector`: (n, 4, 4)."""
    rows = np.asarray(vector, dtype=float).reshape(-1, POSE_SAMPLE_SIZE)
    X = np.zeros((len(rows), 4, 4))
    X[:, :3, :3] = rows[:, :9].reshape(-1, 3, 3)
    X[:, :3, 3] = rows[:, 9:]
    X[:, 3, 3] = 1.0
    return X


def still_pose_samples(X_OE: np.ndarray, config: StereoCameraConfig) -> np.ndarray:
    """The ``object_to_end_effector_samples`` input of an EE standing still at X_OE."""
    return pose_samples_vector(np.repeat(np.asarray(X_OE, dtype=float)[None], config.samples_per_slot, 0))


class StereoCameraSystem(LeafSystem):
    """Two PSD cameras on the object watching the four diodes on the EE.

    The A/D samples both cameras every ``sample_period`` (1 ms) with the EE where it is
    at that instant. A sample depends on nothing but the pose at its instant, so the
    samples of one diode slot (20 ms) are evaluated together when the slot ends, from
    the cell's 1 ms record of the true pose (the input; in the station a compiled delay
    line): the same numbers as one update per millisecond at a fraction of the cost.
    Every 100 ms (4 diode slots + the pause) the finished cycle gives X_OE from the
    diodes (background compensation eq. 6.15, stereo eq. 6.63-6.65, pose eq. 6.73 or
    the SVD fit). Noise is a pure function of ``seed`` and the sample index, so runs
    are reproducible. Samples before the simulation's start count for nothing (the
    first cycle is then partial, hence invalid).

    Input  object_to_end_effector_samples (W * 12): the true X_OE at the last W A/D
           instants t - W * sample_period .. t - sample_period, oldest first (W = samples
           per slot; each pose as :func:`pose_samples_vector` packs it)
    Output object_to_end_effector  RigidTransform X_OE, the last *valid* cycle's
           estimate (check ``pose_valid``: an invalid cycle never overwrites it)
    Output pose_valid (1): 1 if the last cycle gave a pose, else 0
    Output slot_times (5) [s]: mean time stamp of each slot's settled samples
    Output diode_signals (46): raw slot means (X, Y, S) [V] per camera and slot (30),
           then background-corrected chip points (x, y) [m] per camera and diode (16)
    Output cycle_counts (2): cycles finished, invalid cycles
    """

    def __init__(self, config: StereoCameraConfig, seed: int = 0):
        super().__init__()
        self._config = config
        self._seed = int(seed)
        self._noise_cache: tuple[int, np.ndarray] | None = None
        self._samples = self.DeclareVectorInputPort(
            "object_to_end_effector_samples", config.samples_per_slot * POSE_SAMPLE_SIZE)
        self._accumulator = self.DeclareDiscreteState(_ACCUMULATOR_SIZE)
        initial = np.zeros(_RESULT_SIZE)
        initial[[0, 4, 8]] = 1.0  # identity rotation until the first valid cycle
        self._result = self.DeclareDiscreteState(initial)
        # The index of the first A/D sample of this run, set when the simulation starts.
        self._first_sample = self.DeclareDiscreteState(1)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        self.DeclarePeriodicDiscreteUpdateEvent(config.slot_duration, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "object_to_end_effector", lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
        )
        self.DeclareVectorOutputPort("pose_valid", 1, self._calc_valid)
        self.DeclareVectorOutputPort("slot_times", NUM_SLOTS, self._calc_slot_times)
        self.DeclareVectorOutputPort("diode_signals", _SIGNALS, self._calc_signals)
        self.DeclareVectorOutputPort("cycle_counts", 2, self._calc_counts)

    @property
    def config(self) -> StereoCameraConfig:
        return self._config

    def _noise(self, first_index: int, count: int) -> np.ndarray:
        """Standard-normal draws (count, 2, 3) for samples first_index.. of one cycle: one
        generator per camera cycle, keyed by (seed, cycle). A cache of a pure function,
        not state."""
        per_cycle = self._config.samples_per_cycle
        cycle = first_index // per_cycle
        if self._noise_cache is None or self._noise_cache[0] != cycle:
            generator = np.random.default_rng([self._seed, cycle])
            self._noise_cache = (cycle, generator.standard_normal((per_cycle, NUM_CAMERAS, 3)))
        start = first_index % per_cycle
        return self._noise_cache[1][start:start + count]

    def _start(self, context, discrete_state):
        first = int(np.ceil(context.get_time() / self._config.sample_period - 1e-9))
        discrete_state.get_mutable_value(self._first_sample)[0] = first

    def _update(self, context, discrete_state):
        config = self._config
        per_slot = config.samples_per_slot
        slot_end = int(round(context.get_time() / config.slot_duration))
        if slot_end == 0:
            return  # no slot has ended yet
        first_index = (slot_end - 1) * per_slot
        accumulator = discrete_state.get_mutable_value(self._accumulator)
        accumulator[:] = context.get_discrete_state(self._accumulator).get_value()
        # Samples from before the start were never taken.
        skip = max(0, int(context.get_discrete_state(self._first_sample).get_value()[0]) - first_index)
        if skip < per_slot:
            X_OE = pose_samples_from_vector(self._samples.Eval(context))
            sums = accumulator[:_SUMS].reshape(NUM_CAMERAS, NUM_SLOTS, 3)
            counts = accumulator[_SUMS:_SUMS + NUM_SLOTS]
            time_sums = accumulator[_SUMS + NUM_SLOTS:]
            accumulate_samples(first_index + skip, X_OE[skip:],
                               self._noise(first_index + skip, per_slot - skip), config, sums,
                               counts, time_sums)
        if (slot_end - 1) % NUM_SLOTS == PAUSE_SLOT:
            self._finish_cycle(context, discrete_state, accumulator)
            accumulator[:] = 0.0

    def _finish_cycle(self, context, discrete_state, accumulator):
        counts = accumulator[_SUMS:_SUMS + NUM_SLOTS]
        result = discrete_state.get_mutable_value(self._result)
        result[:] = context.get_discrete_state(self._result).get_value()
        cycles, invalid = result[-2], result[-1]
        if np.any(counts == 0):
            # A partial cycle (the simulation started mid-cycle): nothing to estimate.
            result[12] = 0.0
            result[-2:] = (cycles + 1, invalid + 1)
            return
        means = accumulator[:_SUMS].reshape(NUM_CAMERAS, NUM_SLOTS, 3) / counts[None, :, None]
        cycle = process_cycle(means, self._config)
        if cycle.valid:
            result[:9] = cycle.X_OE[:3, :3].ravel()
            result[9:12] = cycle.X_OE[:3, 3]
        result[12] = 1.0 if cycle.valid else 0.0
        result[13:13 + NUM_SLOTS] = accumulator[_SUMS + NUM_SLOTS:] / counts
        signals = result[13 + NUM_SLOTS:13 + NUM_SLOTS + _SIGNALS]
        signals[:NUM_CAMERAS * NUM_SLOTS * 3] = means.ravel()
        signals[NUM_CAMERAS * NUM_SLOTS * 3:] = cycle.corrected.ravel()
        result[-2:] = (cycles + 1, invalid + (0 if cycle.valid else 1))

    def _result_values(self, context) -> np.ndarray:
        return context.get_discrete_state(self._result).get_value()

    def _calc_pose(self, context, output):
        r = self._result_values(context)
        X = np.eye(4)
        X[:3, :3] = r[:9].reshape(3, 3)
        X[:3, 3] = r[9:12]
        output.set_value(RigidTransform(X))

    def _calc_valid(self, context, output: BasicVector):
        output.SetAtIndex(0, self._result_values(context)[12])

    def _calc_slot_times(self, context, output: BasicVector):
        output.SetFromVector(self._result_values(context)[13:13 + NUM_SLOTS])

    def _calc_signals(self, context, output: BasicVector):
        output.SetFromVector(self._result_values(context)[13 + NUM_SLOTS:13 + NUM_SLOTS + _SIGNALS])

    def _calc_counts(self, context, output: BasicVector):
        output.SetFromVector(self._result_values(context)[-2:])
