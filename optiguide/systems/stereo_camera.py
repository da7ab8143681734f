"""The PSD stereo camera block of Fig. 2.3 as a LeafSystem (SPEC §1, §5): it hands the
station's record of the EE pose to the maths of :mod:`optiguide.camera` (light_model,
cycle_processing, colour_camera) and keeps each frame's result in its Context."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from optiguide.camera.colour_camera import background_estimate, colour_points_into
from optiguide.camera.cycle_processing import pose_from_points, process_cycle, process_slot, seen_enough
from optiguide.camera.light_model import accumulate_samples, colour_sample
from optiguide.camera.multiplexing import NUM_DIODES, NUM_SLOTS, PAUSE_SLOT
from optiguide.camera.parameters import NUM_CAMERAS, StereoCameraParameters

# One pose sample on a vector port: the rotation row-major (9), then the translation (3).
POSE_SAMPLE_SIZE = 12

# The last finished cycle, one discrete-state group each (the outputs of the same
# names are these groups): X_OE (12: rotation row-major, then translation), the valid
# flag, the five slot time stamps, the raw slot means (2 x 5 x 3) and the corrected
# diode points (2 x 4 x 2), the diodes triangulated in O (4 x 3, NaN where not seen by
# both cameras), the cycle's index (-1 before the first), cycles and invalid cycles.
_SIGNALS = NUM_CAMERAS * NUM_SLOTS * 3 + NUM_CAMERAS * NUM_DIODES * 2
_POINTS = NUM_DIODES * 3
_RAW = NUM_CAMERAS * NUM_SLOTS * 3
# Colour: one sample's values of all cameras and channels (2 x 4 x 3).
_CHANNEL_VALUES = NUM_CAMERAS * NUM_DIODES * 3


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


def shortest_record(config: StereoCameraParameters) -> int:
    """The fewest samples the camera's record can hold: the station's record, a cycle
    and one more (time multiplexing), or the one sample it reads (colour)."""
    return 1 if config.multiplexing.colour else config.multiplexing.record_samples


def still_pose_samples(X_OE: np.ndarray, config: StereoCameraParameters, record_length: int | None = None
                       ) -> np.ndarray:
    """The ``object_to_end_effector_samples`` input of an EE standing still at X_OE
    (``record_length`` samples, by default the shortest record)."""
    length = shortest_record(config) if record_length is None else record_length
    return pose_samples_vector(np.repeat(np.asarray(X_OE, dtype=float)[None], length, 0))


class StereoCameraSystem(LeafSystem):
    """Two PSD cameras on the object watching the four diodes on the EE.

    The A/D samples both cameras every ``multiplexing.sample_period`` (1 ms) with the EE where it is
    at that instant. A sample depends on nothing but the pose at its instant, so the
    samples of one camera cycle (4 diode slots + the pause, 100 ms) are evaluated
    together when the cycle ends, from the cell's 1 ms record of the true pose (the
    input; in the station a compiled delay line): the same numbers as an update every
    millisecond, at a fraction of the cost. The evaluation runs half a sample period
    after the cycle's end (``evaluation_delay``), between two of the record's latches:
    at a latch's instant, which of the two events Drake runs first would depend on the
    last bit of k * 0.1 s against m * 0.001 s. The finished cycle gives X_OE from the
    diodes (background compensation eq. 6.15, stereo eq. 6.63-6.65, pose eq. 6.73 or
    the SVD fit). Noise is a pure function of ``seed`` and the sample index, so runs are
    reproducible. Samples before the simulation's start count for nothing (the first
    cycle is then partial, hence invalid).

    Input  object_to_end_effector_samples (N * 12): the true X_OE at the last N >= W + 1
           A/D instants, oldest first, the last being the sample at the cycle's end
           instant (the next cycle's first) when the camera reads it (W = samples per
           cycle, N = ``record_length``; each pose as :func:`pose_samples_vector` packs
           it). The W before the last are the cycle's samples.
    Output object_to_end_effector  RigidTransform X_OE, the last *valid* cycle's
           estimate (check ``pose_valid``: an invalid cycle never overwrites it); it
           changes ``evaluation_delay`` after each cycle's end
    Output pose_valid (1): 1 if the last cycle gave a pose, else 0
    Output slot_times (5) [s]: mean time stamp of each slot's settled samples
    Output diode_signals (46): raw slot means (X, Y, S) [V] per camera and slot (30),
           then background-corrected chip points (x, y) [m] per camera and diode (16)
    Output diode_points (12): the last cycle's diode positions p_OL triangulated in O
           (eq. 6.63-6.65) [m], diode after diode, NaN where a diode was not seen by both
           cameras (the per-diode timing of the loop, SPEC §8 step 2, fits the object
           pose to these)
    Output cycle_index (1): the index c of the last cycle (its A/D samples are
           c * W .. c * W + W - 1), -1 before the first
    Output cycle_counts (2): cycles finished, invalid cycles

    Colour multiplexing (``config.multiplexing.colour``, see
    :mod:`~optiguide.camera.colour_camera`): a frame is one A/D
    sample. The update runs every sample period (1 ms), ``evaluation_delay`` after the
    sample's instant, and reads the record's newest pose (that sample's); a settled dark
    sample enters the background estimate (the mean of the last ``background_samples``
    of them, kept in the Context), a lit one is compensated against it and
    triangulated. The outputs keep their layout, per sample:
    object_to_end_effector  X_OE of the last valid sample (fitted when read)
    pose_valid              1 if the last sample gave a pose (0 at a dark sample)
    slot_times (5)          the sample's time for each of the four diodes, then the
                            mean time of the dark samples in the background estimate
    diode_signals (46)      per camera: the four channels' (X, Y, S), then the
                            background estimate's (X, Y, S) averaged over the channels
                            (30); the corrected chip points per camera and channel (16)
    diode_points (12)       the sample's p_OL, all four diodes at the sample's instant
    cycle_index (1)         the sample's index m (its instant m * sample_period)
    cycle_counts (2)        samples evaluated, samples without a pose (dark ones too)

    ``slot_results`` (time multiplexing; ``visual.feedforward.updates: slot``, issue 14):
    each slot is also evaluated as soon as it ends, ``evaluation_delay`` after its last
    sample (the cycle's outputs above stay as they are: the pause slot's end is the
    cycle's). A diode slot is compensated against the last pause slot, the previous
    cycle's (:func:`~optiguide.camera.cycle_processing.process_slot`); its samples and
    their noise are those the cycle's evaluation uses. Three more outputs:
    slot_point (3)          the diode of the last slot triangulated in O [m]; NaN when
                            not seen by both cameras, before the first pause, and for
                            the pause slot itself
    slot_time (1)           the mean time of that slot's settled samples [s]
    slot_index (1)          the slot's index s = 5 c + i (cycle c, slot i; 4: the
                            pause), -1 before the first
    """

    def __init__(self, config: StereoCameraParameters, seed: int = 0, record_length: int | None = None,
                 slot_results: bool = False):
        super().__init__()
        self._config = config
        if slot_results and config.multiplexing.colour:
            raise ValueError("slot_results: the colour camera has no diode slots (it delivers every A/D sample)")
        self._slot_results = bool(slot_results)
        self._noise_memo = (None, None)
        self._record_length = shortest_record(config) if record_length is None else int(record_length)
        if self._record_length < shortest_record(config):
            raise ValueError(f"the sample record must hold a cycle and one more sample "
                             f"({shortest_record(config)}), got {self._record_length}")
        self._seed = int(seed)
        self._samples = self.DeclareVectorInputPort(
            "object_to_end_effector_samples", self._record_length * POSE_SAMPLE_SIZE)
        self._pose = self.DeclareDiscreteState(np.r_[np.eye(3).ravel(), np.zeros(3)])  # identity until valid
        self._valid = self.DeclareDiscreteState(1)
        self._slot_times = self.DeclareDiscreteState(NUM_SLOTS)
        self._signals = self.DeclareDiscreteState(_SIGNALS)
        self._points = self.DeclareDiscreteState(np.full(_POINTS, np.nan))
        self._cycle = self.DeclareDiscreteState(np.array([-1.0]))
        self._counts = self.DeclareDiscreteState(2)
        # The index of the first A/D sample of this run, set when the simulation starts.
        self._first_sample = self.DeclareDiscreteState(1)
        self.DeclareInitializationDiscreteUpdateEvent(self._start)
        schedule = config.multiplexing
        if schedule.colour:
            # The background estimate, one group each: the last K dark samples' values
            # (K x 2 x 4 x 3) and their times (K), the estimate from them (2 x 4 x 3,
            # background_estimate) and their mean time, the estimate's mean over the
            # channels per camera (2 x 3: the diode_signals output's fifth slot), and how
            # many are held and where the next goes.
            K = config.background_samples
            self._dark_values = self.DeclareDiscreteState(K * _CHANNEL_VALUES)
            self._dark_times = self.DeclareDiscreteState(K)
            self._background = self.DeclareDiscreteState(_CHANNEL_VALUES)
            self._background_time = self.DeclareDiscreteState(1)
            self._background_channel_mean = self.DeclareDiscreteState(NUM_CAMERAS * 3)
            self._dark_ring = self.DeclareDiscreteState(2)
            # The diodes of the last valid sample (the pose output is fitted to them).
            self._valid_points = self.DeclareDiscreteState(np.full(_POINTS, np.nan))
            # Scratch arrays of the update: the sample's pose (its last row stays
            # 0 0 0 1) and process_colour_sample's outputs.
            self._X_OE = np.eye(4)
            self._corrected = np.empty((NUM_CAMERAS, NUM_DIODES, 2))
            self._diode_valid = np.empty((NUM_CAMERAS, NUM_DIODES), dtype=np.bool_)
            self._p_OL = np.empty((NUM_DIODES, 3))
            self.DeclarePeriodicDiscreteUpdateEvent(schedule.frame_period, self.evaluation_delay,
                                                   self._update_colour)
            pose_prerequisites = {self.discrete_state_ticket(self._valid_points)}
        elif slot_results:
            # The last slot's diode, its time and index, and the last pause slot's means
            # (2 x 3; NaN before the first). One event per slot; at the pause slot's end
            # it also evaluates the cycle (_update), as the cycle's own event would.
            self._slot_point = self.DeclareDiscreteState(np.full(3, np.nan))
            self._slot_time = self.DeclareDiscreteState(np.full(1, np.nan))
            self._slot_index = self.DeclareDiscreteState(np.array([-1.0]))
            self._pause_means = self.DeclareDiscreteState(np.full(NUM_CAMERAS * 3, np.nan))
            self.DeclarePeriodicDiscreteUpdateEvent(schedule.slot_duration, self.evaluation_delay, self._update_slot)
            pose_prerequisites = {self.discrete_state_ticket(self._pose)}
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(schedule.cycle_duration, self.evaluation_delay, self._update)
            pose_prerequisites = {self.discrete_state_ticket(self._pose)}
        # The pose depends on its state only (not on time or the input): told so, Drake
        # does not invalidate it at every step. The others are their state groups.
        self.DeclareAbstractOutputPort(
            "object_to_end_effector", lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose, prerequisites_of_calc=pose_prerequisites,
        )
        self.DeclareStateOutputPort("pose_valid", self._valid)
        self.DeclareStateOutputPort("slot_times", self._slot_times)
        self.DeclareStateOutputPort("diode_signals", self._signals)
        self.DeclareStateOutputPort("diode_points", self._points)
        self.DeclareStateOutputPort("cycle_index", self._cycle)
        self.DeclareStateOutputPort("cycle_counts", self._counts)
        if self._slot_results:
            self.DeclareStateOutputPort("slot_point", self._slot_point)
            self.DeclareStateOutputPort("slot_time", self._slot_time)
            self.DeclareStateOutputPort("slot_index", self._slot_index)

    @property
    def config(self) -> StereoCameraParameters:
        return self._config

    @property
    def evaluation_delay(self) -> float:
        """How long after a cycle's end its result appears [s]: half a sample period."""
        return 0.5 * self._config.multiplexing.sample_period

    def _noise(self, cycle: int) -> np.ndarray:
        """Standard-normal draws (samples per cycle, 2, 3) for one cycle's samples, from a
        generator keyed by (seed, cycle)."""
        memo_cycle, draws = self._noise_memo
        if memo_cycle != cycle:  # per slot, the cycle's draws are asked for five times
            generator = np.random.default_rng([self._seed, cycle])
            draws = generator.standard_normal((self._config.multiplexing.samples_per_cycle, NUM_CAMERAS, 3))
            self._noise_memo = (cycle, draws)
        return draws

    def _start(self, context, discrete_state):
        first = int(np.ceil(context.get_time() / self._config.multiplexing.sample_period - 1e-9))
        discrete_state.get_mutable_value(self._first_sample)[0] = first

    def _update(self, context, discrete_state):
        config = self._config
        per_cycle = config.multiplexing.samples_per_cycle
        cycle_end = int(round((context.get_time() - self.evaluation_delay) / config.multiplexing.cycle_duration))
        if cycle_end <= 0:
            return  # no cycle has ended yet
        cycle = cycle_end - 1
        first_index = cycle * per_cycle
        # (discrete_state holds the current values on entry: Drake copies them in.)
        # Samples from before the start were never taken.
        skip = max(0, int(discrete_state.get_value(self._first_sample)[0]) - first_index)
        if skip >= per_cycle:
            return  # the run started after this cycle: not a cycle of this run
        sums, counts, time_sums = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS), np.zeros(NUM_SLOTS)
        X_OE = pose_samples_from_vector(self._samples.Eval(context))[-per_cycle - 1:-1]
        accumulate_samples(first_index + skip, X_OE[skip:], self._noise(cycle)[skip:], config, sums,
                           counts, time_sums)
        cycle_counts = discrete_state.get_mutable_value(self._counts)
        discrete_state.get_mutable_value(self._cycle)[0] = cycle
        valid = discrete_state.get_mutable_value(self._valid)
        points = discrete_state.get_mutable_value(self._points)
        if np.any(counts == 0):
            # A partial cycle (the simulation started mid-cycle): nothing to estimate.
            valid[0] = 0.0
            points[:] = np.nan
            cycle_counts += (1.0, 1.0)
            return
        means = sums / counts[None, :, None]
        estimate = process_cycle(means, config)
        if estimate.valid:
            pose = discrete_state.get_mutable_value(self._pose)
            pose[:9] = estimate.X_OE[:3, :3].ravel()
            pose[9:] = estimate.X_OE[:3, 3]
        valid[0] = 1.0 if estimate.valid else 0.0
        discrete_state.get_mutable_value(self._slot_times)[:] = time_sums / counts
        signals = discrete_state.get_mutable_value(self._signals)
        signals[:_RAW] = means.ravel()
        signals[_RAW:] = estimate.corrected.ravel()
        points[:] = estimate.p_OL.ravel()
        cycle_counts += (1.0, 0.0 if estimate.valid else 1.0)

    def _slot_means(self, context, discrete_state, slot_number: int):
        """The (X, Y, S) means (2, 3) [V] of slot ``slot_number``'s settled samples and
        their mean time [s], read when the slot has just ended (the record's newest
        sample is the next slot's first); None if the run took none of them."""
        config = self._config
        schedule = config.multiplexing
        per_slot = schedule.samples_per_slot
        cycle, slot = divmod(slot_number, NUM_SLOTS)
        first_index = cycle * schedule.samples_per_cycle + slot * per_slot
        skip = max(0, int(discrete_state.get_value(self._first_sample)[0]) - first_index)
        if skip >= per_slot:
            return None
        record = self._samples.Eval(context)
        X_OE = pose_samples_from_vector(record[-(per_slot + 1) * POSE_SAMPLE_SIZE:-POSE_SAMPLE_SIZE])
        noise = self._noise(cycle)[slot * per_slot:(slot + 1) * per_slot]
        sums, counts, time_sums = np.zeros((NUM_CAMERAS, NUM_SLOTS, 3)), np.zeros(NUM_SLOTS), np.zeros(NUM_SLOTS)
        accumulate_samples(first_index + skip, X_OE[skip:], noise[skip:], config, sums, counts, time_sums)
        if counts[slot] == 0:
            return None
        return sums[:, slot] / counts[slot], time_sums[slot] / counts[slot]

    def _update_slot(self, context, discrete_state):
        schedule = self._config.multiplexing
        slot_number = int(round((context.get_time() - self.evaluation_delay) / schedule.slot_duration)) - 1
        if slot_number < 0:
            return  # no slot has ended yet
        slot = slot_number % NUM_SLOTS
        result = self._slot_means(context, discrete_state, slot_number)
        point = discrete_state.get_mutable_value(self._slot_point)
        point[:] = np.nan
        discrete_state.get_mutable_value(self._slot_index)[0] = slot_number
        discrete_state.get_mutable_value(self._slot_time)[0] = np.nan if result is None else result[1]
        pause = discrete_state.get_mutable_value(self._pause_means)
        if slot == PAUSE_SLOT:
            if result is not None:
                pause[:] = result[0].ravel()
            self._update(context, discrete_state)
        elif result is not None and np.all(np.isfinite(pause)):
            point[:] = process_slot(result[0], pause.reshape(NUM_CAMERAS, 3), self._config)

    def _colour_noise(self, sample_index: int) -> np.ndarray:
        """Standard-normal draws (2, 4, 3) of one colour sample: the cycle's draws from a
        generator keyed by (seed, cycle), as the time-multiplexed camera's (a pure
        function of the key; the last cycle's are memoised)."""
        per_cycle = self._config.multiplexing.samples_per_cycle
        cycle, within = divmod(int(sample_index), per_cycle)
        memo_cycle, draws = self._noise_memo
        if memo_cycle != cycle:
            generator = np.random.default_rng([self._seed, cycle])
            draws = generator.standard_normal((per_cycle, NUM_CAMERAS, NUM_DIODES, 3))
            self._noise_memo = (cycle, draws)
        return draws[within]

    def _update_colour(self, context, discrete_state):
        config = self._config
        schedule = config.multiplexing
        m = int(round((context.get_time() - self.evaluation_delay) / schedule.sample_period))
        if m < int(discrete_state.get_value(self._first_sample)[0]):
            return  # not a sample of this run
        # The newest pose (pose_samples_from_vector of the record's last 12 entries).
        newest = self._samples.Eval(context)[-POSE_SAMPLE_SIZE:]
        X_OE = self._X_OE
        X_OE[:3, :3] = newest[:9].reshape(3, 3)
        X_OE[:3, 3] = newest[9:]
        values = colour_sample(m, X_OE, config, self._colour_noise(m))
        K = config.background_samples
        ring = discrete_state.get_mutable_value(self._dark_ring)
        count, slot = int(ring[0]), int(ring[1])
        estimate = discrete_state.get_mutable_value(self._background)
        estimate_time = discrete_state.get_mutable_value(self._background_time)
        channel_mean = discrete_state.get_mutable_value(self._background_channel_mean)
        if schedule.measures_background(m):
            dark_values = discrete_state.get_mutable_value(self._dark_values)
            dark_times = discrete_state.get_mutable_value(self._dark_times)
            dark_values[slot * _CHANNEL_VALUES:(slot + 1) * _CHANNEL_VALUES] = values.ravel()
            dark_times[slot] = m * schedule.sample_period
            count, slot = min(count + 1, K), (slot + 1) % K
            ring[:] = (count, slot)
            held = dark_values.reshape(K, NUM_CAMERAS, NUM_DIODES, 3)[:count]
            estimate[:] = background_estimate(held).ravel()
            estimate_time[0] = dark_times[:count].mean()
            channel_mean[:] = estimate.reshape(NUM_CAMERAS, NUM_DIODES, 3).mean(axis=1).ravel()
        if count > 0:
            background = estimate.reshape(NUM_CAMERAS, NUM_DIODES, 3)
            background_time = estimate_time[0]
        else:
            background, background_time = None, np.nan
        # process_colour_sample(values, background, config, dark=schedule.is_dark(m),
        # with_pose=False), into the scratch arrays.
        corrected, p_OL = self._corrected, self._p_OL
        if schedule.is_dark(m) or background is None:
            valid = False
            corrected.fill(np.nan)
            p_OL.fill(np.nan)
        else:
            valid = seen_enough(colour_points_into(values, background, config, corrected, self._diode_valid, p_OL),
                                config)
        discrete_state.get_mutable_value(self._valid)[0] = 1.0 if valid else 0.0
        slot_times = discrete_state.get_mutable_value(self._slot_times)
        slot_times[:NUM_DIODES] = m * schedule.sample_period
        slot_times[NUM_DIODES] = background_time
        signals = discrete_state.get_mutable_value(self._signals)
        # Per camera: the four channels' (X, Y, S), then the background's averaged over
        # the channels (NaN before the first).
        raw = signals[:_RAW].reshape(NUM_CAMERAS, NUM_SLOTS, 3)
        raw[:, :NUM_DIODES] = values
        raw[:, NUM_DIODES] = channel_mean.reshape(NUM_CAMERAS, 3) if background is not None else np.nan
        signals[_RAW:] = corrected.ravel()
        discrete_state.get_mutable_value(self._points)[:] = p_OL.ravel()
        discrete_state.get_mutable_value(self._cycle)[0] = m
        discrete_state.get_mutable_value(self._counts)[:] += (1.0, 0.0 if valid else 1.0)
        if valid:
            discrete_state.get_mutable_value(self._valid_points)[:] = p_OL.ravel()

    def _calc_pose(self, context, output):
        if self._config.multiplexing.colour:
            points = context.get_discrete_state(self._valid_points).get_value().reshape(NUM_DIODES, 3)
            X = pose_from_points(points, self._config) if np.isfinite(points).any() else None
            output.set_value(RigidTransform() if X is None else RigidTransform(X))
            return
        r = context.get_discrete_state(self._pose).get_value()
        X = np.eye(4)
        X[:3, :3] = r[:9].reshape(3, 3)
        X[:3, 3] = r[9:12]
        output.set_value(RigidTransform(X))
