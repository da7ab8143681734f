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
    StereoCameraConfig,
    is_settled,
    process_cycle,
    sample,
    slot_of_sample,
)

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


class StereoCameraSystem(LeafSystem):
    """Two PSD cameras on the object watching the four diodes on the EE.

    Every ``sample_period`` (1 ms) the A/D samples both cameras with the EE where it is
    at that instant; every 100 ms (4 diode slots + the pause) the finished cycle gives
    X_OE from the diodes (background compensation eq. 6.15, stereo eq. 6.63-6.65, pose
    eq. 6.73 or the SVD fit). Noise is a pure function of ``seed`` and the sample index,
    so runs are reproducible.

    Input  end_effector_pose  RigidTransform X_BE (true)
    Input  object_pose        RigidTransform X_BO (true)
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
        self._ee_pose = self.DeclareAbstractInputPort(
            "end_effector_pose", AbstractValue.Make(RigidTransform())
        )
        self._object_pose = self.DeclareAbstractInputPort(
            "object_pose", AbstractValue.Make(RigidTransform())
        )
        self._accumulator = self.DeclareDiscreteState(_ACCUMULATOR_SIZE)
        initial = np.zeros(_RESULT_SIZE)
        initial[[0, 4, 8]] = 1.0  # identity rotation until the first valid cycle
        self._result = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(config.sample_period, 0.0, self._update)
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

    def _noise(self, sample_index: int) -> np.ndarray:
        """Standard-normal draws (2, 3) for one sample: one generator per camera cycle,
        keyed by (seed, cycle). A cache of a pure function, not state."""
        per_cycle = self._config.samples_per_cycle
        cycle = sample_index // per_cycle
        if self._noise_cache is None or self._noise_cache[0] != cycle:
            generator = np.random.default_rng([self._seed, cycle])
            self._noise_cache = (cycle, generator.standard_normal((per_cycle, NUM_CAMERAS, 3)))
        return self._noise_cache[1][sample_index % per_cycle]

    def _update(self, context, discrete_state):
        config = self._config
        t = context.get_time()
        index = int(round(t / config.sample_period))
        slot, within = slot_of_sample(index, config)
        accumulator = discrete_state.get_mutable_value(self._accumulator)
        accumulator[:] = context.get_discrete_state(self._accumulator).get_value()
        if index > 0 and index % config.samples_per_cycle == 0:
            self._finish_cycle(context, discrete_state, accumulator)
            accumulator[:] = 0.0
        if not is_settled(within, config):
            return
        X_BO = self._object_pose.Eval(context)
        X_BE = self._ee_pose.Eval(context)
        X_OE = X_BO.InvertAndCompose(X_BE).GetAsMatrix4()
        values = sample(t, index, X_OE, config, self._noise(index))
        sums = accumulator[:_SUMS].reshape(NUM_CAMERAS, NUM_SLOTS, 3)
        sums[:, slot] += values
        accumulator[_SUMS + slot] += 1.0
        accumulator[_SUMS + NUM_SLOTS + slot] += t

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
